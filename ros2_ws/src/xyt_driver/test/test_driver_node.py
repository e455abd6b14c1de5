"""driver_node as its own process on the controller emulators (another process), over DDS.

Runs the shared interface suite (interface_suite.py) on this backend, then what
only the real driver has: referencing, every injected fault ending in a clean
abort that names it, reconnection after the port comes back, and refusal of
nonsensical parameters at start.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager

import pytest

pytest.importorskip("xyt_interfaces", reason="needs the built workspace (scripts/setup.sh)")

from action_msgs.msg import GoalStatus  # noqa: E402
from interface_suite import *  # noqa: E402, F403 - the shared interface tests
from interface_suite import Backend, latest, offset, position, send, stamp, wait_motion  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from xyt_driver.emulators.faults import send_control  # noqa: E402
from xyt_interfaces.action import Reference  # noqa: E402
from xyt_interfaces.srv import GetControllerInfo  # noqa: E402
from xyt_testing.ros import NodeProcess, RosHarness, wait_for, wait_future  # noqa: E402

from conftest import fresh_link_dir  # noqa: E402

pytestmark = pytest.mark.ros

VELOCITY = 1.5e-3  # [m/s] the emulated M-111.1DG's maximum
COMMAND_TIMEOUT = 1.0  # [s] generous: a reply must not time out on a loaded CI machine


def _driver_params(link_dir: str) -> dict:
    return {
        "x_port": os.path.join(link_dir, "pi_x"),
        "y_port": os.path.join(link_dir, "pi_y"),
        "theta_port": os.path.join(link_dir, "mcs"),
        "x_velocity": VELOCITY,
        "y_velocity": VELOCITY,
        "theta_velocity": 1.0,
        "command_timeout": COMMAND_TIMEOUT,
        "reconnect_period": 0.2,
        "move_timeout_margin": 1.0,
    }


class Driver(Backend):
    """The interface-suite backend plus what the driver-only tests need."""

    control: str = ""
    node: NodeProcess | None = None

    def inject(self, target: str, kind: str, **options) -> None:
        send_control(self.control, {"op": "inject", "target": target, "kind": kind, **options})

    def clear(self, target: str) -> None:
        send_control(self.control, {"op": "clear", "target": target})

    def info(self) -> GetControllerInfo.Response:
        return self.ros.call(GetControllerInfo, "/xyt/controller_info", GetControllerInfo.Request())

    def reference(self, x: bool = True, y: bool = True, theta: bool = True):
        client = self.ros.action_client(Reference, "/xyt/reference")
        return self.ros.send_goal(client, Reference.Goal(x=x, y=y, theta=theta))


@contextmanager
def driver_on_emulators(
    harness: str, kind: type[Driver] = Driver, **overrides: object
) -> Iterator[Driver]:
    """The emulators and driver_node (with parameter `overrides`), each its own process."""
    link_dir = fresh_link_dir()
    emulators = NodeProcess("xyt_driver", "emulate_controllers", ["--link-dir", link_dir])
    ros = None
    node = None
    try:
        control = os.path.join(link_dir, "control.sock")
        wait_for(lambda: os.path.exists(control), 60, "the emulators' control socket")
        params = {**_driver_params(link_dir), **overrides}
        node = NodeProcess("xyt_driver", "driver_node", params=params)
        ros = RosHarness(harness)
        driver = kind(
            ros=ros,
            alive=lambda: node.returncode is None,
            tolerance=(5e-7, 5e-7, 1e-5),
            short=(1e-4, 1e-4, 0.05),
            long=(4e-3, 3e-3, 1.5),  # >= 2.5 s: cancels and stops land mid-move
            beyond=(0.02, 0.0, 0.0),
        )
        driver.control, driver.node = control, node
        yield driver
    finally:
        code = None
        try:
            if ros is not None:
                ros.close()
            if node is not None:
                code = node.stop()
        finally:
            emulators.stop()
        assert code in (None, 0), node.output()[-3000:]


@pytest.fixture(scope="module")
def backend():
    with driver_on_emulators("driver_node_test") as driver:
        latest(driver)
        res = driver.ros.result(driver.reference())
        assert res.status == GoalStatus.STATUS_SUCCEEDED, res.result.message
        yield driver


# -- driver only --------------------------------------------------------------------------


def test_cancel_stop_commands_leave_within_100_ms(backend):
    start = position(backend)
    handle = send(backend, offset(start, backend.long))
    wait_motion(backend, start)
    wait_future(handle.cancel_goal_async())
    res = backend.ros.result(handle)
    assert res.status == GoalStatus.STATUS_CANCELED
    took_ms = float(res.result.message.split("stopped ")[1].split(" ms")[0])
    assert took_ms <= 100.0, res.result.message  # measured by the node, request → stop acked


def test_moves_are_refused_until_referenced(backend):
    start = position(backend)
    assert backend.ros.result(send(backend, (1e-3, start[1], start[2]))).status == 4
    handle = backend.reference(x=True, y=False, theta=False)
    wait_motion(backend, position(backend))  # on its way back to the reference switch
    wait_future(handle.cancel_goal_async())
    res = backend.ros.result(handle)
    assert res.status == GoalStatus.STATUS_CANCELED
    assert list(res.result.referenced) == [False, True, True]
    refused = backend.ros.result(send(backend, position(backend)))
    assert refused.status == GoalStatus.STATUS_ABORTED and refused.result.error_code == 5
    assert "not referenced: stage_x_joint" in refused.result.message
    res = backend.ros.result(backend.reference(x=True, y=False, theta=False))
    assert res.status == GoalStatus.STATUS_SUCCEEDED and list(res.result.referenced) == [True] * 3
    # a joint state sampled before the result was sent may arrive after it: the stamps select
    since = backend.ros.node.get_clock().now().nanoseconds * 1e-9
    after = wait_for(
        lambda: [m for m in backend.joint_states[-10:] if stamp(m) > since and len(m.name) == 3],
        what="a joint state sampled after the reference",
    )
    assert after[0].position[0] == pytest.approx(0.0, abs=1e-9)  # the switch is at 0 mm


@pytest.mark.parametrize(
    ("target", "kind", "options", "words"),
    [
        ("pi_x", "no_reply", {}, "no reply"),
        ("pi_y", "garbled", {}, "garbled reply"),
        ("mcs", "truncated", {}, "truncated reply"),
        ("pi_x", "delay", {"seconds": 3 * COMMAND_TIMEOUT}, "slow reply"),
    ],
)
def test_reply_fault_during_a_move_aborts_cleanly(backend, target, kind, options, words):
    start = position(backend)
    handle = send(backend, offset(start, backend.long))
    wait_motion(backend, start)
    backend.inject(target, kind, **options)
    res = backend.ros.result(handle)
    assert res.status == GoalStatus.STATUS_ABORTED
    assert words in res.result.message and "stages stopped" in res.result.message
    _works_again(backend)


def test_controller_error_aborts_with_its_code(backend):
    backend.inject("pi_x", "error", code=1024)  # refuses the next set command: the MOV
    res = backend.ros.result(send(backend, offset(position(backend), backend.short)))
    assert res.status == GoalStatus.STATUS_ABORTED and res.result.error_code == 1024
    assert "motion error" in res.result.message and "MOV" in res.result.message
    _works_again(backend)


def test_stuck_axis_aborts_on_timeout(backend):
    backend.inject("mcs", "stuck", count=-1)
    try:
        res = backend.ros.result(send(backend, offset(position(backend), backend.short), 1.0))
        assert res.status == GoalStatus.STATUS_ABORTED
        assert "timeout" in res.result.message and "stage_theta_joint" in res.result.message
    finally:
        backend.clear("mcs")
    _works_again(backend)


def test_disconnect_aborts_reports_and_reconnects_without_moving(backend):
    start = position(backend)
    target = (start[0], -3e-3 if start[1] > 0 else 3e-3, start[2])  # >= 2 s of Y travel
    handle = send(backend, target)
    wait_motion(backend, start)
    backend.inject("pi_y", "disconnect")  # the port stays away until we bring it back
    res = backend.ros.result(handle)
    assert res.status == GoalStatus.STATUS_ABORTED and "disconnected" in res.result.message
    assert list(backend.info().connected) == [True, False, True]
    partial = backend.ros.wait_for_message(
        JointState, "/xyt/joint_states", lambda m: "stage_y_joint" not in m.name
    )
    assert list(partial.name) == ["stage_x_joint", "stage_theta_joint"]
    refused = backend.ros.result(send(backend, start))
    assert refused.status == GoalStatus.STATUS_ABORTED and "stage_y_joint disconnected" in (
        refused.result.message
    )
    send_control(backend.control, {"op": "reconnect", "target": "pi_y"})
    wait_for(lambda: all(backend.info().connected), 30, "the reconnect")
    # The Y controller kept moving while its port was away; on reconnecting the
    # driver halts that left-over motion and commands nothing itself.
    settled = position(backend)
    assert abs(settled[1] - target[1]) > 1e-4
    latest(backend, 10)
    assert position(backend) == pytest.approx(settled, abs=1e-9)
    _works_again(backend)


def _works_again(backend) -> None:
    assert backend.alive()
    target = offset(position(backend), backend.short)
    res = backend.ros.result(send(backend, target))
    assert res.status == GoalStatus.STATUS_SUCCEEDED, res.result.message
    assert (res.result.x, res.result.y, res.result.theta) == pytest.approx(target, abs=1e-5)


@pytest.mark.parametrize(
    ("params", "name"),
    [
        ({"x_min": 1e-3, "x_max": -1e-3}, "x_min"),
        ({"publish_rate": 0.0}, "publish_rate"),
        ({"x_port": "/dev/ttyS9", "y_port": "/dev/ttyS9"}, "x_address"),
    ],
)
def test_nonsensical_parameters_are_refused_at_start(params, name):
    proc = NodeProcess("xyt_driver", "driver_node", params=params)
    try:
        assert proc.wait(timeout=60) == 2
        assert f"parameter '{name}'" in proc.output()
    finally:
        proc.stop()
