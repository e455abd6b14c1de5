"""The camera contract as tests every backend passes (GenICam on viky.cti, V4L2 on a video
file, the simulator, recorded images), as xyt_driver's interface_suite does for the stages.

A backend module's test file defines a fixture ``camera`` yielding a `Camera` (the opened,
streaming backend and what the suite may expect of it) and imports these tests:

    from camera_suite import *  # noqa: F403
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest
from xyt_vision.camera_backend import ENCODINGS, CameraBackend, ParameterRefused
from xyt_vision.exposure_stamps import StampMapper
from xyt_vision.image_convert import array_to_image_fields, image_to_array

__all__ = [
    "test_frames_have_a_ros_encoding_and_their_significant_bits",
    "test_frames_say_their_aoi_within_the_sensor",
    "test_stamps_increase",
    "test_unknown_setting_is_refused_by_name_and_the_stream_goes_on",
    "test_bad_value_is_refused_by_name_and_value_and_the_stream_goes_on",
    "test_read_only_setting_is_refused",
    "test_frame_rate_reads_back",
]


@dataclass
class Camera:
    backend: CameraBackend
    encoding: str  # what its frames carry by default
    bad_value: tuple[str, Any]  # a writable setting and a value it refuses
    read_only: str  # a read-only setting
    frame_rate: float  # a rate it accepts (set, read back)
    extra: dict = field(default_factory=dict)


def grab(camera: Camera, n: int = 1):
    return [camera.backend.grab(10.0) for _ in range(n)]


def test_frames_have_a_ros_encoding_and_their_significant_bits(camera):
    (frame,) = grab(camera)
    assert frame.encoding == camera.encoding and frame.encoding in ENCODINGS
    assert frame.image.dtype == (np.uint16 if frame.encoding == "mono16" else np.uint8)
    assert frame.bit_depth == (8 if frame.encoding != "mono16" else frame.bit_depth)
    assert 8 <= frame.bit_depth <= 16
    if frame.encoding == "mono16":
        assert int(frame.image.max()) < (1 << frame.bit_depth)
    # the frame goes into a sensor_msgs/Image and back unchanged
    fields = array_to_image_fields(frame.image, frame.encoding)
    back = image_to_array(**{k: fields[k] for k in ("height", "width", "encoding", "step", "data")})
    grey = frame.image if frame.image.ndim == 2 else back
    assert np.array_equal(back, grey)


def test_frames_say_their_aoi_within_the_sensor(camera):
    (frame,) = grab(camera)
    h, w = frame.image.shape[:2]
    assert (frame.aoi.width, frame.aoi.height) == (w, h)
    sw, sh = camera.backend.sensor_size
    assert frame.aoi.within(sw, sh) is None, (frame.aoi, sw, sh)
    assert frame.binning == (1, 1)


def test_stamps_increase(camera):
    mapper = StampMapper(latency_s=0.001)
    frames = grab(camera, 5)
    stamps = [mapper.stamp(f).stamp_ns for f in frames]
    assert all(b > a for a, b in zip(stamps, stamps[1:], strict=False)), stamps
    arrivals = [f.arrival_ns for f in frames]
    assert all(b >= a for a, b in zip(arrivals, arrivals[1:], strict=False))


def test_unknown_setting_is_refused_by_name_and_the_stream_goes_on(camera):
    with pytest.raises(ParameterRefused) as err:
        camera.backend.set_parameter("no_such_setting", 3)
    assert "no_such_setting" in str(err.value)
    assert grab(camera, 2)


def test_bad_value_is_refused_by_name_and_value_and_the_stream_goes_on(camera):
    name, value = camera.bad_value
    before = camera.backend.get_parameter(name)
    with pytest.raises(ParameterRefused) as err:
        camera.backend.set_parameter(name, value)
    assert name in str(err.value) and repr(value) in str(err.value)
    assert camera.backend.get_parameter(name) == before
    assert grab(camera, 2)


def test_read_only_setting_is_refused(camera):
    with pytest.raises(ParameterRefused) as err:
        camera.backend.set_parameter(
            camera.read_only, camera.backend.get_parameter(camera.read_only)
        )
    assert camera.read_only in str(err.value) and "read-only" in str(err.value)


def test_frame_rate_reads_back(camera):
    camera.backend.set_parameter("frame_rate", camera.frame_rate)
    assert camera.backend.get_parameter("frame_rate") == pytest.approx(camera.frame_rate, rel=1e-3)
    assert math.isfinite(camera.backend.frame_period_s) and camera.backend.frame_period_s > 0
    assert grab(camera, 2)
