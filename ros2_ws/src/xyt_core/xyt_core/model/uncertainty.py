"""Predicted 2×2 covariance of the tool tip wherever a position is given (no ROS).

For a position computed by forward kinematics at joints q (or reached by inverse
kinematics at the joints it returned), the error of the tool tip has three independent
parts, each propagated linearly:

* the parameters' uncertainty: J_p Σ_p J_pᵀ, J_p = ∂p/∂(γ, L, τ) (eq. 1,
  ``kinematics.tool_tip_parameter_jacobian``) in the robot frame [m²], or
  ∂w/∂(γ, L, τ, ζ, u0, v0[, λ]) (eqs. 1 and 8, ``costs.classical_jacobian``) in the image
  [px²]; for an extended model its own Jacobian over base and term coefficients;
* the positioning repeatability: J_q diag(σ_X², σ_Y², σ_Θ²) J_qᵀ (the encoders do not see
  the end-of-move scatter), times R/λ in the image;
* a drift model's prediction covariance (``drift.DriftModel.predict``), when given.

A self model's validation measures the tool tip through a robot frame located in the
image at validation time (IV-B-1, ``procedures.locate_frame``): attained
p = λ R (w − w_c) + p_c(γ), w_c the mean image of the tip at Θ0 and Θ0 + π, p_c the
rotation centre at the probe joints. ``located_tool_tip_covariance`` adds what that frame
contributes (``LocatedFrame``): the origin's noise (centroid and end-of-move scatter of
the two probe images), λ's and ζ's σ about the rotation centre, and γ enters through
p − p_c (the frame is located with the same γ), not through p alone.

``centroid_noise_sigma``: the σ of one centroid measurement, from measurements at rest
(the noise the measured errors add to the tool tip's; validations measure it, not assume it).

``model_error_px``: what a fitted image model leaves out (lack of fit): the residuals'
variance beyond what the measurement noise (centroid σ, repeatability) explains. A
calibration stores it (``extra["model_error_px"]``, ``MODEL_ERROR_KEY``) and
``predict_tool_tip`` adds it, isotropic, to both covariances: at a new point the model's
unmodelled error is as large as at the identified ones, and no parameter covariance shows it.

``combine_estimate``: an identified parameter combined with an independent estimate of it
(inverse-variance weights), its covariance with the others updated accordingly.

``predict_tool_tip`` / ``predict_joints`` do this for a stored ``Calibration`` (its
extended model when it has one): forward and inverse kinematics with both covariances,
the one function behind the node's FK, IK, MoveToolTip and the validation's predicted σ.

The classical identification takes λ as exact; ``classical_covariance_with_scale`` adds
λ's own uncertainty (σ_λ from eq. 7's increments) through the sensitivity of the
estimate to λ, dθ̂/dλ = −(JᵀJ)⁻¹ Jᵀ ∂r/∂λ, giving the 7×7 covariance of
(γ, L, τ, ζ, u0, v0, λ).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from xyt_core.identification.costs import classical_image_points, classical_jacobian
from xyt_core.identification.extended_model import ExtendedModel
from xyt_core.model.kinematics import (
    ArrayLike,
    CameraParameters,
    KinematicParameters,
    ScaleFactor,
    image_rotation,
    tool_tip_joint_jacobian,
    tool_tip_parameter_jacobian,
    tool_tip_position,
)
from xyt_core.records.calibration import Calibration

__all__ = [
    "LocatedFrame",
    "MODEL_ERROR_KEY",
    "NOISE_FRAMES_MIN",
    "Repeatability",
    "centroid_noise_sigma",
    "classical_covariance_with_scale",
    "combine_estimate",
    "extended_image_covariance",
    "extended_tool_tip_covariance",
    "image_point_covariance",
    "located_tool_tip_covariance",
    "model_error_of",
    "model_error_px",
    "radial_sigma",
    "repeatability_covariance",
    "scale_sigma",
    "tool_tip_covariance",
    "with_scale_uncertainty",
]


@dataclass(frozen=True)
class Repeatability:
    """End-of-move scatter (1σ): linear axes [m], rotary axis [rad]; the bench's figures."""

    linear_m: float = 0.1e-6
    rotary_rad: float = 2e-6

    def __post_init__(self) -> None:
        for name in ("linear_m", "rotary_rad"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"Repeatability.{name} must be finite and >= 0, got {v}")

    @classmethod
    def from_settings(cls, settings: Any) -> Repeatability:
        """The repeatability that settings give (the one place that reads them).

        `settings` has ``repeatability_linear`` [m] and ``repeatability_rotary`` [rad]:
        as attributes (a session's settings) or as keys (a node's parameters).
        """
        if isinstance(settings, Mapping):
            return cls(settings["repeatability_linear"], settings["repeatability_rotary"])
        return cls(settings.repeatability_linear, settings.repeatability_rotary)


