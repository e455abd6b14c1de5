"""The camera contract without ROS: one `CameraBackend` protocol, its frames and its faults.

The camera node (``camera_node``) serves any backend on ROS the same way, as the motion
node serves any ``StageBackend``: the GenICam backend (``genicam_backend``, harvesters over
a vendor's GenTL producer), V4L2 / UVC through OpenCV (``v4l2_backend``), the simulated
microscope camera (``sim_backend``) and recorded images (``recorded_backend``). A backend
delivers `CameraFrame` objects (the pixels, their sensor_msgs encoding and significant bit
depth, the area of interest and binning they were read with, and the times that say when
the exposure happened) and takes its settings as named parameters, refusing a bad one by
name and value with `ParameterRefused` while its stream goes on. The faults a user meets
each have their own exception, whose message says what to do.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

ENCODINGS = ("mono8", "mono16", "bgr8")
"""What a backend's frames carry (sensor_msgs/image_encodings names)."""


class CameraError(RuntimeError):
    """A camera that cannot deliver frames; the message names it and says what to do."""


class ProducerError(CameraError):
    """A GenTL producer file that is missing or is not a GenTL producer."""


class DeviceNotFound(CameraError):
    """No device matches the selection (serial number, user id, index, /dev/videoN)."""


class DeviceBusy(CameraError):
    """The device exists but another program has it open."""


class DeviceLost(CameraError):
    """The device went away while streaming (unplugged, powered off, cable fault)."""


class FrameTimeout(CameraError):
    """No frame within the grab timeout (the stream may still be alive: triggered, slow)."""


class ParameterRefused(ValueError):
    """A setting refused by name and value; the stream goes on with the old value."""

    def __init__(self, name: str, value: object, reason: str) -> None:
        self.name, self.value, self.reason = name, value, reason
        super().__init__(f"{name} = {value!r} refused: {reason}")


@dataclass(frozen=True)
class Aoi:
    """An area of interest on the sensor [px]: offset of its top-left corner and its size."""

    x: int
    y: int
    width: int
    height: int

    def within(self, sensor_width: int, sensor_height: int) -> str | None:
        """Why this AOI does not fit a sensor of that size (None if it fits)."""
        if min(self.width, self.height) < 1:
            return f"AOI {self.width} x {self.height} px is empty"
        if self.x < 0 or self.y < 0:
            return f"AOI offset ({self.x}, {self.y}) px is negative"
        if self.x + self.width > sensor_width or self.y + self.height > sensor_height:
            return (
                f"AOI ({self.x}, {self.y}) + {self.width} x {self.height} px exceeds the sensor's "
                f"{sensor_width} x {sensor_height} px"
            )
        return None


