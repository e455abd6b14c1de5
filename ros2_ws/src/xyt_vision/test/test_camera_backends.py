"""Every camera backend against one suite (camera_suite), then what each adds: the GenICam
backend on the genicam wheel's real GenTL producer (viky.cti), V4L2 through OpenCV's
capture on a video file, the simulator's AOI readout model, recorded images. No ROS."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from camera_suite import *  # noqa: F403
from camera_suite import Camera
from xyt_testing.wait import wait_for
from xyt_vision.camera_backend import (
    Aoi,
    DeviceBusy,
    DeviceLost,
    DeviceNotFound,
    ParameterRefused,
    ProducerError,
    aoi_around,
)
from xyt_vision.camera_stream import CameraStream
from xyt_vision.genicam_backend import GenICamBackend, check_producer, default_cti
from xyt_vision.readout import STINGRAY_F125
from xyt_vision.recorded_backend import EndOfRecording, RecordedBackend
from xyt_vision.render import MicroscopeRenderer
from xyt_vision.sim_backend import SimBackend
from xyt_vision.v4l2_backend import V4L2Backend

BACKENDS = ["genicam", "v4l2", "sim", "recorded"]


def _video(path, frames=6, size=(160, 120)):
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, size)
    for k in range(frames):
        writer.write(np.full((size[1], size[0], 3), 30 * (k + 1), np.uint8))
    writer.release()
    return path


def _make(kind, tmp_path):
    if kind == "genicam":
        b = GenICamBackend({"serial_number": "1", "pixel_format": "Mono8", "frame_rate": 60.0})
        return b, Camera(b, "mono8", ("aoi_width", 5000), "cti_file", 50.0)
    if kind == "v4l2":
        b = V4L2Backend({"device": str(_video(tmp_path / "clip.avi")), "frame_rate": 60.0})
        return b, Camera(b, "mono8", ("frame_rate", -1.0), "device", 50.0)
    if kind == "sim":
        b = SimBackend(MicroscopeRenderer(width=320, height=240, bit_depth=12, seed=1))
        b.set_parameter("frame_rate", 60.0)
        return b, Camera(b, "mono16", ("aoi_height", 10_000), "device_clock", 50.0)
    folder = tmp_path / "images"
    folder.mkdir()
    for k in range(3):
        cv2.imwrite(str(folder / f"f{k}.png"), np.full((48, 64), 50 * k, np.uint8))
    b = RecordedBackend({"path": str(folder), "loop": True, "frame_rate": 60.0})
    return b, Camera(b, "mono8", ("frame_rate", 0.0), "path", 50.0)


@pytest.fixture(params=BACKENDS)
def camera(request, tmp_path):
    backend, cam = _make(request.param, tmp_path)
    backend.open()
    backend.start()
    try:
        yield cam
    finally:
        backend.stop()
        backend.close()


# -- GenICam on the real GenTL producer viky.cti -----------------------------------------


def test_genicam_opens_by_index_and_by_serial_and_names_what_it_found():
    for settings, serial in (({"device_index": 2}, "2"), ({"serial_number": "0"}, "0")):
        b = GenICamBackend(settings)
        b.open()
        try:
            assert f"serial {serial}" in b.device_label
        finally:
            b.close()
    with pytest.raises(DeviceNotFound, match="no camera with serial number '9'; found: .*serial 0"):
        GenICamBackend({"serial_number": "9"}).open()
    with pytest.raises(DeviceNotFound, match="device_index 7: the producer found 3 camera"):
        GenICamBackend({"device_index": 7}).open()


def test_genicam_a_device_open_elsewhere_is_busy():
    first = GenICamBackend({"device_index": 0})
    first.open()
    try:
        with pytest.raises(DeviceBusy, match="open in another program"):
            GenICamBackend({"device_index": 0}).open()
    finally:
        first.close()


def test_genicam_producer_missing_or_not_gentl(tmp_path):
    with pytest.raises(ProducerError, match="does not exist"):
        check_producer(str(tmp_path / "vendor.cti"))
    (tmp_path / "junk.cti").write_bytes(b"not a library")
    with pytest.raises(ProducerError, match="cannot be loaded"):
        check_producer(str(tmp_path / "junk.cti"))
    # a real shared library without GenTL's C interface (harvesters' update() segfaults on it)
    (other,) = Path(np.__file__).parent.glob("_core/_rational_tests*.so")
    with pytest.raises(ProducerError, match="is not a GenTL producer .*GCInitLib"):
        check_producer(str(other))
    check_producer(default_cti())


def test_genicam_features_set_read_back_and_refused_by_name():
    b = GenICamBackend({"device_index": 1, "features": ["AcquisitionFrameRate=25.0"]})
    b.open()
    try:
        assert b.feature("AcquisitionFrameRate") == pytest.approx(25.0)
        b.start()
        b.set_parameter("aoi_width", 320)
        b.set_parameter("aoi_height", 240)
        frame = b.grab(5.0)
        assert (frame.aoi.width, frame.aoi.height, frame.image.shape) == (320, 240, (240, 320))
        assert b.feature("Width") == 320
        with pytest.raises(ParameterRefused, match="no GenApi feature ExposureTime"):
            b.set_parameter("exposure_s", 0.01)  # viky has no ExposureTime
        with pytest.raises(ParameterRefused, match="PixelFormat takes one of RGBa8, Mono8"):
            b.set_parameter("pixel_format", "Mono12")
        assert b.grab(5.0).image.shape == (240, 320)  # the stream went on
        b.set_aoi(Aoi(0, 0, 200, 100))  # the four at once, the stream restarted
        assert b.grab(5.0).image.shape == (100, 200)
        with pytest.raises(ParameterRefused, match="aoi_x .*no GenApi feature OffsetX"):
            b.set_aoi(Aoi(16, 0, 200, 100))  # viky's AOI has no offsets
        assert b.grab(5.0).image.shape == (100, 200)
    finally:
        b.close()
    for entry, words in (
        ("NoSuchFeature=1", "no GenApi feature NoSuchFeature"),
        ("PayloadSize=9", "not writable"),
    ):
        with pytest.raises(ParameterRefused, match=words):
            GenICamBackend({"device_index": 1, "features": [entry]}).open()


def test_genicam_colour_converted_to_bgr8_or_grey():
    b = GenICamBackend({"device_index": 0, "pixel_format": "RGBa8", "colour": True})
    b.open()
    b.start()
    try:
        colour = b.grab(5.0)
        assert colour.encoding == "bgr8" and colour.image.shape[2] == 3
        b.set_parameter("colour", False)
        grey = b.grab(5.0)
        assert grey.encoding == "mono8" and grey.image.ndim == 2
        b.set_parameter("pixel_format", "Mono8")
        assert b.grab(5.0).encoding == "mono8"
    finally:
        b.close()


def test_genicam_stop_restart_and_unplug_reconnects():
    b = GenICamBackend({"device_index": 2, "frame_rate": 50.0})
    frames = []
    stream = CameraStream(b, lambda f, s: frames.append((f, s)), first_backoff_s=0.05)
    stream.start()
    try:
        wait_for(lambda: len(frames) >= 3, 30, "frames from viky")
        b.stop()
        b.start()  # stop and restart under the stream
        n = len(frames)
        wait_for(lambda: len(frames) >= n + 3, 30, "frames after a restart")
        b.unplug()
        wait_for(lambda: stream.counts.reconnects >= 1, 30, "a reconnect")
        n = len(frames)
        wait_for(lambda: len(frames) >= n + 3, 30, "frames after the reconnect")
        assert stream.state == "streaming" and stream.last_gap_s is not None
        assert stream.counts.failures >= 1
        assert all(f.encoding == "mono8" for f, _ in frames)
    finally:
        stream.stop()


# -- V4L2 through OpenCV --------------------------------------------------------------


def test_v4l2_missing_device_is_named():
    with pytest.raises(DeviceNotFound, match="V4L2 device /dev/video9 does not exist"):
        V4L2Backend({"device": "/dev/video9"}).open()


def test_v4l2_file_frames_come_in_order_and_loop(tmp_path):
    b = V4L2Backend({"device": str(_video(tmp_path / "c.avi", frames=3)), "frame_rate": 200.0})
    b.open()
    b.start()
    try:
        means = [float(b.grab(5.0).image.mean()) for _ in range(4)]
        assert means == pytest.approx([30, 60, 90, 30], abs=4)
    finally:
        b.close()


# -- the simulator ---------------------------------------------------------------------


def test_sim_aoi_crops_the_render_and_raises_the_rate_by_the_readout_model():
    r = MicroscopeRenderer(width=1024, height=768, photon_noise=False, read_noise_e=0.0, seed=2)
    b = SimBackend(r, settings={"readout_model": "stingray_f125", "frame_rate": 1000.0})
    assert 1.0 / b.frame_period_s == pytest.approx(37.40, abs=0.01)  # the manual's 768 rows
    full = b.frame_at(0)
    aoi = aoi_around(512.0, 384.0, 150, 120, b.sensor_size)
    b.set_aoi(aoi)
    assert (aoi.width, aoi.height) == (300, 240)
    assert 1.0 / b.frame_period_s == pytest.approx(84.27, abs=0.02)  # the manual's 240 rows
    crop = b.frame_at(0)
    assert crop.aoi == aoi and crop.image.shape == (240, 300)
    assert np.array_equal(crop.image, full.image[aoi.y : aoi.y + 240, aoi.x : aoi.x + 300])
    with pytest.raises(ParameterRefused, match="exceeds the sensor"):
        b.set_aoi(Aoi(900, 0, 300, 100))
    b.set_parameter("exposure_s", 0.05)
    assert 1.0 / b.frame_period_s == pytest.approx(20.0)  # a frame is no shorter than its exposure
    assert "longer than the frame period" in b.warnings[0]


def test_readout_model_reproduces_the_manual_table():
    # Guppy PRO F-125 (ICX445) table: AOI height -> theoretical CCD frames/s
    for rows, fps in ((964, 31.00), (768, 37.40), (480, 53.69), (120, 117.82), (2, 193.61)):
        assert STINGRAY_F125.max_frame_rate(rows) == pytest.approx(fps, abs=0.02)
    with pytest.raises(ValueError, match="outside 1..964"):
        STINGRAY_F125.readout_s(965)


def test_aoi_around_stays_on_the_sensor_and_aligned():
    a = aoi_around(5.0, 760.0, 100, 100, (1024, 768))
    assert a == Aoi(0, 568, 200, 200)
    assert a.within(1024, 768) is None and a.x % 4 == a.y % 4 == 0


def test_stream_counts_gaps_in_the_device_counter_as_dropped():
    b = SimBackend(MicroscopeRenderer(width=64, height=48, seed=0))
    b.set_parameter("frame_rate", 200.0)
    got = []
    stream = CameraStream(b, lambda f, s: got.append(f))
    original = b.frame_at

    def skipping(now_ns):
        frame = original(now_ns)
        if frame is not None and frame.sequence % 3 == 0:
            b._sequence += 2  # the device counter jumps: two frames lost on the way
        return frame

    b.frame_at = skipping
    stream.start()
    try:
        wait_for(lambda: len(got) >= 10, 30, "frames")
    finally:
        stream.stop()
    assert stream.counts.dropped >= 2 * (len(got) // 3 - 1)


# -- recorded images -------------------------------------------------------------------


def test_recorded_ends_or_loops(tmp_path):
    folder = tmp_path / "r"
    folder.mkdir()
    for k in range(2):
        cv2.imwrite(str(folder / f"{k}.png"), np.full((8, 8), 100 + k, np.uint8))
    b = RecordedBackend({"path": str(folder)})
    b.open()
    b.start()
    assert [int(b.next_frame().image[0, 0]) for _ in range(2)] == [100, 101]
    with pytest.raises(EndOfRecording):
        b.next_frame()
    with pytest.raises(DeviceNotFound, match="does not exist"):
        RecordedBackend({"path": str(tmp_path / "none")}).open()
    with pytest.raises(DeviceLost):
        RecordedBackend({"path": str(folder)}).grab(0.1)
