"""A camera backend's stream on a thread: frames, counters, reconnects. No ROS import.

`CameraStream` opens and starts the backend, grabs in a loop and hands each frame, with
its exposure stamp (``exposure_stamps.StampMapper``), to ``on_frame``. It counts what a
user needs to see in /diagnostics: frames delivered, frames dropped (gaps in the device's
frame counter), incomplete frames (skipped), grab timeouts, reconnects. A lost device
(unplugged, powered off) or one that cannot be opened is retried with back-off (0.5 s
doubling to `max_backoff_s`), the reason kept in ``state``; the consumers see the gap as
frames that stop coming (the calibration node's frame waits time out with their reason).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from xyt_vision.camera_backend import (
    CameraBackend,
    CameraError,
    CameraFrame,
    FrameTimeout,
    ProducerError,
)
from xyt_vision.exposure_stamps import ExposureStamp, StampMapper


@dataclass
class StreamCounts:
    """What the stream went through (monotonic counters)."""

    delivered: int = 0
    dropped: int = 0
    incomplete: int = 0
    timeouts: int = 0
    reconnects: int = 0
    failures: int = 0  # open or grab failures (each retried)


class CameraStream:
    """Grabs from a backend on its own thread (see the module text)."""

    def __init__(
        self,
        backend: CameraBackend,
        on_frame: Callable[[CameraFrame, ExposureStamp], None],
        mapper: StampMapper | None = None,
        grab_timeout_s: float = 2.0,
        max_backoff_s: float = 10.0,
        first_backoff_s: float = 0.5,
        log: Callable[[str], None] = lambda text: None,
    ) -> None:
        self.backend = backend
        self.on_frame = on_frame
        self.mapper = mapper or StampMapper()
        self.grab_timeout_s = float(grab_timeout_s)
        self.max_backoff_s = float(max_backoff_s)
        self.first_backoff_s = float(first_backoff_s)
        self.log = log
        self.counts = StreamCounts()
        self.state = "starting"  # "streaming" or the reason it is not
        self.connected = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._last_sequence = -1
        self.lost_at: float | None = None  # monotonic s of the last loss
        self.last_gap_s: float | None = None  # loss -> first frame again [s]

    def start(self) -> None:
        self._thread = threading.Thread(
            target=self._run, name=f"camera-{self.backend.name}", daemon=True
        )
        self._thread.start()

    def stop(self, timeout_s: float = 5.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
        try:
            self.backend.stop()
        finally:
            self.backend.close()

    def _connect(self) -> bool:
        try:
            self.backend.open()
            self.backend.start()
        except ProducerError as exc:  # a missing or bad producer does not come back by itself
            self.state = str(exc)
            self.counts.failures += 1
            self.log(f"camera: {exc}")
            return False
        except CameraError as exc:
            self.state = str(exc)
            self.counts.failures += 1
            self.log(f"camera: {exc}")
            self.backend.close()
            return False
        self.mapper.reset()
        self._last_sequence = -1
        self.state = "streaming"
        self.connected.set()
        return True

    def _run(self) -> None:
        backoff = self.first_backoff_s
        first = True
        while not self._stop.is_set():
            if not self.connected.is_set():
                if not first:
                    self.state += f" (retrying in {backoff:g} s)"
                    if self._stop.wait(backoff):
                        return
                    backoff = min(2 * backoff, self.max_backoff_s)
                if not self._connect():
                    first = False
                    continue
                if not first:
                    self.counts.reconnects += 1
                    self.log(f"camera: reconnected after {self.counts.failures} failure(s)")
                first = False
                backoff = self.first_backoff_s
            try:
                frame = self.backend.grab(self.grab_timeout_s)
            except FrameTimeout as exc:
                self.counts.timeouts += 1
                if self.state == "streaming":
                    self.log(f"camera: {exc}")
                continue
            except CameraError as exc:
                self.counts.failures += 1
                self.state = f"lost: {exc}"
                self.lost_at = time.monotonic()
                self.log(f"camera: {exc}; reconnecting")
                self.connected.clear()
                self.backend.close()
                continue
            if (
                frame.sequence >= 0
                and self._last_sequence >= 0
                and frame.sequence > self._last_sequence + 1
            ):
                self.counts.dropped += frame.sequence - self._last_sequence - 1
            self._last_sequence = frame.sequence
            if frame.incomplete:
                self.counts.incomplete += 1
                continue
            if self.lost_at is not None:
                self.last_gap_s = time.monotonic() - self.lost_at
                self.lost_at = None
            stamp = self.mapper.stamp(frame)
            self.counts.delivered += 1
            self.on_frame(frame, stamp)