def aoi_around(
    u: float, v: float, half_width: int, half_height: int, sensor: tuple[int, int], step: int = 4
) -> Aoi:
    """The AOI of about 2 half_width x 2 half_height px centred on image point (u, v) [px],
    moved inside the sensor (width, height) and aligned to `step` px (CCD cameras such as the
    Stingray need offsets and sizes divisible by 4)."""
    sw, sh = sensor
    w = min(sw, max(step, int(math.ceil(2 * half_width / step)) * step))
    h = min(sh, max(step, int(math.ceil(2 * half_height / step)) * step))
    x = int(round((u - w / 2) / step)) * step
    y = int(round((v - h / 2) / step)) * step
    x = min(max(0, x), (sw - w) // step * step)
    y = min(max(0, y), (sh - h) // step * step)
    return Aoi(x, y, w, h)


@dataclass(frozen=True)
class CameraFrame:
    """One frame as a backend delivers it (times in ns of the clock the backend was given).

    ``exposure_mid_ns``: the exposure's mid-point when the backend knows it (the simulator;
    a device time stamp already mapped), else None; ``device_ns``: the device's own time
    stamp (GenTL buffer time stamp, start of exposure) or None; ``arrival_ns``: when the
    frame was handed over; ``exposure_s``: the exposure time it was taken with.
    """

    image: np.ndarray
    encoding: str
    bit_depth: int
    aoi: Aoi
    arrival_ns: int
    exposure_s: float = 0.0
    device_ns: int | None = None
    exposure_mid_ns: int | None = None
    sequence: int = -1  # the device's frame counter (gaps = frames dropped), -1 unknown
    incomplete: bool = False
    binning: tuple[int, int] = (1, 1)
    extra: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.encoding not in ENCODINGS:
            raise ValueError(f"encoding {self.encoding!r} is not one of {ENCODINGS}")


@dataclass(frozen=True)
class ParameterSpec:
    """A backend setting: default, description, read-only (set at start only)."""

    default: Any
    description: str
    read_only: bool = False


def initial_settings(
    table: Mapping[str, ParameterSpec], backend: str, settings: Mapping[str, Any] | None
) -> dict[str, Any]:
    """The defaults of `table` with `settings` over them; an unknown key is refused by name."""
    values = {k: spec.default for k, spec in table.items()}
    for key, value in (settings or {}).items():
        if key not in values:
            raise ParameterRefused(key, value, f"no such setting of the {backend} backend")
        values[key] = value
    return values


def writable_spec(
    table: dict[str, ParameterSpec], backend: str, name: str, value: Any
) -> ParameterSpec:
    """The spec of setting `name` that may change while the backend runs, else
    `ParameterRefused` naming it and `value` (unknown to `backend`, or read-only)."""
    spec = table.get(name)
    if spec is None:
        raise ParameterRefused(name, value, f"no such setting of the {backend} backend")
    if spec.read_only:
        raise ParameterRefused(name, value, "read-only: set at start (restart the node)")
    return spec


@runtime_checkable
class CameraBackend(Protocol):
    """What the camera node needs of a camera.

    ``open`` connects (raising ProducerError, DeviceNotFound, DeviceBusy with what to do),
    ``start`` / ``stop`` the stream, ``grab(timeout_s)`` the next frame (FrameTimeout,
    DeviceLost), ``set_parameter`` a setting (ParameterRefused by name and value; the stream
    goes on), ``close`` releases the device (idempotent). ``parameters()`` lists the
    settings with their specs, ``get_parameter`` reads one back from the device.
    ``sensor_size`` is the full sensor (width, height) px, the frame of every AOI.
    """

    name: str

    def parameters(self) -> Mapping[str, ParameterSpec]: ...

    def open(self) -> None: ...

    def start(self) -> None: ...

    def grab(self, timeout_s: float) -> CameraFrame: ...

    def stop(self) -> None: ...

    def close(self) -> None: ...

    def set_parameter(self, name: str, value: Any) -> Any: ...

    def get_parameter(self, name: str) -> Any: ...

    @property
    def sensor_size(self) -> tuple[int, int]: ...

    @property
    def frame_period_s(self) -> float: ...

    def status(self) -> dict[str, str]: ...


def significant_bits(pixel_format: str) -> int:
    """Significant bits of a GenICam PFNC pixel format name (Mono12 -> 12; colour 8 -> 8)."""
    digits = "".join(ch for ch in pixel_format if ch.isdigit())
    return int(digits) if digits else 8


def as_encoding(image: np.ndarray, bit_depth: int, colour: bool) -> tuple[np.ndarray, str, int]:
    """(array, encoding, significant bits) for a decoded image; grey unless `colour`.

    mono8 for 8-bit grey, mono16 for 9..16-bit grey (the significant bit depth kept beside
    it), bgr8 for colour when asked; colour converted to grey with the BT.601 luma weights
    otherwise (as image_convert does for bgr8 messages).
    """
    import cv2

    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim == 3:
        image = np.ascontiguousarray(image[:, :, :3])
        if colour:
            return image.astype(np.uint8, copy=False), "bgr8", 8
        image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    if image.dtype == np.uint8 or bit_depth <= 8:
        return image.astype(np.uint8, copy=False), "mono8", 8
    return image.astype(np.uint16, copy=False), "mono16", int(bit_depth)


def check_number(name: str, value: Any, lo: float, hi: float, integer: bool = False) -> float:
    """`value` as a finite number within [lo, hi], else ParameterRefused naming both."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ParameterRefused(name, value, "not a number")
    if not math.isfinite(value) or not lo <= value <= hi:
        raise ParameterRefused(name, value, f"outside [{lo:g}, {hi:g}]")
    if integer and float(value) != int(value):
        raise ParameterRefused(name, value, "not an integer")
    return int(value) if integer else float(value)


def exposure_warning(exposure_s: float, frame_period_s: float) -> str | None:
    """The diagnostic when the exposure is longer than the frame period (else None)."""
    if exposure_s > frame_period_s > 0:
        return (
            f"exposure {exposure_s * 1e3:.1f} ms is longer than the frame period "
            f"{frame_period_s * 1e3:.1f} ms: the camera delivers at most "
            f"{1.0 / exposure_s:.2f} frames/s"
        )
    return None


Clock = Callable[[], int]
"""A clock in ns (the camera node passes its ROS clock)."""
