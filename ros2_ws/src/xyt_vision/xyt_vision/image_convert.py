"""sensor_msgs/Image fields <-> numpy arrays, without cv_bridge. No ROS import.

``image_to_array`` takes the message's fields (height, width, encoding, step, data,
is_bigendian) and returns the grey image the centroid finder works on: mono8 and
bgr8 / rgb8 give uint8, mono16 gives uint16 (native byte order). Colour is converted
with the ITU-R BT.601 luma weights (0.299 R + 0.587 G + 0.114 B, as cv2.cvtColor).
``array_to_image_fields`` is the reverse, for publishing.
"""

from __future__ import annotations

import sys
from typing import Any

import cv2
import numpy as np

SUPPORTED_ENCODINGS = ("mono8", "mono16", "bgr8", "rgb8")
_CHANNELS = {"mono8": 1, "mono16": 1, "bgr8": 3, "rgb8": 3}
_BYTES_PER_CHANNEL = {"mono8": 1, "mono16": 2, "bgr8": 1, "rgb8": 1}
MAX_SIDE_PX = 1 << 15
"""Largest accepted image side; anything bigger is a corrupt header, not a microscope image."""


class ImageFormatError(ValueError):
    """An image message that cannot be turned into a grey image (the message says why)."""


def image_to_array(
    height: int,
    width: int,
    encoding: str,
    step: int,
    data: Any,
    is_bigendian: bool | int = False,
) -> np.ndarray:
    """Grey image (uint8 for mono8 / bgr8 / rgb8, uint16 for mono16) from sensor_msgs/Image fields.

    ``data`` is any bytes-like object (bytes, bytearray, memoryview, array.array('B'),
    or a uint8 numpy array). The result is a new C-contiguous array (it never shares
    memory with ``data``). Raises ``ImageFormatError`` naming what is wrong.
    """
    height, width, step = _as_int("height", height), _as_int("width", width), _as_int("step", step)
    if encoding not in _CHANNELS:
        raise ImageFormatError(
            f"unsupported encoding {encoding!r}; supported: {', '.join(SUPPORTED_ENCODINGS)}"
        )
    if height == 0 or width == 0:
        raise ImageFormatError(f"empty image ({width} x {height} px)")
    if height > MAX_SIDE_PX or width > MAX_SIDE_PX:
        raise ImageFormatError(f"image size {width} x {height} px exceeds {MAX_SIDE_PX} px a side")
    channels = _CHANNELS[encoding]
    bpc = _BYTES_PER_CHANNEL[encoding]
    row_bytes = width * channels * bpc
    if step < row_bytes:
        raise ImageFormatError(
            f"step {step} B is less than width {width} x {channels * bpc} B/px = {row_bytes} B "
            f"for {encoding}"
        )
    if step % bpc:
        raise ImageFormatError(f"step {step} B is not a multiple of {bpc} B for {encoding}")
    try:
        buf = np.frombuffer(data, dtype=np.uint8)
    except (TypeError, ValueError) as exc:
        raise ImageFormatError(f"data is not a byte buffer ({type(data).__name__})") from exc
    expected = step * height
    if buf.size != expected:
        raise ImageFormatError(
            f"data has {buf.size} B but step {step} B x height {height} = {expected} B"
        )
    rows = buf.reshape(height, step)[:, :row_bytes]
    if encoding == "mono8":
        return rows.copy()  # C-contiguous, writable, independent of data
    if encoding == "mono16":
        dt = np.dtype(">u2") if is_bigendian else np.dtype("<u2")
        pix = np.ascontiguousarray(rows).view(dt)
        return pix.astype(np.uint16)  # native byte order, new array
    pix = np.ascontiguousarray(rows).reshape(height, width, 3)
    code = cv2.COLOR_BGR2GRAY if encoding == "bgr8" else cv2.COLOR_RGB2GRAY
    return cv2.cvtColor(pix, code)


def array_to_image_fields(array: np.ndarray, encoding: str) -> dict[str, Any]:
    """sensor_msgs/Image fields (height, width, encoding, is_bigendian, step, data) for an array.

    mono8: 2-D uint8; mono16: 2-D uint16 (written in native byte order, flagged);
    bgr8 / rgb8: H x W x 3 uint8 in that channel order. ``data`` is ``bytes``.
    """
    if encoding not in _CHANNELS:
        raise ImageFormatError(
            f"unsupported encoding {encoding!r}; supported: {', '.join(SUPPORTED_ENCODINGS)}"
        )
    if not isinstance(array, np.ndarray):
        raise ImageFormatError(f"expected a numpy array, got {type(array).__name__}")
    want_dtype = np.uint16 if encoding == "mono16" else np.uint8
    if array.dtype != want_dtype:
        raise ImageFormatError(
            f"{encoding} needs a {np.dtype(want_dtype).name} array, got {array.dtype}"
        )
    if _CHANNELS[encoding] == 1:
        if array.ndim != 2:
            raise ImageFormatError(f"{encoding} needs a 2-D array, got shape {array.shape}")
    elif array.ndim != 3 or array.shape[2] != 3:
        raise ImageFormatError(f"{encoding} needs an H x W x 3 array, got shape {array.shape}")
    height, width = array.shape[:2]
    if height == 0 or width == 0:
        raise ImageFormatError(f"empty image ({width} x {height} px)")
    arr = np.ascontiguousarray(array)
    return {
        "height": int(height),
        "width": int(width),
        "encoding": encoding,
        "is_bigendian": int(encoding == "mono16" and sys.byteorder == "big"),
        "step": int(arr.strides[0]),
        "data": arr.tobytes(),
    }


def _as_int(name: str, value: Any) -> int:
    try:
        out = int(value)
    except (TypeError, ValueError) as exc:
        raise ImageFormatError(f"{name} must be an integer, got {value!r}") from exc
    if out != value or out < 0:
        raise ImageFormatError(f"{name} must be a non-negative integer, got {value!r}")
    return out
