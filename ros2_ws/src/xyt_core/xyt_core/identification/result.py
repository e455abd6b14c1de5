"""An identification's result and its verdict: uncertainty and identifiability (no ROS import).

`IdentificationResult` holds the identified parameters with their covariance from
the polished least-squares Jacobian; the verdict says whether the data determine
each parameter (its σ below ``MAX_STD``, not pinned at a search bound).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from xyt_core.model.kinematics import (
    CameraParameters,
    KinematicParameters,
)
from xyt_core.model.parameters import PARAMETER_UNITS

__all__ = [
    "IdentificationResult",
    "MAX_STD",
]

TWO_PI = 2.0 * math.pi
#: Largest standard deviation for a parameter to count as identified ("length" is
#: relative to L: L must exceed 5 standard deviations, or its direction τ is noise).
MAX_STD = {
    "gamma": 0.01,  # rad (0.57°)
    "length": 0.2,  # fraction of L
    "tau": 0.1,  # rad (5.7°)
    "zeta": 0.01,  # rad
    "u0": 10.0,  # px
    "v0": 10.0,  # px
}
_PERIODIC = ("tau", "zeta")
_RANK_TOL = 1e-9


@dataclass(frozen=True)
class IdentificationResult:
    """Identified parameters with uncertainty (SI units; u0, v0 in px).

    names / values / std_dev / covariance / correlation follow the method's parameter
    order (self: γ, L, τ; classical: γ, L, τ, ζ, u0, v0); covariance excludes nuisance
    parameters (marginal). residual_rms_m: RMS distance between computed and measured
    tool tip (self: computed points vs their fixed point, robot frame; classical:
    px × λ); residual_rms_px: classical only (NaN for self). cost: the paper's cost
    (eq. 2 in m, eq. 3 in px) at the estimate. std_dev is inf for parameters the
    data cannot determine.
    """

    method: str
    cost_form: str
    parameters: KinematicParameters
    camera: CameraParameters | None
    names: tuple[str, ...]
    values: np.ndarray
    std_dev: np.ndarray
    covariance: np.ndarray
    correlation: np.ndarray
    residual_rms_m: float
    residual_rms_px: float
    cost: float
    n_measurements: int
    identifiable: bool
    identifiability: str
    de_generations: int
    seconds: float
    condition_number: float
    dof: int
    fixed_point_m: tuple[float, float] | None
    bounds: dict[str, tuple[float, float]]
    seed: int | None

    def value(self, name: str) -> float:
        """Value of one parameter by name."""
        return float(self.values[self.names.index(name)])

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict, SI units (m, rad; px for u0, v0); non-finite numbers → None."""

        def num(x: float) -> float | None:
            x = float(x)
            return x if math.isfinite(x) else None

        def matrix(m: np.ndarray) -> list[list[float | None]]:
            return [[num(v) for v in row] for row in np.asarray(m)]

        out: dict[str, Any] = {
            "method": self.method,
            "cost_form": self.cost_form,
            "names": list(self.names),
            "values": {n: num(v) for n, v in zip(self.names, self.values, strict=True)},
            "std_dev": {n: num(s) for n, s in zip(self.names, self.std_dev, strict=True)},
            "units": {n: PARAMETER_UNITS[n] for n in self.names},
            "covariance": matrix(self.covariance),
            "correlation": matrix(self.correlation),
            "scale_m_per_px": num(self.camera.scale) if self.camera is not None else None,
            "residual_rms_m": num(self.residual_rms_m),
            "residual_rms_px": num(self.residual_rms_px),
            "cost": num(self.cost),
            "cost_unit": "m" if self.method == "self" else "px",
            "n_measurements": self.n_measurements,
            "identifiable": self.identifiable,
            "identifiability": self.identifiability,
            "condition_number": num(self.condition_number),
            "dof": self.dof,
            "de_generations": self.de_generations,
            "seconds": self.seconds,
            "seed": self.seed,
            "bounds": {n: [num(lo), num(hi)] for n, (lo, hi) in self.bounds.items()},
        }
        if self.fixed_point_m is not None:
            out["fixed_point_m"] = [num(v) for v in self.fixed_point_m]
        return out


