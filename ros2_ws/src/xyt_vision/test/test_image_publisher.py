"""image_publisher as its own process: a folder and a video replayed on /camera/image_raw."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

pytest.importorskip("xyt_interfaces", reason="needs the built workspace (scripts/setup.sh)")

from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import CameraInfo, Image  # noqa: E402
from xyt_testing.ros import NodeProcess, wait_for  # noqa: E402
from xyt_vision.image_convert import image_to_array  # noqa: E402
from xyt_vision.render import MicroscopeRenderer  # noqa: E402

RELIABLE = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)


def _array(msg):
    return image_to_array(msg.height, msg.width, msg.encoding, msg.step, msg.data, msg.is_bigendian)


def test_folder_is_published_in_name_order_then_the_node_exits(ros, tmp_path):
    r = MicroscopeRenderer(seed=9)
    images = [r.render(300.0 + 100 * k, 400.0) for k in range(3)]
    for k, img in enumerate(images):
        cv2.imwrite(str(tmp_path / f"frame_{k:03d}.png"), img)
    infos = ros.collect(CameraInfo, "/camera/camera_info", RELIABLE)
    got = ros.collect(Image, "/camera/image_raw", RELIABLE)
    proc = NodeProcess(
        "xyt_vision",
        "image_publisher",
        [str(tmp_path), "--rate", "20", "--frame-id", "scope"],
        params={"wait_for_subscriber": True},
    )
    try:
        assert proc.wait(60) == 0, proc.output()
        wait_for(lambda: len(got) >= 3, 60, "three images")
        assert len(got) == 3
        for msg, img in zip(got, images, strict=True):
            assert (msg.encoding, msg.width, msg.height) == ("mono8", 1024, 768)
            assert msg.header.frame_id == "scope"
            assert np.array_equal(_array(msg), img)
        stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in got]
        assert stamps == sorted(stamps) and stamps[0] > 0
        # each image's camera_info carries its header ("this frame was taken");
        # the info subscription may match after the first frames went out
        wait_for(lambda: len(infos) >= 1, 30, "a camera_info")
        for info in infos:
            stamp = info.header.stamp.sec * 10**9 + info.header.stamp.nanosec
            assert stamp in stamps and info.header.frame_id == "scope"
            assert (info.width, info.height) == (1024, 768)
    finally:
        proc.stop()


def test_video_loops(ros, tmp_path):
    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 7.5, (64, 48))
    for k in range(3):
        writer.write(np.full((48, 64, 3), 60 * (k + 1), np.uint8))
    writer.release()
    got = ros.collect(Image, "/camera/image_raw", RELIABLE)
    proc = NodeProcess(
        "xyt_vision",
        "image_publisher",
        params={"path": str(path), "rate": 30.0, "loop": True, "wait_for_subscriber": True},
    )
    try:
        wait_for(lambda: len(got) >= 7, 60, "seven frames of a looping 3-frame video")
        means = [float(_array(m).mean()) for m in got[:7]]
        assert got[0].encoding == "mono8"
        assert means[:3] == pytest.approx([60, 120, 180], abs=4)
        assert means[3:6] == pytest.approx(means[:3], abs=1) and means[6] == pytest.approx(
            60, abs=4
        )
        assert proc.returncode is None  # looping: still running
    finally:
        assert proc.stop() in (0, -2, 130), proc.output()


@pytest.mark.parametrize(
    "args,message",
    [
        (["/nonexistent/xyt/images"], "does not exist"),
        ([], "no image source"),
        (["<tmp_path>", "--rate", "0"], "--rate must be > 0"),
    ],
)
def test_unusable_sources_end_with_the_reason(tmp_path, args, message):
    args = [str(tmp_path) if a == "<tmp_path>" else a for a in args]
    proc = NodeProcess("xyt_vision", "image_publisher", args)
    try:
        assert proc.wait(60) == 2
        assert message in proc.output()
    finally:
        proc.stop()


def test_empty_folder(tmp_path):
    proc = NodeProcess("xyt_vision", "image_publisher", [str(tmp_path)])
    try:
        assert proc.wait(60) == 2
        assert "holds no images" in proc.output()
    finally:
        proc.stop()
