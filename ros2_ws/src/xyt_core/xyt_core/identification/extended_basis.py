"""The extended error model's terms and their basis functions (no ROS import).

Robot-frame terms (rotary and axis harmonics, axis scale) displace the tool tip in
the robot frame; image terms (lens k1, scale gradient) move the image point. Each
term's basis is normalised by a `ModelReference` (joint centre and range, image
centre and half diagonal). See ``xyt_core.identification.extended_model``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from xyt_core.model.kinematics import (
    CameraParameters,
    KinematicParameters,
    robot_to_image,
    tool_tip_position,
)
from xyt_core.model.paper import IMAGE_CENTRE_PX, IMAGE_SIZE

__all__ = [
    "BASE_NAMES",
    "DEFAULT_TERMS",
    "EXTENDED_SQUARES",
    "IMAGE_TERMS",
    "MIN_EXTENDED_THETAS",
    "MODEL_VERSION",
    "ROBOT_TERMS",
    "TERM_COEFFICIENTS",
    "ExtendedModelError",
    "IdentifiabilityError",
    "ModelReference",
]

MODEL_VERSION = "xyt_extended_model/1"
BASE_NAMES = ("gamma", "length", "tau", "zeta", "u0", "v0")
TERM_COEFFICIENTS: dict[str, tuple[str, ...]] = {
    "rotary_1": ("c", "d"),
    "rotary_2": ("xc", "xs", "yc", "ys"),
    "x_axis_2": ("x", "y"),
    "x_axis_3": ("x", "y"),
    "y_axis_2": ("x", "y"),
    "y_axis_3": ("x", "y"),
    "axis_scale": ("x", "y"),
    "lens_k1": ("k1",),
    "scale_gradient": ("u", "v"),
}
TERM_UNITS = {
    "rotary_1": "m",
    "rotary_2": "m",
    "x_axis_2": "m",
    "x_axis_3": "m",
    "y_axis_2": "m",
    "y_axis_3": "m",
    "axis_scale": "1",
    "lens_k1": "1",
    "scale_gradient": "1",
}
ROBOT_TERMS = ("rotary_1", "rotary_2", "x_axis_2", "x_axis_3", "y_axis_2", "y_axis_3", "axis_scale")
IMAGE_TERMS = ("lens_k1", "scale_gradient")
DEFAULT_TERMS = ROBOT_TERMS + IMAGE_TERMS
#: A candidate term enters when the held-out MSE falls by this many standard errors.
Z_MIN = 3.0
#: distinct Θ values below which no extended model is identified (no held-out redundancy)
MIN_EXTENDED_THETAS = 8
#: Θ values of a classical calibration for the extended model when the goal leaves squares
#: at 0: Θ diversity separates the rotary harmonics from L, τ, w0 (the paper's 5 cannot)
EXTENDED_SQUARES = 12
#: Relative singular-value floor of the column-normalised Jacobian (condition 1e8).
RANK_TOL = 1e-8
_BASE_TYPICAL = np.array([1e-3, 1e-6, 1e-2, 1e-3, 1.0, 1.0])


class ExtendedModelError(ValueError):
    """The extended model cannot be built or read; the message says why."""


class IdentifiabilityError(ExtendedModelError):
    """The data cannot determine the requested terms (more unknowns than data, collinear)."""


@dataclass(frozen=True)
class ModelReference:
    """Normalisation of the terms: joint centre x_ref, y_ref and half range h [m]; image
    centre (cu, cv) and reference radius r_ref [px] (half the image diagonal)."""

    x_ref: float
    y_ref: float
    half_range_m: float
    cu: float = IMAGE_CENTRE_PX[0]
    cv: float = IMAGE_CENTRE_PX[1]
    r_ref_px: float = math.hypot(*IMAGE_SIZE) / 2.0

    def __post_init__(self) -> None:
        for name in ("x_ref", "y_ref", "half_range_m", "cu", "cv", "r_ref_px"):
            value = getattr(self, name)
            if not isinstance(value, int | float) or not math.isfinite(value):
                raise ExtendedModelError(f"reference.{name} must be a finite number")
        if not (self.half_range_m > 0 and self.r_ref_px > 0):
            raise ExtendedModelError("reference.half_range_m and r_ref_px must be > 0")

    @staticmethod
    def from_joints(
        x: np.ndarray, y: np.ndarray, image_size: tuple[int, int] = IMAGE_SIZE
    ) -> ModelReference:
        """Centre and half range of the joints of a dataset; the image centre of its camera."""
        x, y = np.asarray(x, float), np.asarray(y, float)
        h = 0.5 * max(float(np.ptp(x)), float(np.ptp(y)), 1e-6)
        w, hgt = image_size
        return ModelReference(
            0.5 * float(x.min() + x.max()),
            0.5 * float(y.min() + y.max()),
            h,
            (w - 1) / 2.0,
            (hgt - 1) / 2.0,
            math.hypot(w, hgt) / 2.0,
        )


def robot_basis(
    term: str, x: np.ndarray, y: np.ndarray, theta: np.ndarray, ref: ModelReference
) -> np.ndarray:
    """Tip displacement per unit coefficient of a robot-frame term, (N, 2, k) [m]."""
    x, y, theta = np.broadcast_arrays(*(np.asarray(a, float) for a in (x, y, theta)))
    z = np.zeros_like(x)
    c1, s1, c2, s2 = np.cos(theta), np.sin(theta), np.cos(2 * theta), np.sin(2 * theta)
    ux, uy = (x - ref.x_ref) / ref.half_range_m, (y - ref.y_ref) / ref.half_range_m
    if term == "rotary_1":
        cols = [(c1, -s1), (s1, c1)]
    elif term == "rotary_2":
        cols = [(c2, z), (s2, z), (z, c2), (z, s2)]
    elif term in ("x_axis_2", "x_axis_3", "y_axis_2", "y_axis_3"):
        u = (ux if term[0] == "x" else uy) ** int(term[-1])
        cols = [(u, z), (z, u)]
    elif term == "axis_scale":
        cols = [(x - ref.x_ref, z), (z, y - ref.y_ref)]
    else:
        raise ExtendedModelError(f"{term!r} is not a robot-frame term ({ROBOT_TERMS})")
    return np.stack([np.stack(c, axis=-1) for c in cols], axis=-1)


def image_basis(term: str, w: np.ndarray, ref: ModelReference) -> np.ndarray:
    """Image displacement per unit coefficient of an image term at points w, (N, 2, k) [px]."""
    w = np.asarray(w, float)
    d = w - np.array([ref.cu, ref.cv])
    if term == "lens_k1":
        rho2 = (d * d).sum(axis=-1) / ref.r_ref_px**2
        return (d * rho2[..., None])[..., None]
    if term == "scale_gradient":
        return np.stack([d * d[..., :1], d * d[..., 1:]], axis=-1) / ref.r_ref_px
    raise ExtendedModelError(f"{term!r} is not an image term ({IMAGE_TERMS})")


def _check_terms(terms: Sequence[str]) -> tuple[str, ...]:
    terms = tuple(terms)
    for t in terms:
        if t not in TERM_COEFFICIENTS:
            raise ExtendedModelError(f"unknown term {t!r}; known: {', '.join(DEFAULT_TERMS)}")
    if len(set(terms)) != len(terms):
        raise ExtendedModelError("a term is listed twice")
    return tuple(t for t in DEFAULT_TERMS if t in terms)  # canonical order


def _split(terms: Sequence[str], coef: np.ndarray) -> dict[str, np.ndarray]:
    out, k = {}, 0
    for t in terms:
        n = len(TERM_COEFFICIENTS[t])
        out[t] = np.asarray(coef[k : k + n], float)
        k += n
    return out


def _n_coef(terms: Sequence[str]) -> int:
    return sum(len(TERM_COEFFICIENTS[t]) for t in terms)


def _model_points(
    base: np.ndarray,
    coef: Mapping[str, np.ndarray],
    scale: float,
    ref: ModelReference,
    x: np.ndarray,
    y: np.ndarray,
    theta: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """(robot-frame tip (N, 2) [m], image point (N, 2) [px]) of the extended model."""
    g, length, tau, zeta, u0, v0 = (float(v) for v in base)
    p = tool_tip_position(x, y, theta, KinematicParameters(g, length, tau))
    for t, c in coef.items():
        if t in ROBOT_TERMS:
            p = p + robot_basis(t, x, y, theta, ref) @ c
    w = robot_to_image(p, CameraParameters(scale, zeta, u0, v0))
    w_lin = w
    for t, c in coef.items():
        if t in IMAGE_TERMS:
            w = w + image_basis(t, w_lin, ref) @ c
    return p, w


def _num(v: float) -> float | None:
    v = float(v)
    return v if math.isfinite(v) else None


def _opt(v: Any) -> float:
    return math.nan if v is None else float(v)


def _plain(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value
