"""camera_node as its own process over the GenICam backend on the real GenTL producer
viky.cti: images and camera_info with roi, frame_id, a bad value refused by name and value
while the stream goes on, an AOI set through the parameters, a missing producer."""

from __future__ import annotations

import pytest

# nodes as processes over DDS
pytestmark = pytest.mark.ros

pytest.importorskip("xyt_interfaces", reason="needs the built workspace (scripts/setup.sh)")

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rcl_interfaces.srv import SetParameters  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import CameraInfo, Image  # noqa: E402
from xyt_testing.ros import NodeProcess, wait_for  # noqa: E402

RELIABLE = QoSProfile(depth=20, reliability=ReliabilityPolicy.RELIABLE)


def _ns(stamp):
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def _set(ros, name, value):
    req = SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()])
    return ros.call(SetParameters, "/camera_node/set_parameters", req).results[0]


def test_genicam_node_streams_refuses_by_name_and_value_and_sets_an_aoi(ros):
    images = ros.collect(Image, "/camera/image_raw", RELIABLE)
    infos = ros.collect(CameraInfo, "/camera/camera_info", RELIABLE)
    diags = ros.collect(DiagnosticArray, "/diagnostics", 20)
    proc = NodeProcess(
        "xyt_vision",
        "camera_node",
        params={
            "backend": "genicam",
            "serial_number": "2",
            "frame_id": "scope",
            "frame_rate": 20.0,
            "aoi_width": 320,
            "aoi_height": 200,
        },
    )
    try:
        wait_for(lambda: len(images) >= 3 and len(infos) >= 3, 60, "frames from viky")
        img = images[-1]
        assert (img.encoding, img.width, img.height, img.header.frame_id) == (
            "mono8",
            320,
            200,
            "scope",
        )
        info = next(i for i in infos if _ns(i.header.stamp) == _ns(img.header.stamp))
        assert (info.roi.width, info.roi.height, info.binning_x) == (320, 200, 1)
        stamps = [_ns(m.header.stamp) for m in images]
        assert all(b > a for a, b in zip(stamps, stamps[1:], strict=False))
        result = _set(ros, "aoi_width", 5000)
        assert not result.successful
        assert "aoi_width" in result.reason and "5000" in result.reason
        n = len(images)
        wait_for(lambda: len(images) >= n + 3, 60, "frames after a refused value")
        assert _set(ros, "aoi_height", 120).successful
        wait_for(lambda: images[-1].height == 120, 60, "frames of the new AOI")
        assert _set(ros, "frame_id", "other").successful
        wait_for(lambda: images[-1].header.frame_id == "other", 60, "the new frame_id")

        def camera_status():
            for arr in reversed(diags):
                for s in arr.status:
                    if s.name == "camera_node: camera":
                        return {kv.key: kv.value for kv in s.values}
            return None

        wait_for(
            lambda: camera_status() and "serial 2" in camera_status().get("device", ""),
            60,
            "camera diagnostics",
        )
        st = camera_status()
        assert int(st["frames_published"]) >= 6 and st["stamp_source"] == "arrival"
    finally:
        assert proc.stop() in (0, -2, 130), proc.output()


def test_missing_producer_ends_start_up_with_the_reason(tmp_path):
    proc = NodeProcess(
        "xyt_vision", "camera_node", params={"cti_file": str(tmp_path / "vendor.cti")}
    )
    try:
        assert proc.wait(60) == 2
        assert "vendor.cti" in proc.output() and "does not exist" in proc.output()
    finally:
        proc.stop()
