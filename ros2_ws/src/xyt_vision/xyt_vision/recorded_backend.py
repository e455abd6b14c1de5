"""Recorded images (a folder of images or a video file) as a camera backend. No ROS import.

The frames of ``image_sources.open_source`` (folder in name order, or a video), as read
(mono8, mono16 or bgr8), paced at ``frame_rate`` and looped with ``loop``; the end of a
pass without ``loop`` raises `EndOfRecording`. image_publisher serves this source on ROS.
Recorded frames carry no exposure time: they are stamped at delivery.
"""

from __future__ import annotations

import time
from collections.abc import Iterator, Mapping
from typing import Any

from xyt_vision.camera_backend import (
    Aoi,
    CameraError,
    CameraFrame,
    Clock,
    DeviceLost,
    DeviceNotFound,
    FrameTimeout,
    ParameterSpec,
    check_number,
    initial_settings,
    writable_spec,
)
from xyt_vision.image_sources import Frame, ImageSourceError, open_source

RECORDED_PARAMETERS: dict[str, ParameterSpec] = {
    "path": ParameterSpec("", "folder of images or a video file", True),
    "frame_rate": ParameterSpec(7.5, "[Hz] frames per second"),
    "loop": ParameterSpec(False, "start again at the end", True),
}


class EndOfRecording(CameraError):
    """The last recorded frame was delivered (without loop)."""


class RecordedBackend:
    """A folder or video served as a camera."""

    name = "recorded"

    def __init__(self, settings: Mapping[str, Any] | None = None, clock: Clock = time.time_ns):
        self.settings = initial_settings(RECORDED_PARAMETERS, self.name, settings)
        check_number("frame_rate", self.settings["frame_rate"], 1e-3, 1000.0)
        self._clock = clock
        self._frames: Iterator[Frame] | None = None
        self._size = (0, 0)
        self._next = 0.0
        self._sequence = 0
        self._peek: Frame | None = None

    def parameters(self) -> Mapping[str, ParameterSpec]:
        return RECORDED_PARAMETERS

    def open(self) -> None:
        path = str(self.settings["path"])
        if not path:
            raise DeviceNotFound("no image source: set path to a folder of images or a video file")
        try:
            source = open_source(path, loop=bool(self.settings["loop"]))
            self._frames = iter(source)
            self._peek = next(self._frames)
        except ImageSourceError as exc:
            raise DeviceNotFound(str(exc)) from None
        except StopIteration:
            raise DeviceNotFound(f"image source {path!r} has no frame") from None
        h, w = self._peek.image.shape[:2]
        self._size = (w, h)

    def start(self) -> None:
        if self._frames is None:
            raise DeviceLost("the recording is not open")
        self._next = time.monotonic()

    def stop(self) -> None:
        pass

    def close(self) -> None:
        self._frames = None
        self._peek = None

    def next_frame(self) -> CameraFrame:
        """The next recorded frame now, unpaced (EndOfRecording after the last)."""
        if self._frames is None:
            raise DeviceLost("the recording is not open")
        frame, self._peek = self._peek, None
        if frame is None:
            try:
                frame = next(self._frames)
            except StopIteration:
                raise EndOfRecording(f"end of {self.settings['path']}") from None
            except ImageSourceError as exc:
                raise CameraError(str(exc)) from None
        self._sequence += 1
        h, w = frame.image.shape[:2]
        bits = 16 if frame.encoding == "mono16" else 8
        return CameraFrame(
            image=frame.image,
            encoding=frame.encoding,
            bit_depth=bits,
            aoi=Aoi(0, 0, w, h),
            arrival_ns=self._clock(),
            sequence=self._sequence,
            extra={"source": frame.source},
        )

    def grab(self, timeout_s: float) -> CameraFrame:
        wait = self._next - time.monotonic()
        if wait > timeout_s:
            time.sleep(max(0.0, timeout_s))
            raise FrameTimeout(f"no frame within {timeout_s:g} s")
        if wait > 0:
            time.sleep(wait)
        self._next = max(self._next + self.frame_period_s, time.monotonic())
        return self.next_frame()

    @property
    def sensor_size(self) -> tuple[int, int]:
        return self._size

    @property
    def frame_period_s(self) -> float:
        return 1.0 / float(self.settings["frame_rate"])

    def set_parameter(self, name: str, value: Any) -> Any:
        writable_spec(RECORDED_PARAMETERS, self.name, name, value)
        self.settings[name] = check_number(name, value, 1e-3, 1000.0)
        return value

    def get_parameter(self, name: str) -> Any:
        return self.settings[name]

    def status(self) -> dict[str, str]:
        return {"path": str(self.settings["path"])}
