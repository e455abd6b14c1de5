"""The simulated microscope camera as a camera backend. No ROS import.

Renders the sphere (``render.MicroscopeRenderer``) where a `Scene` says it is at the
exposure's instant, crops the area of interest, and paces frames at the rate a real CCD
would deliver them: the configured ``frame_rate``, capped by the exposure and, with
``readout_model: stingray_f125``, by the readout time of the AOI's rows
(``readout.frame_rate``). sim_camera is the camera node over this backend with the scene
fed by the simulated stage's true tool tip; its frames carry the exposure mid-point itself
(the stamp of the tool-tip sample shown). With ``device_clock`` the backend instead
behaves as a GenICam camera with its own oscillator (offset, drift) and a transfer latency
with jitter: frames then carry a device time stamp and an arrival time, and the true
exposure mid-point in ``extra["true_mid_ns"]`` (the stamp mapping's benchmark).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from xyt_vision.camera_backend import (
    Aoi,
    CameraFrame,
    Clock,
    DeviceLost,
    FrameTimeout,
    ParameterRefused,
    ParameterSpec,
    check_number,
    exposure_warning,
    writable_spec,
)
from xyt_vision.readout import READOUT_MODELS, frame_rate
from xyt_vision.render import MicroscopeRenderer

Scene = Callable[[int], "tuple[float, float, int] | None"]
"""exposure instant [ns] -> (u, v) px of the sphere and the exposure stamp [ns], or None."""

SIM_PARAMETERS: dict[str, ParameterSpec] = {
    "frame_rate": ParameterSpec(7.5, "[Hz] configured frame rate (the camera's at most)"),
    "exposure_s": ParameterSpec(0.0, "[s] exposure time (0 = instantaneous); caps the rate"),
    "readout_model": ParameterSpec(
        "none", "none | stingray_f125: the CCD's AOI readout caps the rate"
    ),
    "aoi_x": ParameterSpec(0, "[px] AOI offset, columns"),
    "aoi_y": ParameterSpec(0, "[px] AOI offset, rows"),
    "aoi_width": ParameterSpec(0, "[px] AOI width (0 = the full width)"),
    "aoi_height": ParameterSpec(0, "[px] AOI height (0 = the full height)"),
    "device_clock": ParameterSpec(False, "stamp as a GenICam camera: device time + arrival", True),
    "device_offset_s": ParameterSpec(1234.5, "[s] device clock minus host clock at start", True),
    "device_drift_ppm": ParameterSpec(40.0, "[1e-6] device oscillator's rate error", True),
    "transfer_latency_s": ParameterSpec(0.012, "[s] end of exposure to arrival, mean", True),
    "transfer_jitter_s": ParameterSpec(0.002, "[s] arrival jitter, rms (exponential)", True),
}


def centre_scene(width: int, height: int) -> Scene:
    """A sphere at rest at the image centre, stamped at the exposure instant."""
    return lambda t_ns: (width / 2.0, height / 2.0, t_ns)


class SimBackend:
    """The simulated camera (see the module text)."""

    name = "sim"

    def __init__(
        self,
        renderer: MicroscopeRenderer | None = None,
        scene: Scene | None = None,
        settings: Mapping[str, Any] | None = None,
        clock: Clock = time.time_ns,
        seed: int = 0,
    ) -> None:
        self.renderer = renderer or MicroscopeRenderer(seed=seed)
        w, h = self.renderer.width, self.renderer.height
        self.scene = scene or centre_scene(w, h)
        self.settings = {k: spec.default for k, spec in SIM_PARAMETERS.items()}
        self._clock = clock
        self._rng = np.random.default_rng(seed)
        self._open = False
        self._streaming = False
        self._next_ns: int | None = None
        self._sequence = 0
        self._t0_ns = 0
        self._lock = threading.Lock()
        self.warnings: list[str] = []
        for key, value in (settings or {}).items():
            if key not in SIM_PARAMETERS:
                raise ParameterRefused(key, value, f"no such setting of the {self.name} backend")
            if SIM_PARAMETERS[key].read_only:
                self.settings[key] = value
            else:
                self._check(key, value, {**self.settings, key: value})
                self.settings[key] = value
        self._check("aoi_x", self.settings["aoi_x"], self.settings)

    # -- settings -------------------------------------------------------------------
    def parameters(self) -> Mapping[str, ParameterSpec]:
        return SIM_PARAMETERS

    @property
    def sensor_size(self) -> tuple[int, int]:
        return self.renderer.width, self.renderer.height

    def aoi(self, s: Mapping[str, Any] | None = None) -> Aoi:
        s = self.settings if s is None else s
        sw, sh = self.sensor_size
        return Aoi(
            int(s["aoi_x"]),
            int(s["aoi_y"]),
            int(s["aoi_width"]) or sw - int(s["aoi_x"]),
            int(s["aoi_height"]) or sh - int(s["aoi_y"]),
        )

    def _check(self, key: str, value: Any, s: Mapping[str, Any]) -> None:
        sw, sh = self.sensor_size
        if key == "frame_rate":
            check_number(key, value, 1e-3, 1e4)
        elif key == "exposure_s":
            check_number(key, value, 0.0, 60.0)
        elif key == "readout_model":
            if value not in ("none", *READOUT_MODELS):
                raise ParameterRefused(key, value, f"not none or {', '.join(READOUT_MODELS)}")
            model = READOUT_MODELS.get(str(value))
            if model is not None and self.aoi(s).height > model.active_rows:
                raise ParameterRefused(
                    key,
                    value,
                    f"the AOI's {self.aoi(s).height} rows exceed its {model.active_rows}",
                )
        elif key in ("aoi_x", "aoi_y", "aoi_width", "aoi_height"):
            check_number(key, value, 0, sw if key in ("aoi_x", "aoi_width") else sh, integer=True)
            why = self.aoi(s).within(sw, sh)
            if why:
                raise ParameterRefused(key, value, why)

    def set_parameter(self, name: str, value: Any) -> Any:
        writable_spec(SIM_PARAMETERS, self.name, name, value)
        with self._lock:
            self._check(name, value, {**self.settings, name: value})
            self.settings[name] = value
            warning = exposure_warning(
                float(self.settings["exposure_s"]), 1.0 / float(self.settings["frame_rate"])
            )
            self.warnings = [warning] if warning else []
        return value

    def set_aoi(self, aoi: Aoi) -> None:
        """Set the four AOI settings at once (refused whole if they do not fit)."""
        with self._lock:
            new = {**self.settings, "aoi_x": aoi.x, "aoi_y": aoi.y, "aoi_width": aoi.width}
            new["aoi_height"] = aoi.height
            for key in ("aoi_x", "aoi_y", "aoi_width", "aoi_height"):
                self._check(key, new[key], new)
            self.settings = new

    def get_parameter(self, name: str) -> Any:
        return self.settings[name]

    @property
    def frame_period_s(self) -> float:
        model = READOUT_MODELS.get(str(self.settings["readout_model"]))
        rate = frame_rate(
            model,
            float(self.settings["frame_rate"]),
            self.aoi().height,
            float(self.settings["exposure_s"]),
        )
        return 1.0 / rate

    # -- stream ---------------------------------------------------------------------
    def open(self) -> None:
        self._open = True
        self._t0_ns = self._clock()

    def start(self) -> None:
        if not self._open:
            raise DeviceLost("the simulated camera is not open")
        self._streaming = True
        self._next_ns = None

    def stop(self) -> None:
        self._streaming = False

    def close(self) -> None:
        self._open = self._streaming = False

    def frame_at(self, now_ns: int) -> CameraFrame | None:
        """The frame exposed at `now_ns` (its scene), or None when the scene has nothing yet."""
        with self._lock:
            aoi = self.aoi()
            exposure = float(self.settings["exposure_s"])
            device = bool(self.settings["device_clock"])
        seen = self.scene(now_ns)
        if seen is None:
            return None
        u, v, mid_ns = seen
        if not (math.isfinite(u) and math.isfinite(v)):
            return None
        full = self.renderer.render(u, v)
        image = np.ascontiguousarray(full[aoi.y : aoi.y + aoi.height, aoi.x : aoi.x + aoi.width])
        bits = self.renderer.bit_depth
        self._sequence += 1
        common = {
            "image": image,
            "encoding": "mono8" if bits <= 8 else "mono16",
            "bit_depth": int(bits),
            "aoi": aoi,
            "exposure_s": exposure,
            "sequence": self._sequence,
            "extra": {"u": u, "v": v, "true_mid_ns": int(mid_ns)},
        }
        if not device:
            return CameraFrame(arrival_ns=self._clock(), exposure_mid_ns=int(mid_ns), **common)
        s = self.settings
        host_start = mid_ns - 0.5 * exposure * 1e9
        device_ns = (host_start - self._t0_ns) * (1 + float(s["device_drift_ppm"]) * 1e-6) + float(
            s["device_offset_s"]
        ) * 1e9
        jitter = (
            float(self._rng.exponential(float(s["transfer_jitter_s"])))
            if float(s["transfer_jitter_s"]) > 0
            else 0.0
        )
        arrival = (
            mid_ns
            + (
                0.5 * exposure
                + float(s["transfer_latency_s"])
                - float(s["transfer_jitter_s"])
                + jitter
            )
            * 1e9
        )
        return CameraFrame(
            arrival_ns=int(round(arrival)), device_ns=int(round(device_ns)), **common
        )

    def grab(self, timeout_s: float) -> CameraFrame:
        """The next frame on the frame grid of the backend's clock (sleeping in wall time)."""
        if not self._streaming:
            raise DeviceLost("the simulated camera is not streaming")
        period_ns = int(round(self.frame_period_s * 1e9))
        now = self._clock()
        if self._next_ns is None:
            self._next_ns = now
        wait_s = (self._next_ns - now) * 1e-9
        if wait_s > timeout_s:
            time.sleep(max(0.0, timeout_s))
            raise FrameTimeout(f"no frame within {timeout_s:g} s")
        if wait_s > 0:
            time.sleep(wait_s)
        due = self._next_ns
        self._next_ns = max(due + period_ns, self._clock() - period_ns // 2)
        frame = self.frame_at(due)
        if frame is None:
            raise FrameTimeout("the simulated scene has nothing to show yet")
        return frame

    def status(self) -> dict[str, str]:
        aoi = self.aoi()
        return {
            "aoi": f"{aoi.x},{aoi.y},{aoi.width},{aoi.height}",
            "readout_model": str(self.settings["readout_model"]),
            "max_frame_rate_hz": f"{1.0 / self.frame_period_s:.3f}",
        }
