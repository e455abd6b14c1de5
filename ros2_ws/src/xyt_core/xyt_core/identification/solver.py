"""Parameter identification by differential evolution, local polish and uncertainty (§II-D).

``identify_self_calibration`` finds (γ, L, τ) from self-calibration poses (eq. 2);
``identify_classical`` finds (γ, L, τ, ζ, u0, v0) from joints and measured centroids
with λ given (eq. 3). Both run in three steps:

1. **Global search: differential evolution** (``scipy.optimize.differential_evolution``,
   seeded, bounded, the whole population evaluated in one vectorised call). Its
   strategy ``'rand1bin'`` is the paper's DE: the mutant is
   ``V_i = φ_r1 + F (φ_r2 − φ_r3)`` with r1, r2, r3 distinct and ≠ i (eq. 4); binomial
   crossover takes each component from V_i with probability C_R (``recombination``)
   and always at one random index (eq. 5); the trial replaces φ_i if its cost is not
   worse (eq. 6; scipy accepts ties). With ``vectorized=True`` scipy updates the
   population once per generation ("deferred"), as the paper describes. F is
   dithered per generation in [0.5, 1) by default (``mutation``), a standard variant
   that converges more reliably than a constant F.
2. **Local polish.** ``cost="polished"`` (default): DE minimises the least-squares
   form of the cost, then ``scipy.optimize.least_squares`` polishes it — the
   maximum-likelihood estimate for Gaussian noise, which attains the Cramér–Rao
   bound (see ``benchmarks/identification.py``). ``cost="paper"``: DE minimises the
   paper's sum of norms (eq. 2 or 3) and a gradient search (L-BFGS-B) refines that
   same cost. Nuisance parameters that enter linearly are eliminated in closed form
   during DE: the self-calibration fixed point (mean of the computed points; eq. 2
   itself has none) and, for the classical method, w0 = (u0, v0) (least-squares
   offset; the paper cost is then refined over all six parameters).
3. **Uncertainty.** From the Jacobian J of the least-squares residuals at the estimate
   (nuisance parameters included): covariance = (JᵀJ)⁻¹ σ̂², with
   σ̂² = Σr² / (2N − p), p counting the nuisance parameters. Standard deviations,
   correlations, the condition number of the column-normalised J and its rank give
   the identifiability verdict: parameters in a (numerical) null space, parameters
   whose standard deviation exceeds ``MAX_STD`` and estimates pinned at a search
   bound are named in a warning, and ``identifiable`` is False. (Θ constant, for
   instance, leaves L and τ inseparable from the fixed point or from w0.)

Default search bounds (module constants, SI):

* γ ∈ [−0.1, 0.1] rad (±5.7°): the X-Y squareness error of stacked stages is a few
  mrad at most (paper: −0.0096 and −0.006 rad); the bound is generous.
* L ∈ [0, 500 µm]: L is a distance (L < 0 with τ + π is the same point, so the sign
  is fixed); the paper finds 17–87 µm, and at 0.94 µm/px a tool tip circling the
  rotation centre at more than ~300 µm would leave the 960 × 720 µm field of view.
* τ ∈ [0, 2π), ζ ∈ [−π, π): angles, searched over the full circle and treated as
  periodic (the polish is unbounded in them, the result wrapped into the interval),
  so no bound can exclude the truth. Both costs are unimodal in ζ on the circle
  (w0 eliminated, the image of the path is a rotated copy), so the full range costs
  little and needs no assumption on how the camera is mounted.
* u0, v0: unbounded by default; they are not searched by DE but computed as the
  least-squares image offset for each candidate, which is exact and takes the
  data range into account without an arbitrary window.

Bounds given by the caller override these (a narrower angle interval is then a
plain bound, not periodic).

Size: time and memory are linear in the number of measurements N (DE evaluates the
least-squares forms from 4 × 4 Gram matrices; the polish and the uncertainty use the
2N-row Jacobian), up to ``MAX_MEASUREMENTS``; more is refused with ``DatasetError``
before any work. Two quantities are quadratic in N in time (never in memory): the
paper's self-calibration cost (eq. 2) sums over N(N−1)/2 pairs, so ``cost="paper"``
for self-calibration is limited to ``MAX_PAPER_SELF_MEASUREMENTS``, and the reported
eq. 2 cost of larger sets (above ``EXACT_SELF_COST_MAX``) is computed by the
projection formula of ``costs.pairwise_norm_sum_projected`` (relative error below
1.3e-5). 100 000 measurements identify in about a second (see
``benchmarks/identification.py --size``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from typing import Any

import numpy as np
from scipy.optimize import least_squares

from xyt_core.identification.costs import (
    CLASSICAL_PARAMETER_NAMES,
    PROJECTION_DIRECTIONS,
    SELF_PARAMETER_NAMES,
    ClassicalCosts,
    SelfCalibrationCosts,
    classical_cost,
    classical_cost_gradient,
    classical_image_points,
    classical_jacobian,
    pairwise_norm_sum_projected,
    self_calibration_cost,
    self_calibration_cost_gradient,
    self_calibration_points,
)
from xyt_core.identification.result import (
    TWO_PI,
    IdentificationResult,
    _is_periodic,
    _uncertainty,
    _verdict,
)
from xyt_core.identification.search import ProgressCallback, _de_options, _run_de, _scaled_minimize
from xyt_core.model.kinematics import (
    CameraParameters,
    KinematicParameters,
    tool_tip_parameter_jacobian,
)
from xyt_core.records.dataset import DatasetError

__all__ = [
    "BoundsError",
    "CLASSICAL_DEFAULT_BOUNDS",
    "DatasetError",
    "EXACT_SELF_COST_MAX",
    "MAX_MEASUREMENTS",
    "MAX_PAPER_SELF_MEASUREMENTS",
    "MIN_MEASUREMENTS",
    "SELF_DEFAULT_BOUNDS",
    "identify_classical",
    "identify_self_calibration",
]

SELF_DEFAULT_BOUNDS: dict[str, tuple[float, float]] = {
    "gamma": (-0.1, 0.1),
    "length": (0.0, 500e-6),
    "tau": (0.0, TWO_PI),
}
CLASSICAL_DEFAULT_BOUNDS: dict[str, tuple[float, float]] = {
    **SELF_DEFAULT_BOUNDS,
    "zeta": (-math.pi, math.pi),
    "u0": (-math.inf, math.inf),
    "v0": (-math.inf, math.inf),
}
#: Minimum number of measurements: unknowns (with nuisance parameters) < 2N, and at
#: least one degree of freedom left to estimate the residual variance.
MIN_MEASUREMENTS = {"self": 3, "classical": 4}
#: Largest number of measurements identified (either method): memory is linear in N,
#: about 1 kB per measurement at the peak (the polish's Jacobian and its copies; 560 MB
#: resident at 500 000 in benchmarks/identification.py --size), so one identification
#: stays below 1 GB.
MAX_MEASUREMENTS = 500_000
#: Largest self-calibration dataset for cost="paper": eq. 2 sums over N(N−1)/2 pairs
#: for every DE candidate, so time grows as N² (2000 poses took 193 s, so 500 about 12 s;
#: the paper uses 72).
MAX_PAPER_SELF_MEASUREMENTS = 500
#: Up to this many poses the reported eq. 2 cost is summed over every pair; above it,
#: by the projection formula (relative error < 1.3e-5 with PROJECTION_DIRECTIONS).
EXACT_SELF_COST_MAX = 10_000


class BoundsError(ValueError):
    """Search bounds are malformed (unknown parameter, lower >= upper, not finite)."""


# --- input checks ---------------------------------------------------------------


def _arrays(method: str, limit: int = MAX_MEASUREMENTS, **named: Any) -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    for name, value in named.items():
        size = len(value) if hasattr(value, "__len__") else None
        if size is not None and size > limit:
            raise DatasetError(_too_many(method, size, limit))
        try:
            a = np.asarray(value, dtype=float)
        except (TypeError, ValueError, OverflowError):
            raise DatasetError(f"{name} must be an array of numbers") from None
        if a.ndim != 1:
            raise DatasetError(f"{name} must be a 1-D array of measurements, got shape {a.shape}")
        if a.size > limit:
            raise DatasetError(_too_many(method, a.size, limit))
        out[name] = a
    sizes = {name: a.size for name, a in out.items()}
    if len(set(sizes.values())) > 1:
        listing = ", ".join(f"{n}: {s}" for n, s in sizes.items())
        raise DatasetError(f"measurement arrays differ in length ({listing})")
    for name, a in out.items():
        bad = ~np.isfinite(a)
        if bad.any():
            idx = np.flatnonzero(bad)
            more = f" and {idx.size - 1} more" if idx.size > 1 else ""
            raise DatasetError(
                f"{name} is not finite at measurement {idx[0]} ({a[idx[0]]}){more}; "
                "remove or re-measure those samples"
            )
    n = next(iter(sizes.values()))
    need = MIN_MEASUREMENTS[method]
    if n < need:
        what = (
            "5 unknowns (gamma, L, tau and the 2-D fixed point)"
            if method == "self"
            else "6 unknowns (gamma, L, tau, zeta, u0, v0)"
        )
        raise DatasetError(
            f"{method} calibration needs at least {need} measurements ({what}, 2 equations "
            f"each, and 1 degree of freedom for the noise), got {n}"
            + ("; the paper uses 72 poses" if method == "self" else "; the paper uses 1081")
        )
    return out


def _too_many(method: str, n: int, limit: int) -> str:
    text = f"{method} calibration of {n} measurements refused: the limit is {limit}" + (
        " (MAX_MEASUREMENTS)" if limit == MAX_MEASUREMENTS else ""
    )
    if method == "self" and limit == MAX_PAPER_SELF_MEASUREMENTS:
        text += (
            " for cost='paper' (MAX_PAPER_SELF_MEASUREMENTS; eq. 2 sums over every pair); "
            "use cost='polished'"
        )
    return text


def _bounds(
    names: tuple[str, ...],
    defaults: Mapping[str, tuple[float, float]],
    given: Mapping[str, tuple[float, float]] | None,
) -> dict[str, tuple[float, float]]:
    merged = {n: (float(lo), float(hi)) for n, (lo, hi) in defaults.items()}
    for name, pair in (given or {}).items():
        if name not in names:
            raise BoundsError(f"unknown parameter {name!r} in bounds; expected one of {names}")
        try:
            lo, hi = (float(v) for v in pair)
        except (TypeError, ValueError):
            raise BoundsError(
                f"bounds of {name} must be a (lower, upper) pair, got {pair!r}"
            ) from None
        merged[name] = (lo, hi)
    for name, (lo, hi) in merged.items():
        finite_needed = name not in ("u0", "v0")
        if math.isnan(lo) or math.isnan(hi) or not lo < hi:
            raise BoundsError(f"bounds of {name}: lower ({lo}) must be < upper ({hi})")
        if finite_needed and not (math.isfinite(lo) and math.isfinite(hi)):
            raise BoundsError(f"bounds of {name} must be finite for the DE search, got {lo, hi}")
    if merged["length"][0] < 0.0:
        raise BoundsError("bounds of length must be >= 0 (L < 0 is L > 0 with tau + pi)")
    return merged


def _wrap(value: float, lo: float) -> float:
    return lo + (value - lo) % TWO_PI


# --- self-calibration ------------------------------------------------------------------


def identify_self_calibration(
    x: np.ndarray,
    y: np.ndarray,
    theta: np.ndarray,
    *,
    bounds: Mapping[str, tuple[float, float]] | None = None,
    seed: int | None = 0,
    cost: str = "polished",
    callback: ProgressCallback | None = None,
    popsize: int = 10,
    maxiter: int = 300,
    tol: float = 1e-3,
    mutation: float | tuple[float, float] = (0.5, 1.0),
    recombination: float = 0.9,
) -> IdentificationResult:
    """Identify (γ, L, τ) from self-calibration poses (eq. 2, §II-B): joints x, y [m], Θ [rad].

    cost: "polished" (least squares, DE then least_squares) or "paper" (eq. 2 sum of
    norms, DE then L-BFGS-B). callback(generation, best_cost, best_params) is called
    after each DE generation; returning True raises IdentificationCancelled.
    Raises DatasetError for unusable input, BoundsError for malformed bounds.
    """
    start = time.perf_counter()
    if cost not in ("polished", "paper"):
        raise ValueError(f"cost must be 'polished' or 'paper', got {cost!r}")
    _de_options(popsize, maxiter, tol)
    limit = MAX_PAPER_SELF_MEASUREMENTS if cost == "paper" else MAX_MEASUREMENTS
    a = _arrays("self", limit, x=x, y=y, theta=theta)
    x, y, theta = a["x"], a["y"], a["theta"]
    names = SELF_PARAMETER_NAMES
    bnds = _bounds(names, SELF_DEFAULT_BOUNDS, bounds)
    n = x.size

    costs = SelfCalibrationCosts(x, y, theta)
    objective = costs.lsq_cost if cost == "polished" else costs.paper_cost

    de = _run_de(
        objective,
        [bnds[k] for k in names],
        seed=seed,
        callback=callback,
        expand=lambda v: np.asarray(v, dtype=float).copy(),
        popsize=popsize,
        maxiter=maxiter,
        tol=tol,
        mutation=mutation,
        recombination=recombination,
    )
    periodic = [_is_periodic(k, bnds) for k in names]
    local_bounds = [
        (-math.inf, math.inf) if per else bnds[k] for k, per in zip(names, periodic, strict=True)
    ]

    def residuals5(theta5: np.ndarray) -> np.ndarray:
        pts = self_calibration_points(theta5[:3], x, y, theta)
        return (pts - theta5[3:]).ravel()

    def jacobian5(theta5: np.ndarray) -> np.ndarray:
        jp = tool_tip_parameter_jacobian(x, y, theta, KinematicParameters(*theta5[:3]))
        jac = np.zeros((n, 2, 5))
        jac[:, :, :3] = jp
        jac[:, 0, 3] = -1.0
        jac[:, 1, 4] = -1.0
        return jac.reshape(2 * n, 5)

    if cost == "polished":
        x0 = np.concatenate([de.x, self_calibration_points(de.x, x, y, theta).mean(axis=0)])
        lo = np.array([b[0] for b in local_bounds] + [-math.inf] * 2)
        hi = np.array([b[1] for b in local_bounds] + [math.inf] * 2)
        x0 = np.clip(x0, lo, hi)
        # gtol=None: scipy's gradient test is absolute and would stop at once on
        # residuals of micrometres; stop on relative changes of cost and step instead.
        sol = least_squares(
            residuals5, x0, jac=jacobian5, bounds=(lo, hi), x_scale="jac",
            ftol=1e-12, xtol=1e-12, gtol=None, method="trf",
        )  # fmt: skip
        est = sol.x[:3].copy()
    else:
        typical = np.array([1e-3, 1e-6, 1e-2])
        est = _scaled_minimize(
            lambda v: self_calibration_cost_gradient(v, x, y, theta), de.x, typical, local_bounds
        )
    for k, per in enumerate(periodic):
        if per:
            est[k] = _wrap(est[k], bnds[names[k]][0])
    centre = self_calibration_points(est, x, y, theta).mean(axis=0)
    full = np.concatenate([est, centre])
    r = residuals5(full)
    unc = _uncertainty(jacobian5(full), r, names + ("_cx", "_cy"), 3)
    ok, verdict = _verdict(names, est, unc, bnds, theta, "the fixed point")
    rms = math.sqrt(float(r @ r) / n)
    return IdentificationResult(
        method="self",
        cost_form=cost,
        parameters=KinematicParameters(float(est[0]), float(est[1]), float(est[2])),
        camera=None,
        names=names,
        values=est,
        std_dev=unc.std,
        covariance=unc.cov,
        correlation=unc.corr,
        residual_rms_m=rms,
        residual_rms_px=math.nan,
        cost=_self_cost(est, x, y, theta),
        n_measurements=n,
        identifiable=ok,
        identifiability=verdict,
        de_generations=de.nit,
        seconds=time.perf_counter() - start,
        condition_number=unc.cond,
        dof=unc.dof,
        fixed_point_m=(float(centre[0]), float(centre[1])),
        bounds=bnds,
        seed=seed,
    )


def _self_cost(est: np.ndarray, x: np.ndarray, y: np.ndarray, theta: np.ndarray) -> float:
    """Eq. 2 at the estimate: every pair up to EXACT_SELF_COST_MAX poses, else projected."""
    if x.size <= EXACT_SELF_COST_MAX:
        return float(self_calibration_cost(est, x, y, theta))
    points = self_calibration_points(est, x, y, theta)
    return pairwise_norm_sum_projected(points, PROJECTION_DIRECTIONS)


# --- classical calibration --------------------------------------------------------------


def identify_classical(
    x: np.ndarray,
    y: np.ndarray,
    theta: np.ndarray,
    u: np.ndarray,
    v: np.ndarray,
    scale: float,
    *,
    bounds: Mapping[str, tuple[float, float]] | None = None,
    seed: int | None = 0,
    cost: str = "polished",
    callback: ProgressCallback | None = None,
    popsize: int = 8,
    maxiter: int = 300,
    tol: float = 1e-3,
    mutation: float | tuple[float, float] = (0.5, 1.0),
    recombination: float = 0.9,
) -> IdentificationResult:
    """Identify (γ, L, τ, ζ, u0, v0) from joints [m, rad] and centroids u, v [px], λ given (eq. 3).

    scale: λ [m/px]. cost, callback and the DE options as identify_self_calibration;
    DE searches (γ, L, τ, ζ) with w0 = (u0, v0) set to its least-squares value.
    """
    start = time.perf_counter()
    if cost not in ("polished", "paper"):
        raise ValueError(f"cost must be 'polished' or 'paper', got {cost!r}")
    _de_options(popsize, maxiter, tol)
    try:
        scale = float(scale)
    except (TypeError, ValueError):
        raise DatasetError(f"scale (lambda) must be a number in m/px, got {scale!r}") from None
    if not (math.isfinite(scale) and scale > 0.0):
        raise DatasetError(f"scale (lambda) must be finite and > 0 m/px, got {scale}")
    a = _arrays("classical", MAX_MEASUREMENTS, x=x, y=y, theta=theta, u=u, v=v)
    x, y, theta, u, v = (a[k] for k in ("x", "y", "theta", "u", "v"))
    names = CLASSICAL_PARAMETER_NAMES
    bnds = _bounds(names, CLASSICAL_DEFAULT_BOUNDS, bounds)
    n = x.size
    measured = np.stack([u, v], axis=-1)
    costs = ClassicalCosts(
        x, y, theta, u, v, scale,
        w0_lower=(bnds["u0"][0], bnds["v0"][0]),
        w0_upper=(bnds["u0"][1], bnds["v0"][1]),
    )  # fmt: skip
    objective = costs.lsq_cost if cost == "polished" else costs.paper_cost
    expand = costs.full

    de = _run_de(
        objective,
        [bnds[k] for k in names[:4]],
        seed=seed,
        callback=callback,
        expand=expand,
        popsize=popsize,
        maxiter=maxiter,
        tol=tol,
        mutation=mutation,
        recombination=recombination,
    )
    periodic = [_is_periodic(k, bnds) for k in names]
    local_bounds = [
        (-math.inf, math.inf) if per else bnds[k] for k, per in zip(names, periodic, strict=True)
    ]
    x0 = expand(de.x)

    def residuals6(p: np.ndarray) -> np.ndarray:
        return (classical_image_points(p, x, y, theta, scale) - measured).ravel()

    def jacobian6(p: np.ndarray) -> np.ndarray:
        return classical_jacobian(p, x, y, theta, scale).reshape(2 * n, 6)

    if cost == "polished":
        lo = np.array([b[0] for b in local_bounds])
        hi = np.array([b[1] for b in local_bounds])
        # gtol=None: see identify_self_calibration.
        sol = least_squares(
            residuals6, np.clip(x0, lo, hi), jac=jacobian6, bounds=(lo, hi), x_scale="jac",
            ftol=1e-12, xtol=1e-12, gtol=None, method="trf",
        )  # fmt: skip
        est = sol.x.copy()
    else:
        typical = np.array([1e-3, 1e-6, 1e-2, 1e-3, 1.0, 1.0])
        est = _scaled_minimize(
            lambda p: classical_cost_gradient(p, x, y, theta, u, v, scale),
            x0,
            typical,
            local_bounds,
        )
    for k, per in enumerate(periodic):
        if per:
            est[k] = _wrap(est[k], bnds[names[k]][0])
    r = residuals6(est)
    unc = _uncertainty(jacobian6(est), r, names, 6)
    ok, verdict = _verdict(names, est, unc, bnds, theta, "w0")
    rms_px = math.sqrt(float(r @ r) / n)
    return IdentificationResult(
        method="classical",
        cost_form=cost,
        parameters=KinematicParameters(float(est[0]), float(est[1]), float(est[2])),
        camera=CameraParameters(scale, float(est[3]), float(est[4]), float(est[5])),
        names=names,
        values=est,
        std_dev=unc.std,
        covariance=unc.cov,
        correlation=unc.corr,
        residual_rms_m=rms_px * scale,
        residual_rms_px=rms_px,
        cost=float(classical_cost(est, x, y, theta, u, v, scale)),
        n_measurements=n,
        identifiable=ok,
        identifiability=verdict,
        de_generations=de.nit,
        seconds=time.perf_counter() - start,
        condition_number=unc.cond,
        dof=unc.dof,
        fixed_point_m=None,
        bounds=bnds,
        seed=seed,
    )
