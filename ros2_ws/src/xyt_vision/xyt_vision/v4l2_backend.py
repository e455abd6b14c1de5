"""V4L2 / UVC cameras (``/dev/videoN``) through OpenCV's capture. No ROS import.

``device`` is ``/dev/videoN`` (opened with ``cv2.CAP_V4L2``) or a video file, which goes
through the same ``cv2.VideoCapture`` read path (looped, paced at ``frame_rate``) so that
the path is tested without a camera. ``width``, ``height``, ``frame_rate`` and ``fourcc``
(e.g. MJPG, YUYV, GREY) are requested from the driver, which may pick the nearest mode it
has: the frames say what came. ``colour: false`` (default) delivers mono8. A UVC camera
gives no exposure time stamp through OpenCV: frames are stamped at arrival minus the
node's configured latency.
"""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import cv2

from xyt_vision.camera_backend import (
    Aoi,
    CameraError,
    CameraFrame,
    Clock,
    DeviceBusy,
    DeviceLost,
    DeviceNotFound,
    FrameTimeout,
    ParameterRefused,
    ParameterSpec,
    as_encoding,
    check_number,
    initial_settings,
    writable_spec,
)

V4L2_PARAMETERS: dict[str, ParameterSpec] = {
    "device": ParameterSpec(
        "/dev/video0", "/dev/videoN, or a video file (same capture path)", True
    ),
    "width": ParameterSpec(0, "[px] requested width (0 = the driver's)", True),
    "height": ParameterSpec(0, "[px] requested height (0 = the driver's)", True),
    "frame_rate": ParameterSpec(7.5, "[Hz] requested frame rate (a file is paced at it)"),
    "fourcc": ParameterSpec(
        "", "requested pixel format, e.g. MJPG, YUYV, GREY ('' = driver's)", True
    ),
    "colour": ParameterSpec(False, "deliver bgr8 (false: mono8)"),
}


class V4L2Backend:
    """A V4L2 device or a video file through cv2.VideoCapture."""

    name = "v4l2"

    def __init__(self, settings: Mapping[str, Any] | None = None, clock: Clock = time.time_ns):
        self.settings = initial_settings(V4L2_PARAMETERS, self.name, settings)
        check_number("frame_rate", self.settings["frame_rate"], 1e-3, 1000.0)
        self._clock = clock
        self._cap: cv2.VideoCapture | None = None
        self._is_file = False
        self._size = (0, 0)
        self._next = 0.0
        self._sequence = 0

    def parameters(self) -> Mapping[str, ParameterSpec]:
        return V4L2_PARAMETERS

    def open(self) -> None:
        self.close()
        device = str(self.settings["device"])
        path = Path(device)
        self._is_file = path.is_file()
        if device.startswith("/dev/") and not path.exists():
            found = sorted(str(p) for p in Path("/dev").glob("video*"))
            raise DeviceNotFound(
                f"V4L2 device {device} does not exist (is the camera plugged in? this machine "
                f"has {', '.join(found) if found else 'no /dev/video*'})"
            )
        if not self._is_file and not device.startswith("/dev/"):
            raise DeviceNotFound(f"{device!r} is neither a /dev/videoN device nor a video file")
        if not self._is_file and not os.access(device, os.R_OK | os.W_OK):
            raise DeviceBusy(f"no permission to open {device} (add the user to group 'video')")
        cap = cv2.VideoCapture(device) if self._is_file else cv2.VideoCapture(device, cv2.CAP_V4L2)
        if not cap.isOpened():
            cap.release()
            if self._is_file:
                raise CameraError(
                    f"cannot open video file {device!r} (unknown container or codec?)"
                )
            raise DeviceBusy(
                f"cannot open {device}: in use by another program, or not a capture device"
            )
        if not self._is_file:
            fourcc = str(self.settings["fourcc"])
            if fourcc:
                if len(fourcc) != 4:
                    cap.release()
                    raise ParameterRefused("fourcc", fourcc, "not four characters")
                cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter_fourcc(*fourcc))
            for prop, key in (
                (cv2.CAP_PROP_FRAME_WIDTH, "width"),
                (cv2.CAP_PROP_FRAME_HEIGHT, "height"),
            ):
                if int(self.settings[key]) > 0:
                    cap.set(prop, int(self.settings[key]))
            cap.set(cv2.CAP_PROP_FPS, float(self.settings["frame_rate"]))
        self._cap = cap
        self._size = (
            int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)),
            int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)),
        )

    def start(self) -> None:
        if self._cap is None:
            raise DeviceLost("the camera is not open")
        self._next = time.monotonic()

    def stop(self) -> None:
        pass

    def close(self) -> None:
        if self._cap is not None:
            with contextlib.suppress(Exception):
                self._cap.release()
        self._cap = None

    def grab(self, timeout_s: float) -> CameraFrame:
        cap = self._cap
        if cap is None:
            raise DeviceLost("the camera is not open")
        if self._is_file:  # a file reads at once: pace it like a camera
            wait = self._next - time.monotonic()
            if wait > timeout_s:
                time.sleep(max(0.0, timeout_s))
                raise FrameTimeout(f"no frame within {timeout_s:g} s")
            if wait > 0:
                time.sleep(wait)
            self._next = max(self._next + self.frame_period_s, time.monotonic())
        ok, image = cap.read()
        if not ok and self._is_file:
            cap.set(cv2.CAP_PROP_POS_FRAMES, 0)  # loop
            ok, image = cap.read()
        arrival = self._clock()
        if not ok or image is None:
            if not self._is_file and not Path(str(self.settings["device"])).exists():
                raise DeviceLost(f"V4L2 device {self.settings['device']} went away")
            raise FrameTimeout(f"no frame from {self.settings['device']}")
        image, encoding, bits = as_encoding(image, 8, bool(self.settings["colour"]))
        self._sequence += 1
        h, w = image.shape[:2]
        return CameraFrame(
            image=image,
            encoding=encoding,
            bit_depth=bits,
            aoi=Aoi(0, 0, w, h),
            arrival_ns=arrival,
            sequence=self._sequence,
        )

    @property
    def sensor_size(self) -> tuple[int, int]:
        return self._size

    @property
    def frame_period_s(self) -> float:
        return 1.0 / float(self.settings["frame_rate"])

    def set_parameter(self, name: str, value: Any) -> Any:
        writable_spec(V4L2_PARAMETERS, self.name, name, value)
        if name == "frame_rate":
            value = check_number(name, value, 1e-3, 1000.0)
            if self._cap is not None and not self._is_file:
                self._cap.set(cv2.CAP_PROP_FPS, float(value))
        elif name == "colour" and not isinstance(value, bool):
            raise ParameterRefused(name, value, "not a bool")
        self.settings[name] = value
        return value

    def get_parameter(self, name: str) -> Any:
        return self.settings[name]

    def status(self) -> dict[str, str]:
        return {"device": str(self.settings["device"]), "file": str(self._is_file).lower()}
