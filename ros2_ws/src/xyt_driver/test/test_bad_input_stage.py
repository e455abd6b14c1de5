"""Bad goals and requests to the stage interface over DDS, each refused with a reason:
sim_stage and driver_node.

Both backends in one module (one process each, the driver on the controller
emulators): every bad goal of `xyt_testing.bad_input.stage_corpus` is refused
with a short reason, nothing hangs, and each node still answers afterwards.
"""

from __future__ import annotations

import os

import pytest

pytest.importorskip("xyt_interfaces", reason="needs the built workspace (scripts/setup.sh)")

from xyt_interfaces.srv import GetControllerInfo  # noqa: E402
from xyt_testing.bad_input import send_all, stage_corpus  # noqa: E402
from xyt_testing.ros import NodeProcess, RosHarness, wait_for  # noqa: E402

from conftest import fresh_link_dir  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.slow]


def _check(ros: RosHarness, node: NodeProcess) -> None:
    ros.call(GetControllerInfo, "/xyt/controller_info", GetControllerInfo.Request(), timeout=60.0)
    tally = send_all(ros, stage_corpus(), timeout=30.0)
    assert tally.hangs == 0 and tally.problems == [], "\n".join(tally.problems)
    assert tally.answered == tally.sent >= 25
    info = ros.call(GetControllerInfo, "/xyt/controller_info", GetControllerInfo.Request())
    assert len(info.axes) == 3 and node.returncode is None


def test_sim_stage_refuses_every_bad_goal():
    node = NodeProcess("xyt_driver", "sim_stage")
    ros = RosHarness("bad_input_sim_stage")
    try:
        _check(ros, node)
    finally:
        ros.close()
        assert node.stop() in (None, 0), node.output()[-3000:]


def test_driver_node_on_the_emulators_refuses_every_bad_goal():
    link_dir = fresh_link_dir()
    emulators = NodeProcess("xyt_driver", "emulate_controllers", ["--link-dir", link_dir])
    node = ros = None
    try:
        control = os.path.join(link_dir, "control.sock")
        wait_for(lambda: os.path.exists(control), 60, "the emulators' control socket")
        params = {
            "x_port": os.path.join(link_dir, "pi_x"),
            "y_port": os.path.join(link_dir, "pi_y"),
            "theta_port": os.path.join(link_dir, "mcs"),
            "command_timeout": 1.0,
        }
        node = NodeProcess("xyt_driver", "driver_node", params=params)
        ros = RosHarness("bad_input_driver")
        _check(ros, node)
    finally:
        if ros is not None:
            ros.close()
        code = node.stop() if node is not None else None
        emulators.stop()
        assert code in (None, 0), node.output()[-3000:]
