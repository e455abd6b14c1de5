"""self_calib --camera-aoi: the camera reads an AOI around the fixed point for the
sequence and the full frame after it (sim_camera as its own process)."""

from __future__ import annotations

import numpy as np
import pytest

# nodes as processes over DDS
pytestmark = pytest.mark.ros

pytest.importorskip("xyt_interfaces", reason="needs the built workspace (scripts/setup.sh)")

from geometry_msgs.msg import PointStamped  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import CameraInfo  # noqa: E402
from xyt_calibration.self_calib import EXIT_FAILED, EXIT_OK, parse, with_camera_aoi  # noqa: E402
from xyt_core.model.kinematics import image_to_robot  # noqa: E402
from xyt_core.model.paper import PAPER_CAMERA  # noqa: E402
from xyt_testing.ros import NodeProcess, wait_for  # noqa: E402

RELIABLE = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)


def test_camera_aoi_needs_the_fixed_point():
    args = parse(["self", "--camera-aoi", "/sim_camera"])
    assert with_camera_aoi(None, args, lambda: pytest.fail("ran without an AOI")) == EXIT_FAILED


def test_the_sequence_runs_on_the_aoi_and_the_camera_gets_its_full_frame_back(ros):
    proc = NodeProcess("xyt_vision", "sim_camera", params={"frame_rate": 10.0})
    try:
        tip_pub = ros.node.create_publisher(PointStamped, "/xyt/sim/ground_truth/tool_tip", 10)
        infos = ros.collect(CameraInfo, "/camera/camera_info", RELIABLE)
        tip = PointStamped()
        p = image_to_robot(np.array([511.5, 383.5]), PAPER_CAMERA)
        tip.point.x, tip.point.y = float(p[0]), float(p[1])

        def frames_with(width):
            tip_pub.publish(tip)
            return infos and infos[-1].width == width

        wait_for(lambda: frames_with(1024), 60, "full frames")
        seen = []

        def sequence():
            wait_for(lambda: frames_with(400), 60, "frames of the AOI")
            seen.append(infos[-1])
            return EXIT_OK

        args = parse(["self", "--target", "511.5", "383.5", "--camera-aoi", "/sim_camera"])
        assert with_camera_aoi(ros.node, args, sequence) == EXIT_OK
        roi = seen[0].roi
        assert (roi.x_offset, roi.y_offset, roi.width, roi.height) == (312, 224, 400, 320)
        wait_for(lambda: frames_with(1024), 60, "full frames after the sequence")
    finally:
        assert proc.stop() in (0, -2, 130), proc.output()
