"""Frame sources for replaying recorded microscope images (a session, offline). No ROS.

``FolderSource`` yields the images of a folder in name order (png, tif/tiff, jpg/jpeg,
bmp; read with ``cv2.imread(..., IMREAD_UNCHANGED)``); ``VideoSource`` yields the frames
of a video file (``cv2.VideoCapture``). Both yield ``Frame`` objects carrying the array
and its sensor_msgs/Image encoding (mono8, mono16 or bgr8; an alpha channel is
dropped), optionally paced at ``rate_hz`` on a monotonic clock and looped.
A ROS node paces with its own timer instead and uses ``rate_hz=None``.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

IMAGE_SUFFIXES = (".png", ".tif", ".tiff", ".jpg", ".jpeg", ".bmp")


class ImageSourceError(RuntimeError):
    """A folder or file that cannot serve frames (the message names it and says why)."""


@dataclass(frozen=True)
class Frame:
    """One frame: its index in the pass, where it came from, the array and its encoding."""

    index: int
    source: str  # file path, or "video.avi#17"
    image: np.ndarray
    encoding: str  # mono8 | mono16 | bgr8


def encoding_of(image: np.ndarray, where: str) -> tuple[np.ndarray, str]:
    """(image, encoding) for a cv2-decoded array; drops alpha; refuses what ROS can't carry."""
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim == 3 and image.shape[2] == 4:
        image = np.ascontiguousarray(image[:, :, :3])
    if image.ndim == 2 and image.dtype == np.uint8:
        return image, "mono8"
    if image.ndim == 2 and image.dtype == np.uint16:
        return image, "mono16"
    if image.ndim == 3 and image.shape[2] == 3 and image.dtype == np.uint8:
        return image, "bgr8"
    raise ImageSourceError(
        f"{where}: unsupported pixel format (shape {image.shape}, dtype {image.dtype}); "
        "need 8- or 16-bit grey or 8-bit colour"
    )


class _Pacer:
    """Sleeps so that successive ``wait()`` calls return ``1 / rate_hz`` apart."""

    def __init__(
        self,
        rate_hz: float | None,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        if rate_hz is not None and not rate_hz > 0.0:
            raise ValueError(f"rate_hz must be > 0 or None, got {rate_hz}")
        self.period = None if rate_hz is None else 1.0 / rate_hz
        self._clock, self._sleep = clock, sleep
        self._next: float | None = None

    def wait(self) -> None:
        if self.period is None:
            return
        now = self._clock()
        if self._next is None:
            self._next = now
        elif self._next > now:
            self._sleep(self._next - now)
        else:  # late: do not try to catch up with a burst
            self._next = now
        self._next += self.period


class FolderSource:
    """The images of a folder, sorted by file name."""

    def __init__(
        self,
        folder: str | Path,
        *,
        rate_hz: float | None = None,
        loop: bool = False,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise ImageSourceError(f"image folder {str(self.folder)!r} does not exist")
        self.paths = sorted(
            p for p in self.folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES
        )
        if not self.paths:
            raise ImageSourceError(
                f"image folder {str(self.folder)!r} holds no images ({', '.join(IMAGE_SUFFIXES)})"
            )
        self.loop = bool(loop)
        self._pacer = _Pacer(rate_hz, clock, sleep)

    def __len__(self) -> int:
        return len(self.paths)

    def __iter__(self) -> Iterator[Frame]:
        while True:
            for i, path in enumerate(self.paths):
                image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
                if image is None:
                    raise ImageSourceError(f"cannot read image {str(path)!r} (not an image?)")
                image, encoding = encoding_of(image, str(path))
                self._pacer.wait()
                yield Frame(i, str(path), image, encoding)
            if not self.loop:
                return


class VideoSource:
    """The frames of a video file; ``rate_hz`` defaults to the file's frame rate."""

    def __init__(
        self,
        path: str | Path,
        *,
        rate_hz: float | None = None,
        loop: bool = False,
        grey: bool = True,
        use_file_rate: bool = False,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise ImageSourceError(f"video file {str(self.path)!r} does not exist")
        cap = self._open()
        self.file_rate_hz = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
        ok, _ = cap.read()
        cap.release()
        if not ok:
            raise ImageSourceError(f"video file {str(self.path)!r} has no readable frame")
        if rate_hz is None and use_file_rate and self.file_rate_hz > 0:
            rate_hz = self.file_rate_hz
        self.loop = bool(loop)
        self.grey = bool(grey)
        self._pacer = _Pacer(rate_hz, clock, sleep)

    def _open(self) -> cv2.VideoCapture:
        cap = cv2.VideoCapture(str(self.path))
        if not cap.isOpened():
            raise ImageSourceError(
                f"cannot open video file {str(self.path)!r} (unknown container or codec?)"
            )
        return cap

    def __iter__(self) -> Iterator[Frame]:
        while True:
            cap = self._open()
            try:
                i = 0
                while True:
                    ok, image = cap.read()
                    if not ok:
                        break
                    if self.grey and image.ndim == 3:
                        image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
                    image, encoding = encoding_of(image, f"{self.path}#{i}")
                    self._pacer.wait()
                    yield Frame(i, f"{self.path}#{i}", image, encoding)
                    i += 1
            finally:
                cap.release()
            if not self.loop or i == 0:
                return


def open_source(
    path: str | Path, *, rate_hz: float | None = None, loop: bool = False
) -> FolderSource | VideoSource:
    """A ``FolderSource`` for a directory, else a ``VideoSource``."""
    p = Path(path)
    if p.is_dir():
        return FolderSource(p, rate_hz=rate_hz, loop=loop)
    if not p.exists():
        raise ImageSourceError(f"image source {str(p)!r} does not exist")
    return VideoSource(p, rate_hz=rate_hz, loop=loop)
