"""An extended error model beyond the paper's γ, L, τ (ζ, u0, v0), identified from classical data.

The plain model (eqs. 1 and 8) is w = (1/λ) R p(q; γ, L, τ) + w0. The extended model adds
named terms, each linear in its coefficients (SI; px for image terms):

robot-frame terms, a tool tip displacement Δp(q) [m] added to p (``ROBOT_TERMS``):

* ``rotary_1``: once-per-revolution error motion of the rotary axis (run-out, wobble ×
  tip height, the encoder error's tangential part) that does *not* rotate with the
  table, Δp = (c cos Θ + d sin Θ, d cos Θ − c sin Θ). The co-rotating part of the
  once-per-rev harmonic is a change of L and τ and is absorbed by them;
* ``rotary_2``: twice per revolution, Δp = (a cos 2Θ + b sin 2Θ, c cos 2Θ + d sin 2Θ).
  The rotary encoder's angular error δΘ(Θ) moves the tip tangentially by L δΘ: its
  harmonics k give tip harmonics k ± 1, so at order ≤ 2 it is part of these two terms
  (and of L, τ, w0), not separable from run-out at one L; at L = 87 µm it is ~9 nm;
* ``x_axis_2``, ``x_axis_3``, ``y_axis_2``, ``y_axis_3``: the linear guides' errors (pitch,
  roll through the Abbe offsets, straightness) as polynomials u^k of the normalised
  travel u = (X − x_ref) / h, in both tip coordinates (degrees 0 and 1 are w0, ζ, γ);
* ``axis_scale``: the axes' scale relative to λ (lead error, screw expansion, λ's own
  error): Δp = (s_x (X − x_ref), s_y (Y − y_ref)), dimensionless;

image terms, a displacement Δw [px] of the image point w_l = (1/λ) R p + w0 about the
image centre c, d = w_l − c, ρ = |d| / r_ref (``IMAGE_TERMS``):

* ``lens_k1``: radial distortion Δw = k1 ρ² d;
* ``scale_gradient``: scale non-uniformity Δw = d (g_u d_u + g_v d_v) / r_ref.

Identification (``select_model``, ``fit_extended``): jointly with the six plain parameters
(λ given), by Gauss–Newton from the plain estimate; the model is linear in the extended
coefficients. Model selection is forward selection by cross-validation on held-out
measurements: folds are groups of Θ values (held-out Θ, the hard case for the rotary
terms) when the data hold at least 4 distinct Θ, else random folds; a candidate enters
when it lowers the held-out mean squared error in the folds by at least ``Z_MIN``
standard errors of the per-fold improvement *and* lowers the BIC on all data; when no
single term does, every pair of the remaining terms is tried the same way (terms that
act together, such as the rotary harmonics over a dozen Θ values, can each fail alone).
Each term's report says kept or dropped with those numbers. The selection uses the model
linearised at the plain estimate (exact in the coefficients); the final fit iterates to
convergence.

What data identify what: classical data (image positions over an X-Y area at several Θ)
identify every term, the rotary ones only with enough distinct Θ (the paper's 5 squares
give exactly as many Θ-offsets as ``rotary_1`` + ``rotary_2`` + L, τ, w0 have
unknowns: no redundancy, CV drops them; ``classical_extended_trajectory`` uses 12).
Self-calibration data (one fixed image point, Θ on a circle) see the rotary terms
(the tip must stay put, so every harmonic except the co-rotating once-per-rev one is
visible) but no image term (one image point) and the axis terms only over the 2L circle.

``ResidualLUT`` is the alternative for what no smooth term captures: the held-out
residuals binned on a grid in image space (or joint X, Y), bilinearly interpolated,
kept only when it lowers the held-out error.

The result is data (``ExtendedModel``): named terms with values and σ, the base
parameters of the joint fit, the covariance, a model version; ``to_dict`` / ``from_dict``
for the calibration YAML (``calibration_store``). No ROS import.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.interpolate import RegularGridInterpolator

from xyt_core.kinematics import (
    CameraParameters,
    KinematicParameters,
    image_to_robot,
    joints_for_tool_tip,
    robot_to_image,
    tool_tip_parameter_jacobian,
    tool_tip_position,
)

__all__ = [
    "BASE_NAMES",
    "DEFAULT_TERMS",
    "EXTENDED_SQUARES",
    "IMAGE_TERMS",
    "MIN_EXTENDED_THETAS",
    "MODEL_VERSION",
    "ROBOT_TERMS",
    "TERM_COEFFICIENTS",
    "ClassicalData",
    "ExtendedModel",
    "ExtendedModelError",
    "IdentifiabilityError",
    "ModelReference",
    "ResidualLUT",
    "TermReport",
    "classical_extended_trajectory",
    "distinct_thetas",
    "fit_extended",
    "select_for_classical",
    "select_model",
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
    cu: float = 511.5
    cv: float = 383.5
    r_ref_px: float = math.hypot(1024, 768) / 2.0

    def __post_init__(self) -> None:
        for name in ("x_ref", "y_ref", "half_range_m", "cu", "cv", "r_ref_px"):
            value = getattr(self, name)
            if not isinstance(value, int | float) or not math.isfinite(value):
                raise ExtendedModelError(f"reference.{name} must be a finite number")
        if not (self.half_range_m > 0 and self.r_ref_px > 0):
            raise ExtendedModelError("reference.half_range_m and r_ref_px must be > 0")

    @staticmethod
    def from_joints(
        x: np.ndarray, y: np.ndarray, image_size: tuple[int, int] = (1024, 768)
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


@dataclass(frozen=True)
class ClassicalData:
    """Classical measurements: joints x, y [m], theta [rad]; centroids u, v [px]; λ [m/px]."""

    x: np.ndarray
    y: np.ndarray
    theta: np.ndarray
    u: np.ndarray
    v: np.ndarray
    scale: float

    def __post_init__(self) -> None:
        arrays = [np.asarray(getattr(self, k), float) for k in ("x", "y", "theta", "u", "v")]
        n = arrays[0].size
        for k, a in zip(("x", "y", "theta", "u", "v"), arrays, strict=True):
            if a.ndim != 1 or a.size != n:
                raise ExtendedModelError(f"{k} must be a 1-D array of {n} measurements")
            if not np.all(np.isfinite(a)):
                raise ExtendedModelError(f"{k} holds non-finite values")
            object.__setattr__(self, k, a)
        if not (math.isfinite(self.scale) and self.scale > 0):
            raise ExtendedModelError(f"scale (lambda) must be > 0 m/px, got {self.scale}")

    def __len__(self) -> int:
        return int(self.x.size)

    @property
    def measured(self) -> np.ndarray:
        return np.stack([self.u, self.v], axis=-1)

    def subset(self, idx: np.ndarray) -> ClassicalData:
        return ClassicalData(
            self.x[idx], self.y[idx], self.theta[idx], self.u[idx], self.v[idx], self.scale
        )


def _jacobian(
    base: np.ndarray,
    terms: tuple[str, ...],
    coef: np.ndarray,
    data: ClassicalData,
    ref: ModelReference,
) -> np.ndarray:
    """d w / d(base, coefficients), (2N, 6 + k): base columns by central differences."""
    n = len(data)
    cmap = _split(terms, coef)
    cols = np.empty((n, 2, 6 + _n_coef(terms)))
    for j in range(6):
        h = _BASE_TYPICAL[j] * 1e-4
        bp, bm = base.copy(), base.copy()
        bp[j] += h
        bm[j] -= h
        wp = _model_points(bp, cmap, data.scale, ref, data.x, data.y, data.theta)[1]
        wm = _model_points(bm, cmap, data.scale, ref, data.x, data.y, data.theta)[1]
        cols[:, :, j] = (wp - wm) / (2 * h)
    g, length, tau, zeta, u0, v0 = base
    p = tool_tip_position(data.x, data.y, data.theta, KinematicParameters(g, length, tau))
    cam = CameraParameters(data.scale, zeta, u0, v0)
    w_lin = robot_to_image(p, cam)
    c, s = math.cos(zeta), math.sin(zeta)
    rot = np.array([[-c, -s], [-s, c]]) / data.scale
    k = 6
    for t in terms:
        if t in ROBOT_TERMS:
            b = np.einsum("ij,njk->nik", rot, robot_basis(t, data.x, data.y, data.theta, ref))
        else:
            b = image_basis(t, w_lin, ref)
        cols[:, :, k : k + b.shape[-1]] = b
        k += b.shape[-1]
    return cols.reshape(2 * n, -1)


def _param_names(terms: Sequence[str]) -> list[str]:
    return list(BASE_NAMES) + [f"{t}.{c}" for t in terms for c in TERM_COEFFICIENTS[t]]


def _null_space_check(jac: np.ndarray, names: Sequence[str], n_rows: int) -> float:
    """Raise IdentifiabilityError when the columns are (numerically) dependent; return cond."""
    p = jac.shape[1]
    if n_rows <= p:
        raise IdentifiabilityError(
            f"not identifiable: {p} unknowns ({', '.join(_term_names(names))}) but only "
            f"{n_rows} equations ({n_rows // 2} measurements x 2); drop terms or measure more"
        )
    norms = np.linalg.norm(jac, axis=0)
    if np.any(norms == 0):
        bad = [names[i] for i in np.flatnonzero(norms == 0)]
        raise IdentifiabilityError(
            f"not identifiable: the data do not excite {', '.join(_term_names(bad))}"
        )
    _, s, vt = np.linalg.svd(jac / norms, full_matrices=False)
    if s[-1] < RANK_TOL * s[0]:
        involved = [names[i] for i in np.flatnonzero(np.abs(vt[-1]) > 0.1)]
        raise IdentifiabilityError(
            "not identifiable: the data cannot separate "
            + " and ".join(_term_names(involved))
            + f" (condition number {s[0] / max(s[-1], 1e-300):.2g}); drop one or vary the poses"
        )
    return float(s[0] / s[-1])


def _term_names(names: Sequence[str]) -> list[str]:
    return list(dict.fromkeys(n.split(".")[0] for n in names))


@dataclass
class _Fit:
    base: np.ndarray
    coef: np.ndarray
    covariance: np.ndarray
    residuals: np.ndarray  # (N, 2) measured − model [px]
    sigma2: float
    condition_number: float


def _gauss_newton(
    data: ClassicalData,
    terms: tuple[str, ...],
    base0: np.ndarray,
    ref: ModelReference,
    iterations: int = 8,
) -> _Fit:
    names = _param_names(terms)
    base, coef = np.asarray(base0, float).copy(), np.zeros(_n_coef(terms))
    measured = data.measured
    cond = math.nan
    for it in range(iterations):
        w = _model_points(base, _split(terms, coef), data.scale, ref, data.x, data.y, data.theta)[1]
        r = (measured - w).ravel()
        jac = _jacobian(base, terms, coef, data, ref)
        if it == 0:
            cond = _null_space_check(jac, names, jac.shape[0])
        norms = np.linalg.norm(jac, axis=0)
        step = np.linalg.lstsq(jac / norms, r, rcond=None)[0] / norms
        base = base + step[:6]
        coef = coef + step[6:]
        if np.all(np.abs(step[:6]) < 1e-9 * _BASE_TYPICAL) and it > 0:
            break
    w = _model_points(base, _split(terms, coef), data.scale, ref, data.x, data.y, data.theta)[1]
    res = measured - w
    jac = _jacobian(base, terms, coef, data, ref)
    dof = jac.shape[0] - jac.shape[1]
    sigma2 = float((res * res).sum()) / dof
    norms = np.linalg.norm(jac, axis=0)
    js = jac / norms
    cov = np.linalg.inv(js.T @ js) / np.outer(norms, norms) * sigma2
    return _Fit(base, coef, cov, res, sigma2, cond)


def fit_extended(
    data: ClassicalData,
    terms: Sequence[str],
    base0: Sequence[float],
    reference: ModelReference | None = None,
) -> ExtendedModel:
    """Fit the plain parameters (γ, L, τ, ζ, u0, v0) jointly with the given terms (no selection).

    base0: the plain estimate to start from (identification.identify_classical values).
    Raises IdentifiabilityError when the data cannot determine the terms.
    """
    terms = _check_terms(terms)
    ref = reference or ModelReference.from_joints(data.x, data.y)
    fit = _gauss_newton(data, terms, np.asarray(base0, float), ref)
    reports = tuple(TermReport(t, True, "requested", math.nan, math.nan, math.nan) for t in terms)
    return _model(data, terms, fit, ref, reports, {})


@dataclass(frozen=True)
class TermReport:
    """Model selection verdict for one term: kept or dropped, why, with the numbers.

    cv_rms_px: held-out RMS error [px] with the term (added to the terms kept before it);
    cv_rms_without_px: without it; z: per-fold improvement of the held-out MSE over its
    standard error; reason: the sentence for the report.
    """

    name: str
    kept: bool
    reason: str
    cv_rms_px: float
    cv_rms_without_px: float
    z: float
    delta_bic: float = math.nan


def distinct_thetas(theta: np.ndarray) -> int:
    """How many distinct Θ values (to 1 µrad) a dataset holds."""
    return int(np.unique(np.round(np.mod(np.asarray(theta, float), 2 * math.pi), 6)).size)


def select_for_classical(
    x: np.ndarray,
    y: np.ndarray,
    theta: np.ndarray,
    u: np.ndarray,
    v: np.ndarray,
    scale: float,
    base: Sequence[float],
) -> tuple[ExtendedModel | None, str]:
    """`select_model` on a classical dataset (x, y [m], theta [rad], u, v [px], λ [m/px])
    about its plain parameters `base` (BASE_NAMES), or (None, why not) when the data cannot
    support one: fewer than MIN_EXTENDED_THETAS distinct Θ, or select_model's refusal.
    The one home of this guard for the calibration node and the ``identify`` CLI."""
    n_theta = distinct_thetas(np.asarray(theta, float))
    if n_theta < MIN_EXTENDED_THETAS:
        # The paper's squares: as many Θ offsets as the rotary harmonics, L, τ and w0 have
        # unknowns; a term fit there takes up the rotary errors and misplaces other points.
        return None, (
            f"not identified: {n_theta} distinct Theta values cannot separate the rotary "
            f"harmonics from L, tau, w0 and the other terms (needs >= {MIN_EXTENDED_THETAS}: "
            f"ClassicalCalibrate squares, default {EXTENDED_SQUARES} with error_model extended)"
        )
    try:
        data = ClassicalData(*(np.asarray(a, float) for a in (x, y, theta, u, v)), scale)
        return select_model(data, list(base)), ""
    except ExtendedModelError as exc:  # e.g. too few measurements: the plain model stays
        return None, f"not identified: {exc}"


def _folds(data: ClassicalData, k: int, seed: int) -> tuple[np.ndarray, str]:
    theta = np.round(np.mod(data.theta, 2 * math.pi), 6)
    values, inverse = np.unique(theta, return_inverse=True)
    if values.size >= 4:
        k = min(k, values.size)
        return inverse % k, f"{k} folds by Theta value ({values.size} values)"
    rng = np.random.default_rng(seed)
    return rng.permutation(len(data)) % k, f"{k} random folds"


def _linear_cv(
    jac: np.ndarray, r0: np.ndarray, cols: np.ndarray, fold_rows: np.ndarray, k: int
) -> np.ndarray:
    """Held-out MSE per fold [px²] of the linearised fit using the given columns."""
    out = np.empty(k)
    a = jac[:, cols]
    norms = np.linalg.norm(a, axis=0)
    a = a / norms
    for f in range(k):
        test = fold_rows == f
        step = np.linalg.lstsq(a[~test], r0[~test], rcond=None)[0]
        e = r0[test] - a[test] @ step
        out[f] = float(e @ e) / max(test.sum(), 1) * 2.0
    return out


def select_model(
    data: ClassicalData,
    base0: Sequence[float],
    candidates: Sequence[str] = DEFAULT_TERMS,
    *,
    folds: int = 12,
    seed: int = 0,
    z_min: float = Z_MIN,
    lut: str | None = "image",
    reference: ModelReference | None = None,
    pairs: bool = True,
) -> ExtendedModel:
    """Forward selection of the extended terms by held-out cross-validation (module docstring).

    base0: the plain estimate (γ, L, τ, ζ, u0, v0). lut: "image", "joint" or None, the
    residual look-up table tried after the terms (kept when it lowers the held-out error).
    pairs: try pairs of terms when no single term passes (False: the greedy step alone).
    """
    candidates = _check_terms(candidates)
    ref = reference or ModelReference.from_joints(data.x, data.y)
    base0 = np.asarray(base0, float)
    group, fold_text = _folds(data, folds, seed)
    k = int(group.max()) + 1
    fold_rows = np.repeat(group, 2)
    w0 = _model_points(base0, {}, data.scale, ref, data.x, data.y, data.theta)[1]
    r0 = (data.measured - w0).ravel()
    jac = _jacobian(base0, candidates, np.zeros(_n_coef(candidates)), data, ref)
    n_rows = jac.shape[0]
    col_of: dict[str, np.ndarray] = {}
    j = 6
    for t in candidates:
        n = len(TERM_COEFFICIENTS[t])
        col_of[t] = np.arange(j, j + n)
        j += n

    def rss(cols: np.ndarray) -> float:
        a = jac[:, cols]
        step = np.linalg.lstsq(a / np.linalg.norm(a, axis=0), r0, rcond=None)[0]
        e = r0 - (a / np.linalg.norm(a, axis=0)) @ step
        return float(e @ e)

    def bic(cols: np.ndarray) -> float:
        return n_rows * math.log(rss(cols) / n_rows) + cols.size * math.log(n_rows)

    selected: list[str] = []
    cols = np.arange(6)
    current = _linear_cv(jac, r0, cols, fold_rows, k)
    plain_cv = math.sqrt(current.mean())
    reports: dict[str, TermReport] = {}
    remaining = list(candidates)

    def trial(names: tuple[str, ...]) -> tuple[float, tuple[str, ...], np.ndarray, float, float]:
        """(held-out MSE, names, per-fold MSE, z, ΔBIC) of adding `names` to the kept terms."""
        trial_cols = np.concatenate([cols, *(col_of[t] for t in names)])
        _null_space_check(jac[:, trial_cols], _param_names(selected + list(names)), n_rows)
        mse = _linear_cv(jac, r0, trial_cols, fold_rows, k)
        d = current - mse
        se = float(d.std(ddof=1)) / math.sqrt(k) if k > 1 else math.inf
        z = float(d.mean()) / se if se > 0 else (math.inf if d.mean() > 0 else 0.0)
        return float(mse.mean()), names, mse, z, bic(trial_cols) - bic(cols)

    def passes(a: tuple[float, tuple[str, ...], np.ndarray, float, float]) -> bool:
        return a[3] >= z_min and a[4] < 0

    while remaining:
        trials = []
        unusable: list[str] = []
        for t in remaining:
            try:
                trials.append(trial((t,)))
            except IdentifiabilityError as exc:
                reports[t] = TermReport(
                    t, False, f"dropped: {exc}", math.nan, math.sqrt(current.mean()), math.nan
                )
                unusable.append(t)
        remaining = [t for t in remaining if t not in unusable]
        if not trials:
            break
        trials.sort(key=lambda a: a[0])
        passing = [a for a in trials if passes(a)]
        if not passing and pairs:
            # Look one step further: two terms that act together (the rotary harmonics,
            # whose Θ-offsets alias each other over a few Θ values) can each fail alone.
            pair_trials = []
            for i, a in enumerate(remaining):
                for b in remaining[i + 1 :]:
                    try:
                        pair_trials.append(trial((a, b)))
                    except IdentifiabilityError:
                        continue
            passing = sorted((a for a in pair_trials if passes(a)), key=lambda a: a[0])
        if passing:
            best_mse, best, best_fold, best_z, best_dbic = passing[0]
            together = f" (as the pair {' + '.join(best)}: neither passed alone)"
            for name in best:
                selected.append(name)
                reports[name] = TermReport(
                    name,
                    True,
                    f"kept: held-out RMS {math.sqrt(current.mean()):.4g} -> "
                    f"{math.sqrt(best_mse):.4g} px (z = {best_z:.3g} >= {z_min:g}), "
                    f"delta BIC {best_dbic:.4g}" + (together if len(best) > 1 else ""),
                    math.sqrt(best_mse),
                    math.sqrt(current.mean()),
                    best_z,
                    best_dbic,
                )
                remaining.remove(name)
            cols = np.concatenate([cols, *(col_of[t] for t in best)])
            current = best_fold
            continue
        for mse_mean, (t,), _mse, z, dbic in trials:
            why = []
            if z < z_min:
                why.append(f"held-out gain z = {z:.3g} < {z_min:g}")
            if not dbic < 0:
                why.append(f"delta BIC {dbic:.4g} >= 0")
            if not why:
                why.append("another term was better")
            reports[t] = TermReport(
                t,
                False,
                f"dropped: held-out RMS {math.sqrt(current.mean()):.4g} -> "
                f"{math.sqrt(mse_mean):.4g} px; " + ", ".join(why),
                math.sqrt(mse_mean),
                math.sqrt(current.mean()),
                z,
                dbic,
            )
        break
    fit = _gauss_newton(data, tuple(t for t in candidates if t in selected), base0, ref)
    terms = tuple(t for t in candidates if t in selected)
    selection = {
        "folds": fold_text,
        "z_min": z_min,
        "cv_rms_plain_px": plain_cv,
        "cv_rms_px": math.sqrt(current.mean()),
        "n_measurements": len(data),
    }
    model = _model(data, terms, fit, ref, tuple(reports[t] for t in candidates), selection)
    if lut is not None:
        model = _try_lut(model, data, group, k, lut)
    return model


def _model(
    data: ClassicalData,
    terms: tuple[str, ...],
    fit: _Fit,
    ref: ModelReference,
    reports: tuple[TermReport, ...],
    selection: dict[str, Any],
) -> ExtendedModel:
    std = np.sqrt(np.diag(fit.covariance))
    return ExtendedModel(
        base=tuple(float(v) for v in fit.base),
        scale=float(data.scale),
        reference=ref,
        terms=terms,
        coefficients=tuple(float(v) for v in fit.coef),
        covariance=tuple(tuple(float(v) for v in row) for row in fit.covariance),
        std_dev=tuple(float(v) for v in std),
        residual_rms_px=math.sqrt(float((fit.residuals**2).sum()) / len(data)),
        reports=reports,
        selection=selection,
    )


# --- residual look-up table -------------------------------------------------------------


@dataclass(frozen=True)
class ResidualLUT:
    """Mean residual (measured − model) [px] on a regular grid, bilinearly interpolated.

    space: "image" (axes u, v [px] of the model's image point) or "joint" (X, Y [m]);
    edges: the grid's node coordinates per axis; values: (n0, n1, 2). Outside the grid
    the nearest node's value is used.
    """

    space: str
    axis0: tuple[float, ...]
    axis1: tuple[float, ...]
    values: tuple[tuple[tuple[float, float], ...], ...]
    cv_rms_px: float = math.nan
    cv_rms_without_px: float = math.nan

    def __call__(self, a0: np.ndarray, a1: np.ndarray) -> np.ndarray:
        g0, g1 = np.asarray(self.axis0), np.asarray(self.axis1)
        vals = np.asarray(self.values, float)
        pts = np.stack(
            [np.clip(np.asarray(a0, float), g0[0], g0[-1]), np.clip(a1, g1[0], g1[-1])], -1
        )
        return np.stack(
            [RegularGridInterpolator((g0, g1), vals[..., i])(pts) for i in range(2)], -1
        )

    @staticmethod
    def build(
        space: str, a0: np.ndarray, a1: np.ndarray, residuals: np.ndarray, nodes: int = 6
    ) -> ResidualLUT:
        """Bin residuals (N, 2) on a nodes × nodes grid over the data; empty nodes: 0."""
        a0, a1 = np.asarray(a0, float), np.asarray(a1, float)
        g0 = np.linspace(a0.min(), a0.max() + 1e-12, nodes)
        g1 = np.linspace(a1.min(), a1.max() + 1e-12, nodes)
        i0 = np.clip(np.rint((a0 - g0[0]) / (g0[1] - g0[0])).astype(int), 0, nodes - 1)
        i1 = np.clip(np.rint((a1 - g1[0]) / (g1[1] - g1[0])).astype(int), 0, nodes - 1)
        total = np.zeros((nodes, nodes, 2))
        count = np.zeros((nodes, nodes))
        np.add.at(total, (i0, i1), residuals)
        np.add.at(count, (i0, i1), 1.0)
        mean = total / np.maximum(count, 1.0)[..., None]
        return ResidualLUT(
            space,
            tuple(map(float, g0)),
            tuple(map(float, g1)),
            tuple(tuple(tuple(map(float, c)) for c in row) for row in mean),
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "space": self.space,
            "axis0": list(self.axis0),
            "axis1": list(self.axis1),
            "values_px": [[list(c) for c in row] for row in self.values],
            "cv_rms_px": _num(self.cv_rms_px),
            "cv_rms_without_px": _num(self.cv_rms_without_px),
        }

    @staticmethod
    def from_dict(doc: Any) -> ResidualLUT:
        if not isinstance(doc, Mapping) or doc.get("space") not in ("image", "joint"):
            raise ExtendedModelError("lut: a mapping with space 'image' or 'joint' is needed")
        try:
            a0 = tuple(float(v) for v in doc["axis0"])
            a1 = tuple(float(v) for v in doc["axis1"])
            vals = np.asarray(doc["values_px"], float)
        except (KeyError, TypeError, ValueError):
            raise ExtendedModelError("lut: axis0, axis1 and values_px must be numbers") from None
        if (
            vals.shape != (len(a0), len(a1), 2)
            or len(a0) < 2
            or len(a1) < 2
            or not np.all(np.isfinite(vals))
            or not (np.all(np.diff(a0) > 0) and np.all(np.diff(a1) > 0))
        ):
            raise ExtendedModelError(
                "lut: values_px must be finite, axis0 x axis1 x 2, axes rising"
            )
        return ResidualLUT(
            str(doc["space"]),
            a0,
            a1,
            tuple(tuple(tuple(map(float, c)) for c in row) for row in vals),
            _opt(doc.get("cv_rms_px")),
            _opt(doc.get("cv_rms_without_px")),
        )


def _lut_axes(model: ExtendedModel, space: str, data: ClassicalData) -> tuple[np.ndarray, ...]:
    if space == "image":
        w = model.image_point(data.x, data.y, data.theta, use_lut=False)
        return w[:, 0], w[:, 1]
    if space == "joint":
        return data.x, data.y
    raise ExtendedModelError(f"lut space must be 'image' or 'joint', got {space!r}")


def _try_lut(
    model: ExtendedModel, data: ClassicalData, group: np.ndarray, k: int, space: str
) -> ExtendedModel:
    res = data.measured - model.image_point(data.x, data.y, data.theta, use_lut=False)
    a0, a1 = _lut_axes(model, space, data)
    with_lut, without = 0.0, 0.0
    for f in range(k):
        test = group == f
        lut = ResidualLUT.build(space, a0[~test], a1[~test], res[~test])
        e = res[test] - lut(a0[test], a1[test])
        with_lut += float((e * e).sum())
        without += float((res[test] ** 2).sum())
    cv_with = math.sqrt(with_lut / len(data))
    cv_without = math.sqrt(without / len(data))
    selection = dict(model.selection)
    selection["lut"] = {
        "space": space,
        "cv_rms_px": cv_with,
        "cv_rms_without_px": cv_without,
        "kept": cv_with < 0.95 * cv_without,
    }
    lut = None
    if cv_with < 0.95 * cv_without:
        full = ResidualLUT.build(space, a0, a1, res)
        lut = ResidualLUT(full.space, full.axis0, full.axis1, full.values, cv_with, cv_without)
    return ExtendedModel(**{**model.__dict__, "lut": lut, "selection": selection})


# --- the model as data ---------------------------------------------------------------------


@dataclass(frozen=True)
class ExtendedModel:
    """An identified extended model (module docstring): data, serialisable.

    base: (γ, L, τ, ζ, u0, v0) of the joint fit (SI, px); scale: λ [m/px] it was fit
    with; terms: kept term names; coefficients: their values in TERM_COEFFICIENTS order;
    covariance / std_dev: of (base, coefficients); reports: per candidate term.
    """

    base: tuple[float, ...]
    scale: float
    reference: ModelReference
    terms: tuple[str, ...]
    coefficients: tuple[float, ...]
    covariance: tuple[tuple[float, ...], ...]
    std_dev: tuple[float, ...]
    residual_rms_px: float = math.nan
    reports: tuple[TermReport, ...] = ()
    selection: dict[str, Any] = field(default_factory=dict)
    lut: ResidualLUT | None = None
    version: str = MODEL_VERSION

    def __post_init__(self) -> None:
        if self.version != MODEL_VERSION:
            raise ExtendedModelError(f"version must be {MODEL_VERSION!r}, got {self.version!r}")
        _check_terms(self.terms)
        p = 6 + _n_coef(self.terms)
        if len(self.base) != 6 or len(self.coefficients) != p - 6:
            raise ExtendedModelError(
                f"base needs 6 values and coefficients {p - 6} for terms {list(self.terms)}"
            )
        cov = np.asarray(self.covariance, float)
        if cov.shape != (p, p) or len(self.std_dev) != p:
            raise ExtendedModelError(f"covariance must be {p} x {p} and std_dev {p} values")
        values = np.concatenate([self.base, self.coefficients, cov.ravel(), self.std_dev])
        if not np.all(np.isfinite(values)):
            raise ExtendedModelError("base, coefficients, covariance and std_dev must be finite")
        if not (math.isfinite(self.scale) and self.scale > 0):
            raise ExtendedModelError("scale must be > 0 m/px")

    # -- views ------------------------------------------------------------------------------

    @property
    def names(self) -> list[str]:
        """Parameter names of covariance/std_dev: base names then 'term.coefficient'."""
        return _param_names(self.terms)

    def term(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """(values, σ) of one kept term's coefficients."""
        if name not in self.terms:
            raise KeyError(f"term {name!r} was not kept (kept: {list(self.terms)})")
        k = 6 + _n_coef(self.terms[: self.terms.index(name)])
        n = len(TERM_COEFFICIENTS[name])
        return (
            np.asarray(self.coefficients[k - 6 : k - 6 + n]),
            np.asarray(self.std_dev[k : k + n]),
        )

    @property
    def kinematics(self) -> KinematicParameters:
        return KinematicParameters(*self.base[:3])

    @property
    def camera(self) -> CameraParameters:
        return CameraParameters(self.scale, *self.base[3:])

    def with_base(self, **changes: float) -> ExtendedModel:
        """A copy with some base parameters changed (a re-anchor: length, tau, u0, v0)."""
        base = dict(zip(BASE_NAMES, self.base, strict=True))
        for k, v in changes.items():
            if k not in base:
                raise ExtendedModelError(f"unknown base parameter {k!r}")
            base[k] = float(v)
        return ExtendedModel(**{**self.__dict__, "base": tuple(base[n] for n in BASE_NAMES)})

    # -- forward and inverse kinematics --------------------------------------------------------

    def _coef(self) -> dict[str, np.ndarray]:
        return _split(self.terms, np.asarray(self.coefficients))

    def tool_tip(self, x: Any, y: Any, theta: Any) -> np.ndarray:
        """Corrected forward kinematics: tool tip (..., 2) [m] in the robot frame."""
        x, y, theta = np.broadcast_arrays(
            *(np.atleast_1d(np.asarray(a, float)) for a in (x, y, theta))
        )
        p, _ = _model_points(
            np.asarray(self.base), self._coef(), self.scale, self.reference, x, y, theta
        )
        return p

    def image_point(self, x: Any, y: Any, theta: Any, use_lut: bool = True) -> np.ndarray:
        """Corrected forward kinematics to the image (eq. 8 + image terms + LUT), (N, 2) px."""
        x, y, theta = np.broadcast_arrays(
            *(np.atleast_1d(np.asarray(a, float)) for a in (x, y, theta))
        )
        _, w = _model_points(
            np.asarray(self.base), self._coef(), self.scale, self.reference, x, y, theta
        )
        if use_lut and self.lut is not None:
            a0, a1 = (w[:, 0], w[:, 1]) if self.lut.space == "image" else (x, y)
            w = w + self.lut(a0, a1)
        return w

    def joints_for_tool_tip(
        self, p: Any, theta: Any, tol_m: float = 1e-12, iterations: int = 20
    ) -> tuple[np.ndarray, np.ndarray]:
        """Inverse kinematics through the robot-frame terms: (X, Y) with tool_tip = p (Newton)."""
        p = np.atleast_2d(np.asarray(p, float))
        theta = np.broadcast_to(np.asarray(theta, float), p.shape[:1])
        kin = self.kinematics
        x, y = (np.atleast_1d(a) for a in joints_for_tool_tip(p, theta, kin))
        g = float(kin.gamma)
        inv = np.linalg.inv(np.array([[1.0, math.sin(g)], [0.0, math.cos(g)]]))
        for _ in range(iterations):
            e = p - self.tool_tip(x, y, theta)
            step = e @ inv.T
            x, y = x + step[:, 0], y + step[:, 1]
            if np.max(np.abs(e)) < tol_m:
                break
        return x, y

    def joints_for_image_point(
        self, w: Any, theta: Any, tol_px: float = 1e-9, iterations: int = 20
    ) -> tuple[np.ndarray, np.ndarray]:
        """Inverse kinematics to an image point (image terms and LUT inverted iteratively)."""
        w = np.atleast_2d(np.asarray(w, float))
        theta = np.broadcast_to(np.asarray(theta, float), w.shape[:1])
        target = image_to_robot(w, self.camera)
        x, y = self.joints_for_tool_tip(target, theta)
        for _ in range(iterations):
            e = w - self.image_point(x, y, theta)
            if np.max(np.abs(e)) < tol_px:
                break
            target = target + image_to_robot(e, CameraParameters(self.scale, self.base[3], 0, 0))
            x, y = self.joints_for_tool_tip(target, theta)
        return x, y

    # -- predicted uncertainty ----------------------------------------------------------------

    def image_jacobian(self, x: Any, y: Any, theta: Any) -> np.ndarray:
        """d w / d(base, coefficients) at joints, (N, 2, p)."""
        x, y, theta = np.broadcast_arrays(
            *(np.atleast_1d(np.asarray(a, float)) for a in (x, y, theta))
        )
        data = ClassicalData(x, y, theta, np.zeros_like(x), np.zeros_like(x), self.scale)
        jac = _jacobian(
            np.asarray(self.base), self.terms, np.asarray(self.coefficients), data, self.reference
        )
        return jac.reshape(x.size, 2, -1)

    def tool_tip_jacobian(self, x: Any, y: Any, theta: Any) -> np.ndarray:
        """d p / d(base, coefficients) at joints, (N, 2, p) [m per unit]; image columns 0."""
        x, y, theta = np.broadcast_arrays(
            *(np.atleast_1d(np.asarray(a, float)) for a in (x, y, theta))
        )
        jac = np.zeros((x.size, 2, 6 + _n_coef(self.terms)))
        jac[:, :, :3] = tool_tip_parameter_jacobian(x, y, theta, self.kinematics)
        k = 6
        for t in self.terms:
            n = len(TERM_COEFFICIENTS[t])
            if t in ROBOT_TERMS:
                jac[:, :, k : k + n] = robot_basis(t, x, y, theta, self.reference)
            k += n
        return jac

    def covariance_matrix(self) -> np.ndarray:
        return np.asarray(self.covariance, float)

    # -- plain data ---------------------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        """The YAML section (SI units; px for image quantities)."""
        std = dict(zip(self.names, self.std_dev, strict=True))
        coef = self._coef()
        terms = {}
        for t in self.terms:
            terms[t] = {
                "unit": TERM_UNITS[t],
                "values": {c: float(v) for c, v in zip(TERM_COEFFICIENTS[t], coef[t], strict=True)},
                "std_dev": {c: float(std[f"{t}.{c}"]) for c in TERM_COEFFICIENTS[t]},
            }
        return {
            "version": self.version,
            "base": dict(zip(BASE_NAMES, self.base, strict=True)),
            "scale_m_per_px": self.scale,
            "reference": dict(self.reference.__dict__),
            "terms": terms,
            "parameter_names": self.names,
            "covariance": [list(row) for row in self.covariance],
            "residual_rms_px": _num(self.residual_rms_px),
            "selection": _plain(self.selection),
            "reports": [
                {
                    "name": r.name,
                    "kept": r.kept,
                    "reason": r.reason,
                    "cv_rms_px": _num(r.cv_rms_px),
                    "cv_rms_without_px": _num(r.cv_rms_without_px),
                    "z": _num(r.z),
                    "delta_bic": _num(r.delta_bic),
                }
                for r in self.reports
            ],
            "lut": self.lut.to_dict() if self.lut is not None else None,
        }

    @staticmethod
    def from_dict(doc: Any) -> ExtendedModel:
        """Parse the YAML section; ExtendedModelError names what is wrong."""
        if not isinstance(doc, Mapping):
            raise ExtendedModelError("extended_model must be a mapping")
        version = doc.get("version")
        if version != MODEL_VERSION:
            raise ExtendedModelError(f"extended_model.version must be {MODEL_VERSION!r}")
        try:
            base = tuple(float(doc["base"][n]) for n in BASE_NAMES)
            scale = float(doc["scale_m_per_px"])
            ref = ModelReference(**{k: float(v) for k, v in dict(doc["reference"]).items()})
            terms_doc = doc.get("terms") or {}
            terms = _check_terms(list(terms_doc))
            coef = [float(terms_doc[t]["values"][c]) for t in terms for c in TERM_COEFFICIENTS[t]]
            names = _param_names(terms)
            if list(doc.get("parameter_names", [])) != names:
                raise ExtendedModelError("extended_model.parameter_names do not match the terms")
            cov = tuple(tuple(float(v) for v in row) for row in doc["covariance"])
            reports = tuple(
                TermReport(
                    str(r["name"]),
                    bool(r["kept"]),
                    str(r["reason"]),
                    _opt(r.get("cv_rms_px")),
                    _opt(r.get("cv_rms_without_px")),
                    _opt(r.get("z")),
                    _opt(r.get("delta_bic")),
                )
                for r in doc.get("reports") or []
            )
        except ExtendedModelError:
            raise
        except (KeyError, TypeError, ValueError) as exc:
            raise ExtendedModelError(
                f"extended_model is malformed ({type(exc).__name__}: {exc})"[:200]
            ) from None
        c = np.asarray(cov, float)
        if c.shape != (len(names), len(names)):
            raise ExtendedModelError(
                f"extended_model.covariance must be {len(names)} x {len(names)}"
            )
        lut = ResidualLUT.from_dict(doc["lut"]) if doc.get("lut") is not None else None
        selection = doc.get("selection") or {}
        if not isinstance(selection, Mapping):
            raise ExtendedModelError("extended_model.selection must be a mapping")
        return ExtendedModel(
            base=base,
            scale=scale,
            reference=ref,
            terms=terms,
            coefficients=tuple(coef),
            covariance=cov,
            std_dev=tuple(float(math.sqrt(max(v, 0.0))) for v in np.diag(c)),
            residual_rms_px=_opt(doc.get("residual_rms_px")),
            reports=reports,
            selection=dict(selection),
            lut=lut,
        )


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


# --- an extra sequence for the extended model ----------------------------------------------


def classical_extended_trajectory(
    thetas: int = 12,
    points_per_side: int = 5,
    side: float = 300e-6,
    centre: tuple[float, float] = (300e-6, 210e-6),
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Joints (x, y, theta) of a classical sequence for the extended model: a grid of
    points_per_side² points over a side × side square (joint space, m) at each of
    `thetas` equally spaced Θ values. Θ-diversity is what separates the rotary harmonics
    from L, τ and w0 (the paper's 5 squares cannot); the grid spans X, Y for the axis and
    image terms. 12 × 25 = 300 measurements; its bench time is BenchTiming.sequence_s.
    """
    if thetas < 1 or points_per_side < 2:
        raise ValueError("need thetas >= 1 and points_per_side >= 2")
    g = np.linspace(-0.5, 0.5, points_per_side) * side
    gx, gy = np.meshgrid(g + centre[0], g + centre[1], indexing="ij")
    xs, ys, ts = [], [], []
    for k in range(thetas):
        xs.append(gx.ravel())
        ys.append(gy.ravel())
        ts.append(np.full(gx.size, 2 * math.pi * k / thetas))
    return np.concatenate(xs), np.concatenate(ys), np.concatenate(ts)
