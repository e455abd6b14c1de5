"""Time stamps that mean the exposure: device time mapped to host time, else arrival - latency.

The calibration's pipelined sequences match frames with stage states by stamp, so a
frame's stamp must say when its exposure happened, not when it reached the computer (USB
and GigE deliver a frame one readout plus a transfer later, with jitter). No ROS import.

- A frame whose backend knows its exposure mid-point (the simulator) keeps it.
``latency_s`` is the configured time from the end of the exposure to the frame's arrival
(readout plus transfer: the user measures it or takes it from the camera's data sheet);
the exposure's mid-point is half the exposure before the end.

- A frame with the device's time stamp (GenTL buffer time stamp) is mapped through a
  straight line arrival = offset + (1 + drift) * device, fitted by least squares to the
  (device, arrival) pairs of the last `window` frames: stamp = line(device) - latency_s -
  exposure / 2. The fit removes the arrival jitter and follows the drift of the camera's
  oscillator against the host's (tens of ppm); the uncertainty reported is the line's
  standard error at that point, in us (the configured latency's own error is not in it).
- Otherwise the stamp is arrival - latency_s - exposure / 2, its uncertainty unknown
  (reported as NaN).

A device time stamp that goes backwards (the camera was reset or re-opened) restarts
the fit.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass

from xyt_vision.camera_backend import CameraFrame


@dataclass(frozen=True)
class ExposureStamp:
    """A frame's stamp [ns, host clock], its standard uncertainty [us] and where it came from."""

    stamp_ns: int
    sigma_us: float
    source: str  # "exposure" (backend knows it), "device" (mapped), "arrival" (minus latency)


class StampMapper:
    """Maps each frame to the host time of its exposure's mid-point (see the module text)."""

    def __init__(self, latency_s: float = 0.0, window: int = 200) -> None:
        if not (math.isfinite(latency_s) and latency_s >= 0.0):
            raise ValueError(f"latency_s must be >= 0, got {latency_s}")
        if window < 2:
            raise ValueError(f"window must be >= 2, got {window}")
        self.latency_s = float(latency_s)
        self._pairs: collections.deque[tuple[int, int]] = collections.deque(maxlen=int(window))
        self.offset_ns = math.nan  # arrival - device at device time 0 of the current fit
        self.drift = math.nan  # d(arrival)/d(device) - 1 [1]

    def reset(self) -> None:
        """Forget the fit (a re-opened camera starts its clock again)."""
        self._pairs.clear()
        self.offset_ns = self.drift = math.nan

    def stamp(self, frame: CameraFrame) -> ExposureStamp:
        """The frame's exposure stamp (host clock), with its uncertainty."""
        if frame.exposure_mid_ns is not None:
            return ExposureStamp(int(frame.exposure_mid_ns), 0.0, "exposure")
        latency_ns = (self.latency_s + 0.5 * frame.exposure_s) * 1e9
        if frame.device_ns is None or frame.device_ns <= 0:
            return ExposureStamp(int(round(frame.arrival_ns - latency_ns)), math.nan, "arrival")
        if self._pairs and frame.device_ns <= self._pairs[-1][0]:
            self.reset()
        self._pairs.append((int(frame.device_ns), int(frame.arrival_ns)))
        host, sigma_ns = self._map(frame.device_ns)
        return ExposureStamp(int(round(host - latency_ns)), sigma_ns * 1e-3, "device")

    def _map(self, device_ns: float) -> tuple[float, float]:
        """(arrival ns, standard error ns) of the fitted line at device time `device_ns`."""
        d0, a0 = self._pairs[0]
        xs = [d - d0 for d, _ in self._pairs]  # relative: ns products stay exact in floats
        ys = [a - a0 for _, a in self._pairs]
        n = len(xs)
        x = device_ns - d0
        if n < 3:
            # too few frames for a drift: offset alone, its scatter unknown
            off = sum(y - xi for xi, y in zip(xs, ys, strict=True)) / n
            self.offset_ns, self.drift = a0 - d0 + off, 0.0
            return a0 + off + x, math.nan
        mx, my = sum(xs) / n, sum(ys) / n
        sxx = sum((xi - mx) ** 2 for xi in xs)
        if sxx <= 0:
            return a0 + my + (x - mx), math.nan
        slope = sum((xi - mx) * (y - my) for xi, y in zip(xs, ys, strict=True)) / sxx
        residual = [y - my - slope * (xi - mx) for xi, y in zip(xs, ys, strict=True)]
        s2 = sum(r * r for r in residual) / (n - 2)
        se = math.sqrt(s2 * (1.0 / n + (x - mx) ** 2 / sxx))
        self.drift = slope - 1.0
        self.offset_ns = a0 + my - slope * (mx + d0)
        return a0 + my + slope * (x - mx), se
