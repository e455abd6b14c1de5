"""sim_camera on an error budget: the sphere is imaged where the bench's optics put it."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("xyt_interfaces", reason="needs the built workspace (scripts/setup.sh)")

from geometry_msgs.msg import PointStamped  # noqa: E402
from rcl_interfaces.srv import GetParameters  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import Image  # noqa: E402
from xyt_core.model.kinematics import image_to_robot, robot_to_image  # noqa: E402
from xyt_core.model.paper import PAPER_CAMERA  # noqa: E402
from xyt_sim.budget import load_budget  # noqa: E402
from xyt_sim.errors import realise  # noqa: E402
from xyt_sim.optics import Camera, image_point, renderer_arguments  # noqa: E402
from xyt_testing.ros import NodeProcess, WaitTimeout, wait_for  # noqa: E402
from xyt_vision.centroid import find_sphere  # noqa: E402
from xyt_vision.image_convert import image_to_array  # noqa: E402

pytestmark = pytest.mark.ros

TIP_TOPIC = "/xyt/sim/ground_truth/tool_tip"
RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
CAMERA = Camera(
    float(PAPER_CAMERA.scale),
    float(PAPER_CAMERA.zeta),
    float(PAPER_CAMERA.u0),
    float(PAPER_CAMERA.v0),
)


def _frame_of(ros, tip_xy, stamp_sec):
    """Publish the tool tip until a frame of it arrives; the frame as an array."""
    tip_pub = ros.node.create_publisher(PointStamped, TIP_TOPIC, 10)
    tip = PointStamped()
    tip.point.x, tip.point.y = float(tip_xy[0]), float(tip_xy[1])
    tip.header.stamp.sec = stamp_sec

    def got():
        tip_pub.publish(tip)
        try:
            return ros.wait_for_message(
                Image, "/camera/image_raw", lambda m: m.header.stamp.sec == stamp_sec, 2.0, RELIABLE
            )
        except WaitTimeout:
            return None

    f = wait_for(got, 60, "a frame of the tool tip")
    return image_to_array(f.height, f.width, f.encoding, f.step, f.data, f.is_bigendian)


def test_distortion_only_budget_images_the_sphere_where_the_bench_optics_say(ros, tmp_path):
    budget_file = tmp_path / "distortion.yaml"
    budget_file.write_text("base: zero\ncamera:\n  distortion_k1: 0.02\n  blur_sigma_px: 1.2\n")
    budget = load_budget(budget_file)
    proc = NodeProcess(
        "xyt_vision",
        "sim_camera",
        params={"frame_rate": 20.0, "error_budget": str(budget_file), "budget_seed": 3},
    )
    try:
        # far from the optical centre (511.5, 383.5), where k1 = 2 % moves it ~3 px
        p = image_to_robot(np.array([200.0, 160.0]), PAPER_CAMERA)
        image = _frame_of(ros, p, 42)
        d = find_sphere(image)
        assert d.found, d.reason
        truth = image_point(p, CAMERA, realise(budget, 3), 0.0)
        plain = robot_to_image(p, PAPER_CAMERA)
        assert np.hypot(*(truth - plain)) > 2.0  # the distortion is there to be seen
        assert abs(d.u - truth[0]) < 0.05 and abs(d.v - truth[1]) < 0.05, (d.u, d.v, truth)
        # the budget's render figures reached the renderer (zero base: no noise at all)
        reply = ros.call(
            GetParameters,
            "/sim_camera/get_parameters",
            GetParameters.Request(names=["blur_sigma_px", "read_noise_e", "error_budget"]),
        )
        assert reply.values[0].double_value == renderer_arguments(budget)["blur_sigma_px"]
        assert reply.values[1].double_value == 0.0
        assert reply.values[2].string_value == str(budget_file)
    finally:
        assert proc.stop() in (0, -2, 130), proc.output()


def test_unknown_budget_key_ends_start_up_naming_it(tmp_path):
    budget_file = tmp_path / "typo.yaml"
    budget_file.write_text("camera:\n  distortion_k7: 0.01\n")
    proc = NodeProcess("xyt_vision", "sim_camera", params={"error_budget": str(budget_file)})
    try:
        assert proc.wait(60) == 2
        assert "camera.distortion_k7" in proc.output()
    finally:
        proc.stop()
