"""calibration_node alone (no driver, no camera): /robot_description and the markers switch.

A single calibration_node process (cheap, no simulated graph): with a scale-only
calibration in its store it publishes the nominal-geometry URDF latched (a late
subscriber gets it, byte for byte what `calibration_urdf` writes with the
driver configuration's limits, since no driver answers), and with
``publish_markers:=false`` it has no marker publisher and sends nothing, until the
parameter is set true; set false again, it stops. The graph tests
(test_calibration_node.py) check the calibrated URDF and the markers' values.
"""

from __future__ import annotations

import io
import time

import pytest

pytest.importorskip("xyt_interfaces", reason="needs the built workspace (scripts/setup.sh)")

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rcl_interfaces.msg import Parameter as ParameterMsg  # noqa: E402
from rcl_interfaces.msg import ParameterType, ParameterValue  # noqa: E402
from rcl_interfaces.srv import SetParameters  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from std_msgs.msg import String  # noqa: E402
from visualization_msgs.msg import MarkerArray  # noqa: E402
from xyt_core.model.kinematics import tool_tip_position  # noqa: E402
from xyt_core.model.urdf import DRIVER_LIMITS, NOMINAL_KINEMATICS, calibration_urdf  # noqa: E402
from xyt_core.records.calibration import Calibration  # noqa: E402
from xyt_core.records.store import CalibrationStore  # noqa: E402
from xyt_testing.ros import NodeProcess, wait_for  # noqa: E402

yourdfpy = pytest.importorskip("yourdfpy")

pytestmark = [pytest.mark.ros]

LATCHED = QoSProfile(
    depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL, reliability=ReliabilityPolicy.RELIABLE
)
MARKERS = "/xyt_calibration/markers"


@pytest.fixture
def lone_node(tmp_path):
    """calibration_node with a scale-only calibration stored and publish_markers:=false."""
    store = CalibrationStore(tmp_path / "calibration")
    cal = Calibration(method="none", scale=0.95e-6, extra={"scale_std": 1e-9})
    store.save(cal)
    node = NodeProcess(
        "xyt_calibration",
        "calibration_node",
        params={
            "store_dir": str(store.directory),
            "data_dir": str(tmp_path / "sessions"),
            "report_dir": str(tmp_path / "reports"),
            "publish_markers": False,
            "service_timeout": 1.0,
        },
    )
    try:
        yield node, store.load()
    finally:
        node.stop()


def _set_markers(ros, value: bool) -> None:
    param = ParameterMsg(
        name="publish_markers",
        value=ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=value),
    )
    response = ros.call(
        SetParameters,
        "/calibration_node/set_parameters",
        SetParameters.Request(parameters=[param]),
        timeout=30.0,
    )
    assert response.results[0].successful, response.results[0].reason


def _stamp(msg) -> float:
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


def test_late_subscriber_gets_the_nominal_urdf_and_markers_obey_the_switch(ros, lone_node):
    node, cal = lone_node
    diagnostics = ros.collect(DiagnosticArray, "/diagnostics", 10)
    wait_for(lambda: len(diagnostics) >= 1, 60, f"the node's diagnostics ({node.output()[-500:]})")

    # Latched: subscribed only now, after the node published at start-up.
    msg = ros.wait_for_message(String, "/robot_description", timeout=30.0, qos=LATCHED)
    expected = calibration_urdf(cal, DRIVER_LIMITS)
    assert msg.data == expected.xml
    assert "no kinematics" in msg.data and "nominal geometry" in msg.data
    robot = yourdfpy.URDF.load(
        io.BytesIO(msg.data.encode()), build_scene_graph=True, load_meshes=False
    )
    q = (1.2e-4, -3.0e-4, 2.1)
    robot.update_cfg(q)
    tip = robot.get_transform("tool_tip", "base_link")[:2, 3]
    assert tip == pytest.approx(tuple(tool_tip_position(*q, NOMINAL_KINEMATICS)), abs=1e-12)
    assert robot.joint_map["stage_x_joint"].limit.upper == DRIVER_LIMITS.x_max
    wait_for(lambda: "nominal geometry" in node.output(), 30, "the notes in the node's log")

    # publish_markers:=false: no publisher at all, nothing arrives.
    markers = ros.collect(MarkerArray, MARKERS, 10)
    seen = len(diagnostics)
    wait_for(lambda: len(diagnostics) >= seen + 3, 30, "three more diagnostics (>= 2 s)")
    assert ros.node.count_publishers(MARKERS) == 0
    assert markers == []

    # Switched on: a publisher appears and (an empty state) arrives, twice a second.
    _set_markers(ros, True)
    wait_for(lambda: len(markers) >= 2, 30, "markers after publish_markers:=true")
    assert all(m.markers[0].action == m.markers[0].DELETEALL for m in markers)
    assert all(m.markers[0].header.frame_id == "base_link" for m in markers)

    # Switched off: none made after the parameter was set (a publication under way
    # finishes first, so every later message is stamped before the answer).
    _set_markers(ros, False)
    off = time.time()
    seen = len(diagnostics)
    wait_for(lambda: len(diagnostics) >= seen + 3, 30, "three more diagnostics (>= 2 s)")
    assert all(_stamp(m.markers[0]) < off for m in markers)
