"""Kinematic model of the XYΘ micropositioner and the image ↔ robot transform.

This module is the single home of the model (paper §II-A, eqs. 1, 7 and 8):

* forward kinematics, as the DH chain of homogeneous transforms
  ``R_T_t = R_T_0 · 0_T_3 · 3_T_t`` and as its closed form
  (``x_R = X + Y sin γ + L cos(Θ − γ + τ)``, ``y_R = Y cos γ + L sin(Θ − γ + τ)``;
  the closed form printed in the paper has typesetting errors, the chain is the
  reference and the tests check that both agree);
* inverse kinematics (joints X, Y that put the tool tip at a point for a given Θ);
* the image ↔ robot transform ``w = (1/λ) R p + w0`` (eq. 8);
* the scale factor λ = Δq / Δw (eq. 7).

Everything is SI (m, rad) and pixels; functions broadcast over arrays of joints
and over arrays of parameters (a differential-evolution population can be passed
as parameter fields of shape ``(S, 1)`` against joints of shape ``(N,)``).
No ROS import.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

ArrayLike = float | np.ndarray

__all__ = [
    "CameraParameters",
    "JointLimits",
    "KinematicParameters",
    "ScaleFactor",
    "UnreachableError",
    "image_rotation",
    "image_to_robot",
    "joints_for_image_point",
    "joints_for_tool_tip",
    "robot_to_image",
    "scale_factor",
    "scale_factor_per_axis",
    "tool_tip_joint_jacobian",
    "tool_tip_parameter_jacobian",
    "tool_tip_position",
    "tool_tip_position_dh",
    "tool_tip_transform_dh",
]


@dataclass(frozen=True)
class KinematicParameters:
    """Geometric parameters of the micropositioner (paper Fig. 2).

    gamma: [rad] deviation of the X-Y axes from perpendicular;
    length: [m] L, distance of the tool tip from the Θ rotation centre;
    tau: [rad] direction of the tool tip in the rotary stage frame.
    Fields may be numpy arrays (e.g. a population), they broadcast.
    """

    gamma: ArrayLike
    length: ArrayLike
    tau: ArrayLike


@dataclass(frozen=True)
class CameraParameters:
    """Image ↔ robot frame relation of eq. 8.

    scale: [m/px] λ; zeta: [rad] ζ, rotation of the image frame;
    u0, v0: [px] image position of the robot frame origin.
    """

    scale: ArrayLike
    zeta: ArrayLike
    u0: ArrayLike
    v0: ArrayLike


class UnreachableError(ValueError):
    """A tool tip target needs a joint value outside the joint limits."""


def _describe_joint(joint: str, value: float) -> str:
    if joint == "theta":
        return f"{math.degrees(value):.4f} deg ({value:.6g} rad)"
    return f"{value * 1e6:.3f} um ({value:.6g} m)"


_JOINT_LABELS = {"x": "X joint", "y": "Y joint", "theta": "Theta joint"}


@dataclass(frozen=True)
class JointLimits:
    """Soft limits of the three joints: x, y [m], theta [rad]; unbounded by default."""

    x_min: float = -math.inf
    x_max: float = math.inf
    y_min: float = -math.inf
    y_max: float = math.inf
    theta_min: float = -math.inf
    theta_max: float = math.inf

    def __post_init__(self) -> None:
        for joint in ("x", "y", "theta"):
            lo, hi = getattr(self, f"{joint}_min"), getattr(self, f"{joint}_max")
            if math.isnan(lo) or math.isnan(hi) or lo > hi:
                raise ValueError(f"JointLimits: {joint}_min ({lo}) must be <= {joint}_max ({hi})")

    def contains(self, x: ArrayLike, y: ArrayLike, theta: ArrayLike) -> bool | np.ndarray:
        """True where all three joints are within their limits (broadcasts)."""
        inside = (
            (np.asarray(x) >= self.x_min)
            & (np.asarray(x) <= self.x_max)
            & (np.asarray(y) >= self.y_min)
            & (np.asarray(y) <= self.y_max)
            & (np.asarray(theta) >= self.theta_min)
            & (np.asarray(theta) <= self.theta_max)
        )
        return bool(inside) if np.ndim(inside) == 0 else inside

    def check(self, x: ArrayLike, y: ArrayLike, theta: ArrayLike) -> None:
        """Raise UnreachableError naming the first joint value outside its limits."""
        for joint, value in (("x", x), ("y", y), ("theta", theta)):
            values = np.atleast_1d(np.asarray(value, dtype=float))
            lo, hi = getattr(self, f"{joint}_min"), getattr(self, f"{joint}_max")
            bad = ~((values >= lo) & (values <= hi))
            if not bad.any():
                continue
            i = int(np.flatnonzero(bad.ravel())[0])
            v = float(values.ravel()[i])
            where = f" (target {i} of {values.size})" if values.size > 1 else ""
            if math.isnan(v):
                raise UnreachableError(f"{_JOINT_LABELS[joint]} value is NaN{where}")
            side, limit = ("below its lower", lo) if v < lo else ("above its upper", hi)
            raise UnreachableError(
                f"{_JOINT_LABELS[joint]} {_describe_joint(joint, v)}{where} is {side} limit "
                f"{_describe_joint(joint, limit)}"
            )


def _angle(theta: ArrayLike, params: KinematicParameters) -> np.ndarray:
    return np.asarray(theta) - np.asarray(params.gamma) + np.asarray(params.tau)


def tool_tip_position(
    x: ArrayLike, y: ArrayLike, theta: ArrayLike, params: KinematicParameters
) -> np.ndarray:
    """Tool tip in the robot frame, eq. 1 in closed form; shape broadcast(...) + (2,), metres."""
    gamma = np.asarray(params.gamma)
    length = np.asarray(params.length)
    phi = _angle(theta, params)
    y = np.asarray(y)
    x_r = x + y * np.sin(gamma) + length * np.cos(phi)
    y_r = y * np.cos(gamma) + length * np.sin(phi)
    x_r, y_r = np.broadcast_arrays(x_r, y_r)
    return np.stack([x_r, y_r], axis=-1)


def tool_tip_parameter_jacobian(
    x: ArrayLike, y: ArrayLike, theta: ArrayLike, params: KinematicParameters
) -> np.ndarray:
    """d(x_R, y_R)/d(gamma, length, tau); shape broadcast(...) + (2, 3)."""
    gamma = np.asarray(params.gamma)
    length = np.asarray(params.length)
    phi = _angle(theta, params)
    y = np.asarray(y)
    c, s = np.cos(phi), np.sin(phi)
    d_gamma = (y * np.cos(gamma) + length * s, -y * np.sin(gamma) - length * c)
    d_length = (c, s)
    d_tau = (-length * s, length * c)
    cols = [np.stack(np.broadcast_arrays(*d), axis=-1) for d in (d_gamma, d_length, d_tau)]
    cols = np.broadcast_arrays(*cols)
    return np.stack(cols, axis=-1)


def tool_tip_joint_jacobian(
    x: ArrayLike, y: ArrayLike, theta: ArrayLike, params: KinematicParameters
) -> np.ndarray:
    """d(x_R, y_R)/d(X, Y, Θ); shape broadcast(...) + (2, 3)."""
    gamma = np.asarray(params.gamma)
    length = np.asarray(params.length)
    phi = _angle(theta, params)
    shape = np.broadcast_shapes(np.shape(x), np.shape(y), np.shape(phi), np.shape(gamma))
    jac = np.zeros(shape + (2, 3))
    jac[..., 0, 0] = 1.0
    jac[..., 0, 1] = np.sin(gamma)
    jac[..., 1, 1] = np.cos(gamma)
    jac[..., 0, 2] = -length * np.sin(phi)
    jac[..., 1, 2] = length * np.cos(phi)
    return jac


# --- DH chain (Table I) -------------------------------------------------------


def _rot(axis: str, angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    t = np.eye(4)
    i, j = {"x": (1, 2), "y": (2, 0), "z": (0, 1)}[axis]
    t[i, i], t[i, j], t[j, i], t[j, j] = c, -s, s, c
    return t


def _trans(axis: str, distance: float) -> np.ndarray:
    t = np.eye(4)
    t["xyz".index(axis), 3] = distance
    return t


def tool_tip_transform_dh(
    x: float, y: float, theta: float, params: KinematicParameters
) -> np.ndarray:
    """Homogeneous transform R_T_t = R_T_0 · 0_T_3 · 3_T_t of the DH chain (§II-A, Table I).

    R_T_0 = Rot_y(π/2) Rot_z(π/2);
    0_T_3 = Rot_z(π/2) Trans_z(X) Rot_x(π/2 − γ) Rot_z(π/2) Trans_z(Y) Rot_x(π/2) Rot_z(Θ);
    3_T_t = Rot_z(τ) Trans_x(L).
    The tool tip is the translation column: [0, 3] = x_R, [1, 3] = y_R, [2, 3] = 0.
    Scalars only (a 4x4 matrix); use tool_tip_position for arrays.
    """
    gamma, length, tau = float(params.gamma), float(params.length), float(params.tau)
    half_pi = math.pi / 2
    r_t_0 = _rot("y", half_pi) @ _rot("z", half_pi)
    t_0_3 = (
        _rot("z", half_pi)
        @ _trans("z", x)
        @ _rot("x", half_pi - gamma)
        @ _rot("z", half_pi)
        @ _trans("z", y)
        @ _rot("x", half_pi)
        @ _rot("z", theta)
    )
    t_3_t = _rot("z", tau) @ _trans("x", length)
    return r_t_0 @ t_0_3 @ t_3_t


def tool_tip_position_dh(
    x: float, y: float, theta: float, params: KinematicParameters
) -> np.ndarray:
    """Tool tip (x_R, y_R) from the DH chain product (eq. 1); shape (2,), metres."""
    return tool_tip_transform_dh(x, y, theta, params)[:2, 3].copy()


# --- inverse kinematics ------------------------------------------------------


def joints_for_tool_tip(
    p: np.ndarray | tuple[float, float],
    theta: ArrayLike,
    params: KinematicParameters,
    limits: JointLimits | None = None,
) -> tuple[float, float] | tuple[np.ndarray, np.ndarray]:
    """Joints (X, Y) that put the tool tip at robot-frame point p for a given Θ (inverse eq. 1).

    Y = (y_R − L sin(Θ − γ + τ)) / cos γ,  X = x_R − Y sin γ − L cos(Θ − γ + τ).
    p has shape (2,) or (..., 2); returns floats for one point, arrays otherwise.
    Raises UnreachableError if limits are given and a joint (X, Y or Θ) is outside them.
    """
    p = np.asarray(p, dtype=float)
    if p.shape[-1:] != (2,):
        raise ValueError(f"tool tip point must have shape (..., 2), got {p.shape}")
    gamma = np.asarray(params.gamma, dtype=float)
    length = np.asarray(params.length, dtype=float)
    phi = _angle(theta, params)
    y = (p[..., 1] - length * np.sin(phi)) / np.cos(gamma)
    x = p[..., 0] - y * np.sin(gamma) - length * np.cos(phi)
    if limits is not None:
        limits.check(x, y, theta)
    if np.ndim(x) == 0:
        return float(x), float(y)
    return x, y


def joints_for_image_point(
    w: np.ndarray | tuple[float, float],
    theta: ArrayLike,
    params: KinematicParameters,
    camera: CameraParameters,
    limits: JointLimits | None = None,
) -> tuple[float, float] | tuple[np.ndarray, np.ndarray]:
    """Joints (X, Y) that put the tool tip at image point w = (u, v) px for Θ (eqs. 8 and 1)."""
    return joints_for_tool_tip(image_to_robot(w, camera), theta, params, limits)


# --- image <-> robot (eq. 8) -------------------------------------------------


def image_rotation(zeta: ArrayLike) -> np.ndarray:
    """Planar block of R = Rot_z(ζ) Rot_y(π): [[−cos ζ, −sin ζ], [−sin ζ, cos ζ]], (..., 2, 2).

    R is a reflection (det −1, R = Rᵀ = R⁻¹): the image axes are mirrored with
    respect to the robot frame.
    """
    c, s = np.cos(zeta), np.sin(zeta)
    return np.stack([np.stack([-c, -s], axis=-1), np.stack([-s, c], axis=-1)], axis=-2)


def robot_to_image(p: np.ndarray, camera: CameraParameters) -> np.ndarray:
    """Image point w = (1/λ) R p + w0 of a robot-frame point p [m] (eq. 8); shape (..., 2), px."""
    p = np.asarray(p, dtype=float)
    zeta = np.asarray(camera.zeta)
    c, s = np.cos(zeta), np.sin(zeta)
    inv_scale = 1.0 / np.asarray(camera.scale)
    u = inv_scale * (-c * p[..., 0] - s * p[..., 1]) + camera.u0
    v = inv_scale * (-s * p[..., 0] + c * p[..., 1]) + camera.v0
    u, v = np.broadcast_arrays(u, v)
    return np.stack([u, v], axis=-1)


def image_to_robot(w: np.ndarray, camera: CameraParameters) -> np.ndarray:
    """Robot-frame point p = λ R (w − w0) of an image point w [px] (inverse of eq. 8, R⁻¹ = R)."""
    w = np.asarray(w, dtype=float)
    zeta = np.asarray(camera.zeta)
    c, s = np.cos(zeta), np.sin(zeta)
    du = w[..., 0] - camera.u0
    dv = w[..., 1] - camera.v0
    scale = np.asarray(camera.scale)
    x = scale * (-c * du - s * dv)
    y = scale * (-s * du + c * dv)
    x, y = np.broadcast_arrays(x, y)
    return np.stack([x, y], axis=-1)


# --- scale factor (eq. 7) ----------------------------------------------------


def _increment_lengths(name: str, increments: np.ndarray) -> np.ndarray:
    a = np.asarray(increments, dtype=float)
    if a.ndim == 2 and a.shape[1] == 2:
        a = np.hypot(a[:, 0], a[:, 1])
    elif a.ndim == 1:
        a = np.abs(a)
    else:
        raise ValueError(f"{name} must have shape (n,) or (n, 2), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} contains non-finite values")
    return a


def scale_factor(joint_increments: np.ndarray, pixel_increments: np.ndarray) -> float:
    """λ = Δq / Δw [m/px] (eq. 7) from n increments: Σ|Δq_i| / Σ|Δw_i|.

    Increments are shape (n,) (signed lengths) or (n, 2) (vectors: joint [ΔX, ΔY] in m,
    image [Δu, Δv] in px); lengths are compared, so the image rotation ζ and the
    axes' non-perpendicularity γ do not matter.
    """
    dq = _increment_lengths("joint_increments", joint_increments)
    dw = _increment_lengths("pixel_increments", pixel_increments)
    if dq.shape != dw.shape:
        raise ValueError(f"{dq.size} joint increments but {dw.size} pixel increments")
    total = float(dw.sum())
    if dq.size == 0 or total <= 0.0:
        raise ValueError("scale factor needs at least one increment with a non-zero image motion")
    return float(dq.sum()) / total


@dataclass(frozen=True)
class ScaleFactor:
    """Scale factor λ (eq. 7) overall and per joint axis, [m/px].

    The *_std fields are sample standard deviations of the per-increment ratios
    |Δq_i| / |Δw_i| (the spread of one increment; the uncertainty of the value is
    std / sqrt(n)). NaN where fewer than 2 increments were available.
    """

    scale: float
    scale_std: float
    scale_x: float
    scale_x_std: float
    scale_y: float
    scale_y_std: float
    n_x: int
    n_y: int


def scale_factor_per_axis(
    joint_increments: np.ndarray, pixel_increments: np.ndarray
) -> ScaleFactor:
    """λ overall and from X and from Y moves (eq. 7), with spreads.

    joint_increments: (n, 2) [ΔX, ΔY] in m, each increment a move of one axis (e.g. the
    sides of a rectangular path repeated 5 times, as in the paper); pixel_increments:
    (n, 2) [Δu, Δv] in px. An increment counts for X when |ΔX| > |ΔY|.
    """
    dq_vec = np.asarray(joint_increments, dtype=float)
    dw_vec = np.asarray(pixel_increments, dtype=float)
    if dq_vec.ndim != 2 or dq_vec.shape[1] != 2 or dw_vec.shape != dq_vec.shape:
        raise ValueError(
            f"increments must both have shape (n, 2), got {dq_vec.shape} and {dw_vec.shape}"
        )
    dq = _increment_lengths("joint_increments", dq_vec)
    dw = _increment_lengths("pixel_increments", dw_vec)
    if np.any(dw <= 0.0):
        i = int(np.flatnonzero(dw <= 0.0)[0])
        raise ValueError(f"increment {i} has no image motion: cannot compute a scale factor")
    ratios = dq / dw
    along_x = np.abs(dq_vec[:, 0]) > np.abs(dq_vec[:, 1])

    def _std(r: np.ndarray) -> float:
        return float(np.std(r, ddof=1)) if r.size >= 2 else math.nan

    def _ratio(mask: np.ndarray) -> float:
        return float(dq[mask].sum() / dw[mask].sum()) if mask.any() else math.nan

    return ScaleFactor(
        scale=scale_factor(dq, dw),
        scale_std=_std(ratios),
        scale_x=_ratio(along_x),
        scale_x_std=_std(ratios[along_x]),
        scale_y=_ratio(~along_x),
        scale_y_std=_std(ratios[~along_x]),
        n_x=int(along_x.sum()),
        n_y=int((~along_x).sum()),
    )