def _joints(
    x: ArrayLike, y: ArrayLike, theta: ArrayLike
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return np.broadcast_arrays(*(np.atleast_1d(np.asarray(a, float)) for a in (x, y, theta)))


def _cov(cov: np.ndarray, p: int) -> np.ndarray:
    c = np.asarray(cov, float)
    if c.shape != (p, p):
        raise ValueError(f"parameter covariance must be {p} x {p}, got {c.shape}")
    if not np.all(np.isfinite(c)):
        raise ValueError("parameter covariance holds non-finite values (undetermined parameters)")
    return c


def repeatability_covariance(
    x: ArrayLike, y: ArrayLike, theta: ArrayLike, params: KinematicParameters, rep: Repeatability
) -> np.ndarray:
    """Robot-frame covariance (N, 2, 2) [m²] of the tip from the positioning repeatability."""
    x, y, theta = _joints(x, y, theta)
    jq = tool_tip_joint_jacobian(x, y, theta, params)
    sq = np.diag([rep.linear_m**2, rep.linear_m**2, rep.rotary_rad**2])
    return jq @ sq @ np.swapaxes(jq, -1, -2)


def tool_tip_covariance(
    x: ArrayLike,
    y: ArrayLike,
    theta: ArrayLike,
    params: KinematicParameters,
    covariance: np.ndarray,
    repeatability: Repeatability | None = None,
    drift_covariance_m2: np.ndarray | None = None,
) -> np.ndarray:
    """Predicted covariance (N, 2, 2) [m²] of the tool tip in the robot frame at joints q.

    covariance: 3×3 of (γ, L, τ) (a self-calibration's, or the first block of a
    classical one); repeatability and a drift covariance (2×2, m²) are added when given.
    """
    x, y, theta = _joints(x, y, theta)
    jp = tool_tip_parameter_jacobian(x, y, theta, params)
    out = jp @ _cov(covariance, 3) @ np.swapaxes(jp, -1, -2)
    if repeatability is not None:
        out = out + repeatability_covariance(x, y, theta, params, repeatability)
    if drift_covariance_m2 is not None:
        out = out + np.asarray(drift_covariance_m2, float)
    return out


@dataclass(frozen=True)
class LocatedFrame:
    """A self model's robot frame as located in the image (``sequences.RobotFrameProbe``):
    probe joints X, Y [m] and Θ0 [rad] (images at Θ0 and Θ0 + π), λ [m/px] and ζ [rad] with
    their σ (NaN: unknown, left out), and the σ of one centroid [px]."""

    x: float
    y: float
    theta0: float
    scale: float
    scale_sigma: float
    zeta_sigma: float
    centroid_sigma_px: float

    def centre(self, gamma: float) -> np.ndarray:
        """Rotation centre at the probe joints in the robot frame, (X + Y sin γ, Y cos γ) [m]."""
        return np.array([self.x + self.y * math.sin(gamma), self.y * math.cos(gamma)])


def _finite_or_zero(v: float) -> float:
    return float(v) if math.isfinite(v) else 0.0


def located_tool_tip_covariance(
    x: ArrayLike,
    y: ArrayLike,
    theta: ArrayLike,
    params: KinematicParameters,
    covariance: np.ndarray,
    frame: LocatedFrame,
    repeatability: Repeatability | None = None,
) -> np.ndarray:
    """Predicted covariance (N, 2, 2) [m²] of the tool tip at joints q *as measured through
    a located frame* (module docstring): eq. 1's parameters through ∂(p − p_c)/∂(γ, L, τ),
    the repeatability at q, and the frame's origin, λ and ζ errors about p_c."""
    x, y, theta = _joints(x, y, theta)
    jp = tool_tip_parameter_jacobian(x, y, theta, params).copy()
    g = params.gamma
    jp[..., 0, 0] -= frame.y * math.cos(g)  # ∂p_c/∂γ
    jp[..., 1, 0] -= -frame.y * math.sin(g)
    out = jp @ _cov(covariance, 3) @ np.swapaxes(jp, -1, -2)
    rep = repeatability or Repeatability(0.0, 0.0)
    if repeatability is not None:
        out = out + repeatability_covariance(x, y, theta, params, repeatability)
    # origin: the mean of the two probe images (scatter of each pose, centroid noise)
    probe = repeatability_covariance(
        [frame.x, frame.x], [frame.y, frame.y], [frame.theta0, frame.theta0 + math.pi], params, rep
    )
    noise = _finite_or_zero(frame.centroid_sigma_px) * frame.scale
    out = out + (probe.sum(axis=0) + 2 * noise**2 * np.eye(2)) / 4.0
    # λ and ζ: a scale and a rotation of the measured p − p_c
    d = np.asarray(tool_tip_position(x, y, theta, params), float).reshape(-1, 2)
    d = d - frame.centre(g)
    perp = np.stack([-d[:, 1], d[:, 0]], -1)
    rel = _finite_or_zero(frame.scale_sigma) / frame.scale
    out = out + rel**2 * np.einsum("ni,nj->nij", d, d)
    out = out + _finite_or_zero(frame.zeta_sigma) ** 2 * np.einsum("ni,nj->nij", perp, perp)
    return out


def combine_estimate(cal: Calibration, name: str, value: float, sigma: float) -> Calibration:
    """`cal` with parameter `name` combined with an independent estimate (value ± sigma):
    inverse-variance weights, x = w_a a + w_b b with w_a = σ_b²/(σ_a² + σ_b²); the variance
    becomes σ_a² σ_b²/(σ_a² + σ_b²) and its covariances with the others w_a times theirs.
    Returns `cal` unchanged when either σ is not finite and > 0 or `name` was not identified."""
    names = list(cal.parameter_names)
    if name not in names or not cal.covariance or not (math.isfinite(sigma) and sigma > 0):
        return cal
    i = names.index(name)
    cov = cal.covariance_matrix()
    var_a, var_b = float(cov[i, i]), sigma**2
    if not (math.isfinite(var_a) and var_a > 0 and math.isfinite(value)):
        return cal
    w_a = var_b / (var_a + var_b)
    combined = w_a * float(getattr(cal, name)) + (1.0 - w_a) * value
    cov[i, :] *= w_a
    cov[:, i] *= w_a
    cov[i, i] = var_a * var_b / (var_a + var_b)
    return cal.with_updates(
        **{name: combined},
        std_dev=tuple(float(math.sqrt(max(v, 0.0))) for v in np.diag(cov)),
        covariance=tuple(tuple(float(v) for v in row) for row in cov),
    )


def _scale_column(
    values6: np.ndarray, x: ArrayLike, y: ArrayLike, theta: ArrayLike, scale: float
) -> np.ndarray:
    """∂w/∂λ (N, 2): w − w0 = R p / λ, so ∂w/∂λ = −(w − w0)/λ."""
    w = classical_image_points(values6, x, y, theta, scale)
    return -(w - np.asarray(values6[4:6])) / scale


def image_point_covariance(
    x: ArrayLike,
    y: ArrayLike,
    theta: ArrayLike,
    params: KinematicParameters,
    camera: CameraParameters,
    covariance: np.ndarray,
    repeatability: Repeatability | None = None,
    drift_covariance_px2: np.ndarray | None = None,
) -> np.ndarray:
    """Predicted covariance (N, 2, 2) [px²] of the tool tip's image point at joints q.

    covariance: 6×6 of (γ, L, τ, ζ, u0, v0), or 7×7 with λ last
    (``classical_covariance_with_scale``).
    """
    x, y, theta = _joints(x, y, theta)
    values = np.array(
        [params.gamma, params.length, params.tau, camera.zeta, camera.u0, camera.v0], float
    )
    scale = float(camera.scale)
    jac = classical_jacobian(values, x, y, theta, scale)
    c = np.asarray(covariance, float)
    if c.shape == (7, 7):
        jac = np.concatenate([jac, _scale_column(values, x, y, theta, scale)[..., None]], -1)
    out = jac @ _cov(c, jac.shape[-1]) @ np.swapaxes(jac, -1, -2)
    if repeatability is not None:
        rot = image_rotation(float(camera.zeta))
        rq = repeatability_covariance(x, y, theta, params, repeatability)
        out = out + rot @ rq @ rot.T / scale**2
    if drift_covariance_px2 is not None:
        out = out + np.asarray(drift_covariance_px2, float)
    return out


def scale_sigma(scale: ScaleFactor) -> float:
    """σ of λ [m/px] from eq. 7's increments: the per-increment spread over √n."""
    n = scale.n_x + scale.n_y
    if n < 2 or not math.isfinite(scale.scale_std):
        return math.nan
    return float(scale.scale_std) / math.sqrt(n)


def classical_covariance_with_scale(
    values6: np.ndarray,
    covariance6: np.ndarray,
    x: ArrayLike,
    y: ArrayLike,
    theta: ArrayLike,
    scale: float,
    scale_sigma_m_per_px: float,
) -> np.ndarray:
    """7×7 covariance of (γ, L, τ, ζ, u0, v0, λ) adding λ's own uncertainty.

    The estimate minimises |w_c(θ; λ) − w_r|², so a λ error δλ moves it by
    g δλ, g = −(JᵀJ)⁻¹ Jᵀ ∂w_c/∂λ; the noise covariance (from the identification) and
    g σ_λ² gᵀ add (λ's error is independent of the centroids' noise).
    """
    x, y, theta = _joints(x, y, theta)
    values6 = np.asarray(values6, float)
    jac = classical_jacobian(values6, x, y, theta, scale).reshape(-1, 6)
    dl = _scale_column(values6, x, y, theta, scale).reshape(-1)
    norms = np.linalg.norm(jac, axis=0)
    g = -np.linalg.lstsq(jac / norms, dl, rcond=None)[0] / norms
    full = np.zeros((7, 7))
    full[:6, :6] = _cov(covariance6, 6) + np.outer(g, g) * scale_sigma_m_per_px**2
    full[:6, 6] = full[6, :6] = g * scale_sigma_m_per_px**2
    full[6, 6] = scale_sigma_m_per_px**2
    return full


def extended_image_covariance(
    model: ExtendedModel,
    x: ArrayLike,
    y: ArrayLike,
    theta: ArrayLike,
    repeatability: Repeatability | None = None,
    drift_covariance_px2: np.ndarray | None = None,
) -> np.ndarray:
    """Predicted covariance (N, 2, 2) [px²] of the image point of an extended model."""
    x, y, theta = _joints(x, y, theta)
    rep = None
    if repeatability is not None:
        rot = image_rotation(float(model.base[3]))
        rq = repeatability_covariance(x, y, theta, model.kinematics, repeatability)
        rep = rot @ rq @ rot.T / model.scale**2
    return _propagated(model, model.image_jacobian(x, y, theta), rep, drift_covariance_px2)


def _propagated(
    model: ExtendedModel, jac: np.ndarray, rep: np.ndarray | None, drift: np.ndarray | None
) -> np.ndarray:
    """J Σ Jᵀ of the extended model's covariance, plus the repeatability's and the drift's
    covariances when given (in that order)."""
    out = jac @ model.covariance_matrix() @ np.swapaxes(jac, -1, -2)
    if rep is not None:
        out = out + rep
    if drift is not None:
        out = out + np.asarray(drift, float)
    return out


def extended_tool_tip_covariance(
    model: ExtendedModel,
    x: ArrayLike,
    y: ArrayLike,
    theta: ArrayLike,
    repeatability: Repeatability | None = None,
    drift_covariance_m2: np.ndarray | None = None,
) -> np.ndarray:
    """Predicted covariance (N, 2, 2) [m²] of the robot-frame tip of an extended model."""
    x, y, theta = _joints(x, y, theta)
    rep = None
    if repeatability is not None:
        rep = repeatability_covariance(x, y, theta, model.kinematics, repeatability)
    return _propagated(model, model.tool_tip_jacobian(x, y, theta), rep, drift_covariance_m2)


#: fewest measurements ``centroid_noise_sigma`` accepts (one difference)
NOISE_FRAMES_MIN = 2


def centroid_noise_sigma(pixels: ArrayLike) -> float:
    """σ [px] of one centroid measurement per image axis from n ≥ 2 measurements at rest
    (n, 2): successive differences (von Neumann), σ² = Σ_k |w_k+1 − w_k|² / (4 (n − 1)),
    so that a slow drift of the image during them is not taken for noise. Its relative
    standard error, both axes pooled, is about √(3 / (8 n)): ±19 % at n = 10.
    """
    w = np.asarray(pixels, float).reshape(-1, 2)
    if len(w) < NOISE_FRAMES_MIN or not np.all(np.isfinite(w)):
        raise ValueError(
            f"centroid noise needs >= {NOISE_FRAMES_MIN} finite measurements, got {len(w)}"
        )
    d = np.diff(w, axis=0)
    return float(math.sqrt(float(np.sum(d**2)) / (4.0 * (len(w) - 1))))


#: the calibration ``extra`` key of its model error [px] per image axis (``model_error_px``)
MODEL_ERROR_KEY = "model_error_px"


def model_error_px(
    residual_rms_px: float,
    n: int,
    n_params: int,
    centroid_sigma_px: float,
    repeatability_px: float = 0.0,
) -> float:
    """σ [px] per image axis of a fitted image model's lack of fit: the residuals' per-axis
    variance, unbiased for the fit's p parameters (RMS² / 2 · 2N / (2N − p); residual_rms_px
    the radial RMS of N measurements), less the centroid's σ² and the repeatability's mean
    per-axis image variance; 0 when the noise explains the residuals. NaN when unknown."""
    dof = 2 * n - n_params
    values = (residual_rms_px, centroid_sigma_px, repeatability_px)
    if dof <= 0 or not all(math.isfinite(v) and v >= 0 for v in values):
        return math.nan
    var = residual_rms_px**2 / 2.0 * (2 * n) / dof
    return float(math.sqrt(max(0.0, var - centroid_sigma_px**2 - repeatability_px**2)))


def model_error_of(cal: Calibration) -> float:
    """A calibration's stored model error [px] per image axis (0 when it has none)."""
    value = cal.extra.get(MODEL_ERROR_KEY) if isinstance(cal.extra, dict) else None
    ok = isinstance(value, int | float) and not isinstance(value, bool)
    return float(value) if ok and math.isfinite(value) and value > 0 else 0.0


def radial_sigma(covariance: np.ndarray) -> np.ndarray:
    """sqrt(trace Σ): the RMS distance of a 2-D error with covariance Σ (..., 2, 2)."""
    c = np.asarray(covariance, float)
    return np.sqrt(c[..., 0, 0] + c[..., 1, 1])


# -- a stored calibration: position and covariance wherever a position is given -------------

_PLAIN6 = ("gamma", "length", "tau", "zeta", "u0", "v0")
_NAN22 = np.full((2, 2), math.nan)


def with_scale_uncertainty(
    cal: Calibration, x: ArrayLike, y: ArrayLike, theta: ArrayLike, scale_sigma_m_per_px: float
) -> Calibration:
    """A classical calibration whose σ and covariance include λ's own (λ appended last).

    ``classical_covariance_with_scale`` on the calibration's measurements; parameter_names
    become (γ, L, τ, ζ, u0, v0, λ). Unchanged when σ_λ is unknown or the calibration has no
    finite 6×6 covariance.
    """
    if cal.method != "classical" or tuple(cal.parameter_names) != _PLAIN6:
        return cal
    cov6 = cal.covariance_matrix()
    if not (math.isfinite(scale_sigma_m_per_px) and np.all(np.isfinite(cov6))):
        return cal
    values = np.array([getattr(cal, n) for n in _PLAIN6])
    full = classical_covariance_with_scale(
        values, cov6, x, y, theta, cal.scale, scale_sigma_m_per_px
    )
    full = 0.5 * (full + full.T)
    return cal.with_updates(
        parameter_names=_PLAIN6 + ("scale",),
        std_dev=tuple(float(math.sqrt(max(v, 0.0))) for v in np.diag(full)),
        covariance=tuple(tuple(float(v) for v in row) for row in full),
    )
