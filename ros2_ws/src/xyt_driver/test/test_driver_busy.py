"""driver_node in a busy cell: a burst of MoveJoints goals is answered goal by goal (one
runs, the others are refused "busy: ..."), and one driver per set of serial ports (a
second is refused naming the holder; a killed holder's ports are taken over)."""

from __future__ import annotations

import math
import os
import signal

import pytest

pytest.importorskip("xyt_interfaces", reason="needs the built workspace (scripts/setup.sh)")

from action_msgs.msg import GoalStatus  # noqa: E402
from test_driver_node import _driver_params, driver_on_emulators  # noqa: E402
from xyt_interfaces.action import MoveJoints  # noqa: E402
from xyt_testing.bursts import ClientPool, goal_burst  # noqa: E402
from xyt_testing.ros import NodeProcess, wait_for  # noqa: E402

from conftest import fresh_link_dir  # noqa: E402

pytestmark = pytest.mark.ros

GOALS = 30
CLIENT_NODES = 4


@pytest.fixture(scope="module")
def driver():
    with driver_on_emulators("driver_busy_test") as driver:
        res = driver.ros.result(driver.reference())
        assert res.status == GoalStatus.STATUS_SUCCEEDED, res.result.message
        yield driver


def test_a_burst_of_move_goals_is_answered_every_one(driver):
    """30 MoveJoints goals at once from 4 client nodes: each gets its result (rclpy's
    default depth-10 queues answered 12 of 30); those sent while a move ran are refused
    naming it."""
    pool = ClientPool(driver.ros.context, CLIENT_NODES, "move_burst")
    try:
        burst = goal_burst(
            pool, MoveJoints, "/xyt/move_joints", MoveJoints.Goal(x=1e-3, y=-1e-3, theta=0.2),
            GOALS, timeout=120.0, warm_up=MoveJoints.Goal(x=math.nan),
        )  # fmt: skip
    finally:
        pool.close()
    assert burst.answered == GOALS, burst
    assert burst.other == [], burst.other  # every answer a move or a busy refusal
    assert burst.refused_busy < GOALS  # at least one moved
    assert driver.node.returncode is None


def test_a_second_driver_on_the_ports_is_refused_and_a_killed_ones_are_taken_over():
    link_dir = fresh_link_dir()
    emulators = NodeProcess("xyt_driver", "emulate_controllers", ["--link-dir", link_dir])
    drivers: list[NodeProcess] = []

    def start() -> NodeProcess:
        drivers.append(NodeProcess("xyt_driver", "driver_node", params=_driver_params(link_dir)))
        return drivers[-1]

    try:
        wait_for(lambda: os.path.exists(os.path.join(link_dir, "control.sock")), 60,
                 "the emulators' control socket")  # fmt: skip
        first = start()
        wait_for(lambda: "active: motion enabled" in first.output(), 60, "the first driver")
        second = start()
        assert second.wait(60.0) == 2, second.output()
        assert f"in use by pid {first.proc.pid} (/driver_node)" in second.output()
        assert first.returncode is None
        # kill -9: the kernel drops its locks; the next driver takes the ports over
        first.proc.send_signal(signal.SIGKILL)
        first.proc.wait(timeout=30)
        third = start()
        wait_for(lambda: "active: motion enabled" in third.output() or third.returncode is not None,
                 60.0, "the third driver")  # fmt: skip
        assert third.returncode is None, third.output()
        assert third.stop() == 0, third.output()
    finally:
        for node in drivers:
            node.stop()
        emulators.stop()