def _is_periodic(name: str, bounds: Mapping[str, tuple[float, float]]) -> bool:
    lo, hi = bounds[name]
    return name in _PERIODIC and hi - lo >= TWO_PI - 1e-9


# --- uncertainty and identifiability ------------------------------------------------


@dataclass
class _Uncertainty:
    cov: np.ndarray
    std: np.ndarray
    corr: np.ndarray
    cond: float
    null_names: list[list[str]]
    dof: int
    sigma2: float


def _uncertainty(
    jac: np.ndarray, residuals: np.ndarray, all_names: tuple[str, ...], n_keep: int
) -> _Uncertainty:
    m, p = jac.shape
    dof = m - p
    sigma2 = float(residuals @ residuals) / dof
    norms = np.linalg.norm(jac, axis=0)
    norms[norms == 0.0] = 1.0
    js = jac / norms
    _, s, vt = np.linalg.svd(js, full_matrices=False)
    cond = float(s[0] / s[-1]) if s[-1] > 0 else math.inf
    small = s < _RANK_TOL * s[0]
    null_names = []
    for k in np.flatnonzero(small):
        involved = [all_names[i] for i in np.flatnonzero(np.abs(vt[k]) > 0.05)]
        null_names.append(involved)
    keep = ~small
    inv_s2 = np.zeros_like(s)
    inv_s2[keep] = 1.0 / s[keep] ** 2
    cov_scaled = (vt.T * inv_s2) @ vt
    cov = cov_scaled / np.outer(norms, norms) * sigma2
    undetermined = np.zeros(p, dtype=bool)
    for k in np.flatnonzero(small):
        undetermined |= np.abs(vt[k]) > 1e-6
    std = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    std[undetermined] = math.inf
    cov[undetermined, :] = math.nan
    cov[:, undetermined] = math.nan
    cov = cov[:n_keep, :n_keep]
    std = std[:n_keep]
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(std, std)
    np.fill_diagonal(corr, np.where(np.isfinite(std), 1.0, math.nan))
    return _Uncertainty(cov, std, corr, cond, null_names, dof, sigma2)


def _describe(name: str, value: float) -> str:
    if name in ("gamma", "tau", "zeta"):
        return f"{math.degrees(value):.4g} deg"
    if name == "length":
        return f"{value * 1e6:.4g} um"
    return f"{value:.4g} px"


def _verdict(
    names: tuple[str, ...],
    values: np.ndarray,
    unc: _Uncertainty,
    bounds: Mapping[str, tuple[float, float]],
    theta: np.ndarray,
    nuisance_label: str,
) -> tuple[bool, str]:
    issues: list[str] = []
    if unc.null_names:
        involved = [
            nuisance_label if g.startswith("_") else g for grp in unc.null_names for g in grp
        ]
        involved = list(dict.fromkeys(involved))
        issues.append(
            "not identifiable: the data cannot separate "
            + (
                ", ".join(involved[:-1]) + " and " + involved[-1]
                if len(involved) > 1
                else involved[0]
            )
        )
    poorly = []
    for name, value, std in zip(names, values, unc.std, strict=True):
        if not math.isfinite(std):
            continue
        limit = MAX_STD[name] * abs(value) if name == "length" else MAX_STD[name]
        if std > limit:
            poorly.append(f"{name} ({_describe(name, value)} +/- {_describe(name, std)})")
    if poorly:
        issues.append("poorly determined: " + ", ".join(poorly))
    for name, value in zip(names, values, strict=True):
        lo, hi = bounds[name]
        if _is_periodic(name, bounds):
            continue
        width = hi - lo if math.isfinite(hi - lo) else max(abs(lo), abs(hi), 1.0)
        for side, limit in (("lower", lo), ("upper", hi)):
            if math.isfinite(limit) and abs(value - limit) <= 1e-6 * width:
                issues.append(
                    f"{name} is at its {side} search bound ({_describe(name, limit)}): the "
                    "true value may lie outside the bounds; widen them"
                )
    if issues:
        span = float(np.ptp(theta))
        if span < math.radians(30.0):
            issues.append(
                f"Theta spans only {math.degrees(span):.3g} deg: vary it (the paper's "
                "self-calibration uses 72 poses 5 deg apart)"
            )
        return False, "; ".join(issues)
    return True, "ok"
