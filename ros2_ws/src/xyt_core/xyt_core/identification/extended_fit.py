"""The extended error model's joint fit: Gauss-Newton on base and terms (no ROS import).

`fit_extended` fits (γ, L, τ, ζ, u0, v0) and the coefficients of the given terms to
classical measurements (`ClassicalData`), refusing a set of terms the data do not
determine (`IdentifiabilityError`, a null-space check); `TermReport` is one term's
figures in a selection.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from xyt_core.identification.extended_basis import (
    _BASE_TYPICAL,
    BASE_NAMES,
    RANK_TOL,
    ROBOT_TERMS,
    TERM_COEFFICIENTS,
    ExtendedModelError,
    IdentifiabilityError,
    ModelReference,
    _model_points,
    _n_coef,
    _split,
    image_basis,
    robot_basis,
)
from xyt_core.model.kinematics import (
    CameraParameters,
    KinematicParameters,
    robot_to_image,
    tool_tip_position,
)

__all__ = [
    "ClassicalData",
    "TermReport",
]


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
