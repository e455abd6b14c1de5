"""vision_node reports centroids in sensor pixels when the camera reads an AOI: the
offset of each frame's /camera/camera_info roi is added (two processes over DDS)."""

from __future__ import annotations

import time

import numpy as np
import pytest

# nodes as processes over DDS
pytestmark = pytest.mark.ros

pytest.importorskip("xyt_interfaces", reason="needs the built workspace (scripts/setup.sh)")

from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import CameraInfo, Image  # noqa: E402
from xyt_interfaces.msg import Centroid  # noqa: E402
from xyt_testing.ros import NodeProcess, wait_for  # noqa: E402
from xyt_vision.frame_info import CAMERA_INFO_QOS, frame_info  # noqa: E402
from xyt_vision.image_convert import array_to_image_fields  # noqa: E402
from xyt_vision.render import MicroscopeRenderer  # noqa: E402

RELIABLE = QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE)


def test_centroid_of_an_aoi_frame_is_in_sensor_pixels(ros):
    proc = NodeProcess("xyt_vision", "vision_node", params={"reliable": True})
    try:
        pub = ros.node.create_publisher(Image, "/camera/image_raw", RELIABLE)
        info_pub = ros.node.create_publisher(CameraInfo, "/camera/camera_info", CAMERA_INFO_QOS)
        got = ros.collect(Centroid, "/xyt/centroid", 50)
        full = MicroscopeRenderer(seed=4).render(600.3, 300.7)
        x, y, w, h = 400, 160, 400, 320  # the AOI on the 1024 x 768 sensor
        cases = {
            1: (full, None),
            2: (np.ascontiguousarray(full[y : y + h, x : x + w]), (x, y, w, h)),
        }
        wait_for(
            lambda: pub.get_subscription_count() > 0 and info_pub.get_subscription_count() > 0,
            60,
            "vision_node's subscriptions",
        )

        sent = {}

        def answer(ns):
            """Publish frame ns and its camera_info (again every 0.5 s) until answered."""
            found = next((c for c in got if c.header.stamp.nanosec == ns), None)
            if found is None and time.monotonic() - sent.get(ns, 0.0) > 0.5:
                image, roi = cases[ns]
                msg = Image(**array_to_image_fields(image, "mono8"))
                msg.header.stamp.sec, msg.header.stamp.nanosec = 7, ns
                pub.publish(msg)
                info_pub.publish(frame_info(msg, roi))
                sent[ns] = time.monotonic()
            return found

        whole = wait_for(lambda: answer(1), 60, "the full frame's centroid")
        cropped = wait_for(lambda: answer(2), 60, "the AOI frame's centroid")
        assert whole.found and cropped.found, (whole.reason, cropped.reason)
        assert (cropped.u, cropped.v) == pytest.approx((whole.u, whole.v), abs=0.05)
        assert (cropped.u, cropped.v) == pytest.approx((600.3, 300.7), abs=0.05)
        assert cropped.u_binary == pytest.approx(whole.u_binary, abs=0.5)
    finally:
        assert proc.stop() in (0, -2, 130), proc.output()
