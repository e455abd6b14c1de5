"""Ground truth of the error terms at one state, so nodes can publish it and tests attribute
residuals to causes."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from xyt_sim.chain import Geometry, ideal_tool_tip, tool_offsets, tool_tip
from xyt_sim.errors import (
    AxisErrorMotion,
    BenchErrors,
    RotaryErrorMotion,
    axis_error_motion,
    rotary_error_motion,
)
from xyt_sim.optics import camera_drift
from xyt_sim.thermal import delta_temperature

__all__ = ["ErrorState", "encoder_frame_truth", "error_state"]


@dataclass(frozen=True)
class ErrorState:
    """Every error term's value at joints (x, y, θ) and time t (SI, floats)."""

    t_s: float
    temperature_k: float
    delta_t_k: float
    x_axis: AxisErrorMotion
    y_axis: AxisErrorMotion
    rotary: RotaryErrorMotion
    tool_drift_m: tuple[float, float]  # rotary table frame
    tool_rotation_rad: float
    tool_length_change_m: float
    camera_drift_m: tuple[float, float]  # robot frame
    tip_m: tuple[float, float]  # true tip, robot frame
    ideal_tip_m: tuple[float, float]  # the DH model's tip at the same joints
    tip_error_m: tuple[float, float]  # tip − ideal tip

    def as_dict(self) -> dict[str, float]:
        """Flat 'name': value mapping (SI units in the names), e.g. for a diagnostics message."""
        out = {
            "t_s": self.t_s,
            "temperature_k": self.temperature_k,
            "delta_t_k": self.delta_t_k,
            "tool_rotation_rad": self.tool_rotation_rad,
            "tool_length_change_m": self.tool_length_change_m,
        }
        for prefix, m in (("x", self.x_axis), ("y", self.y_axis)):
            out[f"{prefix}.axial_m"] = float(m.axial)
            out[f"{prefix}.straightness_m"] = float(m.lateral)
            out[f"{prefix}.pitch_rad"] = float(m.pitch)
            out[f"{prefix}.yaw_rad"] = float(m.yaw)
            out[f"{prefix}.roll_rad"] = float(m.roll)
        r = self.rotary
        out["rotary.runout_x_m"] = float(r.runout_x)
        out["rotary.runout_y_m"] = float(r.runout_y)
        out["rotary.wobble_x_rad"] = float(r.wobble_x)
        out["rotary.wobble_y_rad"] = float(r.wobble_y)
        out["rotary.angle_error_rad"] = float(r.angle)
        for name in ("tool_drift_m", "camera_drift_m", "tip_m", "ideal_tip_m", "tip_error_m"):
            vx, vy = getattr(self, name)
            stem = name[:-2]
            out[f"{stem}_x_m"], out[f"{stem}_y_m"] = vx, vy
        return out


def _floats(m: object) -> object:
    return type(m)(**{k: float(v) for k, v in vars(m).items()})


def error_state(
    geometry: Geometry, errors: BenchErrors, x: float, y: float, theta: float, t_s: float
) -> ErrorState:
    """The error motions, temperature and drifts of the bench at nominal joints and time t."""
    b = errors.budget
    d_t = float(delta_temperature(t_s, b.thermal, errors.room_phase))
    tool = tool_offsets(geometry, errors, d_t)
    tip = tool_tip(geometry, errors, x, y, theta, t_s)
    ideal = ideal_tool_tip(geometry, x, y, theta)
    cam = camera_drift(errors, t_s)
    screw = b.thermal.screw_expansion_per_k

    def pair(v: np.ndarray) -> tuple[float, float]:
        return float(v[0]), float(v[1])

    return ErrorState(
        t_s=float(t_s),
        temperature_k=b.thermal.reference_k + d_t,
        delta_t_k=d_t,
        x_axis=_floats(axis_error_motion(errors.x, b.linear, x, d_t, screw)),
        y_axis=_floats(axis_error_motion(errors.y, b.linear, y, d_t, screw)),
        rotary=_floats(rotary_error_motion(errors.rotary, b.rotary, theta)),
        tool_drift_m=(float(tool.drift_x), float(tool.drift_y)),
        tool_rotation_rad=float(tool.rotation),
        tool_length_change_m=float(tool.length_change),
        camera_drift_m=pair(cam),
        tip_m=pair(tip),
        ideal_tip_m=pair(ideal),
        tip_error_m=pair(tip - ideal),
    )


def encoder_frame_truth(truth: Mapping[str, float]) -> dict[str, float]:
    """The truth in the frame the encoders see: u0, v0 shifted by the half backlash.

    `truth` holds the simulator's true parameters (``scale`` [m/px], ``zeta`` [rad],
    ``u0``, ``v0`` [px], ``backlash`` [m]). The readings lead the platform by (b/2, b/2),
    so w = (1/λ) R (p_reading − (b/2, b/2)) + w0 and the image origin a calibration
    identifies from readings is w0_enc = w0 − (1/λ) R (b/2, b/2) (eq. 8; R the planar
    block of Rot_z(ζ) Rot_y(π)). The other values are returned as they are.
    """
    half = 0.5 * truth.get("backlash", 0.0)
    c, s = np.cos(truth["zeta"]), np.sin(truth["zeta"])
    rotation = np.array([[-c, -s], [-s, c]])
    shift = rotation @ np.array([half, half]) / truth["scale"]
    out = dict(truth)
    out["u0"] = truth["u0"] - float(shift[0])
    out["v0"] = truth["v0"] - float(shift[1])
    return out
