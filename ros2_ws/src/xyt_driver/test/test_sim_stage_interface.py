"""sim_stage must offer driver_node's interface: the shared suite on the simulated stage."""

from __future__ import annotations

import pytest

pytest.importorskip("xyt_interfaces", reason="needs the built workspace (scripts/setup.sh)")

from interface_suite import *  # noqa: E402, F403 - the shared interface tests
from interface_suite import Backend, latest  # noqa: E402
from xyt_testing.ros import NodeProcess, RosHarness  # noqa: E402

pytestmark = pytest.mark.ros


@pytest.fixture(scope="module")
def backend():
    # real time (no /clock), noise-free, so positions can be compared exactly
    node = NodeProcess(
        "xyt_driver",
        "sim_stage",
        params={
            "velocity": 1.5e-3,
            "angular_velocity": 1.0,
            "settle_time": 0.02,
            "repeatability": 0.0,
            "angular_repeatability": 0.0,
            "resolution": 0.0,
            "angular_resolution": 0.0,
            "backlash": 0.0,
        },
    )
    ros = RosHarness("sim_stage_interface_test")
    try:
        sim = Backend(
            ros=ros,
            alive=lambda: node.returncode is None,
            tolerance=(1e-8, 1e-8, 1e-8),
            short=(1e-4, 1e-4, 0.05),
            long=(4e-3, 3e-3, 1.5),
            beyond=(0.02, 0.0, 0.0),
        )
        latest(sim)
        yield sim
    finally:
        try:
            ros.close()
        finally:
            node.stop()
