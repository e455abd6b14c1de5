"""The camera node's ROS interface, the same tests over every backend (as xyt_driver's
interface_suite does for the stages): camera_node as its own process over GenICam
(viky.cti, colour as bgr8), V4L2 (a video file through OpenCV's capture), recorded images
and the simulator. Encodings, CameraInfo with roi and binning and the image's header,
the frame_id parameter, increasing stamps, a bad value refused by name and value while
the stream goes on."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

# nodes as processes over DDS
pytestmark = pytest.mark.ros

pytest.importorskip("xyt_interfaces", reason="needs the built workspace (scripts/setup.sh)")

from rcl_interfaces.srv import SetParameters  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import CameraInfo, Image  # noqa: E402
from xyt_testing.ros import NodeProcess, wait_for  # noqa: E402
from xyt_vision.image_convert import image_to_array  # noqa: E402

RELIABLE = QoSProfile(depth=20, reliability=ReliabilityPolicy.RELIABLE)

#: backend -> (extra parameters, encoding, (setting, a value it refuses))
CASES = {
    "genicam": (
        {"device_index": 0, "pixel_format": "RGBa8", "colour": True, "frame_rate": 20.0},
        "bgr8",
        ("aoi_width", 5000),
    ),
    "v4l2": ({"frame_rate": 20.0}, "mono8", ("frame_rate", -1.0)),
    "recorded": ({"frame_rate": 20.0, "loop": True}, "mono8", ("frame_rate", 0.0)),
    "sim": ({"frame_rate": 10.0}, "mono8", ("aoi_height", 10_000)),
}


def _ns(stamp):
    return stamp.sec * 1_000_000_000 + stamp.nanosec


@pytest.fixture(scope="module", params=list(CASES))
def camera(request, tmp_path_factory):
    kind = request.param
    params, encoding, bad = CASES[kind]
    params = {"backend": kind, "frame_id": "scope", **params}
    tmp = tmp_path_factory.mktemp(kind)
    if kind == "v4l2":
        path = tmp / "clip.avi"
        writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 20.0, (160, 120))
        for k in range(5):
            writer.write(np.full((120, 160, 3), 40 * (k + 1), np.uint8))
        writer.release()
        params["device"] = str(path)
    if kind == "recorded":
        for k in range(3):
            cv2.imwrite(str(tmp / f"f{k}.png"), np.full((60, 80), 60 * (k + 1), np.uint8))
        params["path"] = str(tmp)
    proc = NodeProcess("xyt_vision", "camera_node", params=params)
    yield kind, encoding, bad
    assert proc.stop() in (0, -2, 130), proc.output()


def _frames(ros, n=3):
    images = ros.collect(Image, "/camera/image_raw", RELIABLE)
    infos = ros.collect(CameraInfo, "/camera/camera_info", RELIABLE)
    wait_for(lambda: len(images) >= n and len(infos) >= n, 60, f"{n} frames and camera_info")
    return images, infos


def _set(ros, name, value):
    req = SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()])
    return ros.call(SetParameters, "/camera_node/set_parameters", req).results[0]


def test_images_have_the_encoding_and_a_camera_info_with_roi(ros, camera):
    kind, encoding, _ = camera
    images, infos = _frames(ros)
    img = images[-1]
    assert img.encoding == encoding and img.header.frame_id == "scope"
    array = image_to_array(img.height, img.width, img.encoding, img.step, img.data)
    assert array.shape == (img.height, img.width)
    stamps = {_ns(i.header.stamp): i for i in infos}
    matched = [stamps[_ns(m.header.stamp)] for m in images if _ns(m.header.stamp) in stamps]
    assert matched, "no camera_info with an image's stamp"
    for info in matched:
        assert info.header.frame_id == "scope" and info.binning_x == info.binning_y == 1
        assert (info.roi.width, info.roi.height) == (info.width, info.height)
        assert info.roi.x_offset == info.roi.y_offset == 0


def test_stamps_increase(ros, camera):
    images, _ = _frames(ros, 5)
    stamps = [_ns(m.header.stamp) for m in images]
    assert all(b > a for a, b in zip(stamps, stamps[1:], strict=False)), stamps


def test_a_bad_value_is_refused_by_name_and_value_and_the_stream_goes_on(ros, camera):
    _, _, (name, value) = camera
    images, _ = _frames(ros, 1)
    result = _set(ros, name, value)
    assert not result.successful
    assert name in result.reason and repr(value) in result.reason
    n = len(images)
    wait_for(lambda: len(images) >= n + 2, 60, "frames after the refusal")


def test_frame_id_is_a_parameter(ros, camera):
    images, _ = _frames(ros, 1)
    assert _set(ros, "frame_id", "microscope").successful
    wait_for(lambda: images[-1].header.frame_id == "microscope", 60, "the new frame_id")
    assert _set(ros, "frame_id", "scope").successful
    assert not _set(ros, "frame_id", "").successful
