"""The search of an optimal design: greedy picks under a count, σ or bench-time budget.

Candidates are added one at a time where they add the most information (the
Fisher information of ``xyt_core.design.information``), in families of tours, until
the target σ is met, the count reached or the bench-time budget spent; the floor a
budget allows is ``sigma_floor``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from xyt_core.design.bench_time import BenchTiming
from xyt_core.design.candidates import classical_candidates, self_calibration_candidates
from xyt_core.design.information import (
    DESIGN_NOISE,
    classical_information,
    covariance_from_information,
    self_calibration_information,
)
from xyt_core.design.result import _MET, Design, DesignError, _describe, _sigma_dict
from xyt_core.identification.costs import CLASSICAL_PARAMETER_NAMES, SELF_PARAMETER_NAMES
from xyt_core.model.kinematics import (
    CameraParameters,
    JointLimits,
    KinematicParameters,
)
from xyt_core.model.paper import (
    IMAGE_CENTRE_PX,
)
from xyt_core.protocol.synthetic import NoiseModel

__all__ = [
    "camera_frames_within",
    "sigma_floor",
]


def _targets(
    names: tuple[str, ...], target_sigma: Mapping[str, float] | float | None
) -> np.ndarray | None:
    if target_sigma is None:
        return None
    if not isinstance(target_sigma, Mapping):
        raise TypeError("target_sigma must map parameter names to σ (rad, m, px)")
    unknown = set(target_sigma) - set(names)
    if unknown:
        raise ValueError(f"unknown parameters in target_sigma: {sorted(unknown)}; use {names}")
    out = np.full(len(names), math.inf)
    for k, name in enumerate(names):
        if name in target_sigma:
            t = float(target_sigma[name])
            if not (t > 0 and not math.isnan(t)):
                raise ValueError(f"target σ of {name} must be > 0, got {t}")
            out[k] = t
    if np.all(np.isinf(out)):
        raise ValueError("target_sigma names no parameter with a finite σ")
    return out


@dataclass
class _Greedy:
    order: list[int]
    covariance: np.ndarray
    met: bool


def _greedy(
    whitened: np.ndarray,
    keep: int,
    *,
    criterion: str,
    weights: np.ndarray,
    n_points: int | None,
    target: np.ndarray | None,
    max_points: int,
) -> _Greedy:
    """Sequential design: add the candidate that most improves the criterion, each once.

    D: maximise log det F (gain log det(I + Aᵀ F⁻¹ A) for a candidate with F = Σ AAᵀ);
    A: minimise Σ_j w_j (F⁻¹)_jj over the kept parameters (Woodbury). Parameters are
    normalised by the candidates' mean information, F starts at 1e-6·I (the first
    picks resolve what is undetermined). Stops at n_points, or once every kept σ is
    within `target`, or at max_points.
    """
    k_cand, _, p = whitened.shape
    g = whitened.reshape(-1, p)
    norms = np.sqrt((g * g).sum(axis=0) / k_cand)
    norms[norms == 0] = 1.0
    a = np.swapaxes(whitened / norms, -1, -2)  # (K, p, 2): F_i = A Aᵀ
    w = np.zeros(p)
    w[:keep] = weights / norms[:keep] ** 2  # σ² in original units = cov_scaled / norm²
    w = w / w.max()
    eps = 1e-6
    info = eps * np.eye(p)
    available = np.ones(k_cand, dtype=bool)
    order: list[int] = []
    limit = min(max_points, k_cand) if n_points is None else min(n_points, k_cand)
    cov = np.full((keep, keep), math.inf)
    met = False
    while len(order) < limit:
        finv = np.linalg.inv(info)
        b = finv @ a  # (K, p, 2)
        s = np.eye(2) + np.swapaxes(a, -1, -2) @ b  # (K, 2, 2)
        if criterion == "D":
            gain = np.linalg.slogdet(s)[1]
        else:
            bwb = np.einsum("kpi,p,kpj->kij", b, w, b)
            gain = np.einsum("kij,kji->k", np.linalg.inv(s), bwb)
        gain[~available] = -math.inf
        best = int(np.argmax(gain))
        order.append(best)
        available[best] = False
        info = info + a[best] @ a[best].T
        if len(order) >= (p + 1) // 2:
            exact = info - eps * np.eye(p)
            sv = np.linalg.svd(exact, compute_uv=False)
            if sv[-1] > 1e-9 * sv[0]:
                cov = (np.linalg.inv(exact) / np.outer(norms, norms))[:keep, :keep]
                if target is not None and np.all(np.sqrt(np.diag(cov)) <= target * _MET):
                    met = True
                    break
    return _Greedy(order, cov, met)


def _refuse(
    method: str,
    names: tuple[str, ...],
    target: np.ndarray,
    best: Mapping[str, float],
    points: int,
    why: str,
) -> DesignError:
    short = [
        f"{n} {_describe(n, best[n])} > requested {_describe(n, t)}"
        for n, t in zip(names, target, strict=True)
        if math.isfinite(t) and not best[n] <= t
    ]
    listing = ", ".join(f"{n} {_describe(n, s)}" for n, s in best.items())
    return DesignError(
        f"no reachable {method} design meets the requested sigma ({'; '.join(short)}): "
        f"the best achievable with {points} points ({why}) is {listing}",
        best,
        points,
    )


def _check_common(
    criterion: str, target_sigma: Any, n_points: int | None, max_bench_s: float | None
) -> None:
    if criterion not in ("D", "A"):
        raise ValueError(f"criterion must be 'D' or 'A', got {criterion!r}")
    if target_sigma is not None and n_points is not None:
        raise ValueError("give target_sigma (per parameter) or n_points, not both")
    if target_sigma is None and n_points is None and max_bench_s is None:
        raise ValueError("give target_sigma (per parameter), n_points or max_bench_s")
    if n_points is not None and n_points < 1:
        raise ValueError(f"n_points must be >= 1, got {n_points}")
    if max_bench_s is not None and not (max_bench_s > 0 and math.isfinite(max_bench_s)):
        raise ValueError(f"max_bench_s must be > 0 s, got {max_bench_s}")


def _pick(
    method: str,
    names: tuple[str, ...],
    families: list[dict[str, Any]],
    target: np.ndarray | None,
    n_points: int | None,
    max_points: int | None,
    max_bench_s: float | None,
    reference: Design,
) -> dict[str, Any]:
    """The family result to return.

    With a target: the cheapest meeting it within the budgets. With a count or a
    time budget only: the most precise (least Σ_j (σ_j / σ_ref,j)², A-optimality
    relative to the paper preset), then the cheapest.
    """
    feasible = [
        f
        for f in families
        if (target is None or f["met"])
        and (max_bench_s is None or f["bench_s"] <= max_bench_s)
        and (n_points is None or len(f["order"]) == n_points)
    ]
    if feasible and target is not None:
        return min(feasible, key=lambda f: f["bench_s"])
    if feasible:
        ref = np.array([reference.sigma[n] for n in names])

        def loss(f: dict[str, Any]) -> tuple[float, float]:
            s = np.array([f["sigma"][n] for n in names]) / ref
            return (round(float(np.sum(s**2)), 9), f["bench_s"])

        return min(feasible, key=loss)
    if target is None:
        have = max(len(f["order"]) for f in families)
        budget = f" within {max_bench_s:g} bench s" if max_bench_s is not None else ""
        want = f"of {n_points} points " if n_points is not None else ""
        raise DesignError(
            f"no {method} design {want}is reachable{budget}: at most {have} points "
            "(candidates within the joint limits and the field, each used once)",
            {},
            have,
        )
    # best achievable: the all-candidates (or budget-limited) design of each family
    within = [f for f in families if max_bench_s is None or f["bench_s"] <= max_bench_s]
    best_f = min(within or families, key=lambda f: float(np.nanmax(f["sigma_over_target"])))
    limits_used = []
    if max_points is not None:
        limits_used.append(f"at most {max_points} points")
    if max_bench_s is not None:
        limits_used.append(f"within {max_bench_s:g} bench s")
    why = ", ".join(limits_used) or "every reachable candidate used once"
    return {"error": _refuse(method, names, target, best_f["sigma"], best_f["points"], why)}


def _budget_cut(
    order: list[int],
    x: np.ndarray,
    y: np.ndarray,
    theta: np.ndarray,
    arrange: Any,
    timing: BenchTiming,
    frames: int,
    max_bench_s: float,
) -> list[int]:
    """The longest prefix of the greedy order whose arranged bench time fits.

    Bisection: bench time grows with the prefix (one more measurement, one more move).
    """

    def seconds(n: int) -> float:
        o = arrange(x, y, theta, np.array(order[:n]))
        return timing.sequence_s(x[o], y[o], theta[o], frames)

    lo, hi = 1, len(order)
    while lo < hi:
        mid = (lo + hi + 1) // 2
        if seconds(mid) <= max_bench_s:
            lo = mid
        else:
            hi = mid - 1
    return order[:lo]


def _run_families(
    method: str,
    names: tuple[str, ...],
    keep: int,
    candidate_sets: list[tuple[dict[str, Any], tuple[np.ndarray, np.ndarray, np.ndarray]]],
    information: Any,
    arrange_for: Any,
    timing: BenchTiming,
    frames_options: Sequence[int],
    criterion: str,
    target: np.ndarray | None,
    weights: np.ndarray,
    n_points: int | None,
    max_points: int | None,
    max_bench_s: float | None,
) -> list[dict[str, Any]]:
    families = []
    if n_points is not None:  # a requested count: frames are not traded for precision
        frames_options = (min(frames_options),)
    for meta, (x, y, theta) in candidate_sets:
        for frames in frames_options:
            whitened = information(x, y, theta, frames)
            arrange = arrange_for(timing, frames)
            cap = max_points if max_points is not None else theta.size
            if max_bench_s is not None:  # every measurement costs at least a settle and frames
                each = timing.settle_s + timing.move_overhead_s + frames * timing.frame_period_s
                cap = min(cap, int(max_bench_s / each) + 1)
            res = _greedy(
                whitened, keep, criterion=criterion, weights=weights,
                n_points=n_points, target=target, max_points=cap,
            )  # fmt: skip
            order = res.order
            chosen = arrange(x, y, theta, np.array(order))
            bench = timing.sequence_s(x[chosen], y[chosen], theta[chosen], frames)
            cov = res.covariance
            if max_bench_s is not None and bench > max_bench_s and n_points is None:
                # the budget cuts the greedy order: the longest prefix that fits
                order = _budget_cut(order, x, y, theta, arrange, timing, frames, max_bench_s)
                chosen = arrange(x, y, theta, np.array(order))
                bench = timing.sequence_s(x[chosen], y[chosen], theta[chosen], frames)
                cov = covariance_from_information(whitened[np.array(order)], keep)
            families.append(
                _family(
                    names,
                    cov,
                    x[chosen],
                    y[chosen],
                    theta[chosen],
                    frames,
                    bench,
                    target,
                    max_bench_s,
                    met=res.met,
                    order=order,
                    **meta,
                )  # fmt: skip
            )
    return families


def _family(
    names: tuple[str, ...],
    cov: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    theta: np.ndarray,
    frames: int,
    bench_s: float,
    target: np.ndarray | None,
    max_bench_s: float | None,
    met: bool | None = None,
    **meta: Any,
) -> dict[str, Any]:
    """A candidate design as the selection compares them: σ, σ/target, bench time, met.

    `met` is the greedy's own verdict; None (a fixed shape): every σ within the target.
    Either way a design over `max_bench_s` has not met it.
    """
    sigma = _sigma_dict(names, cov)
    s = np.array([sigma[n] for n in names])
    if met is None:
        met = target is None or bool(np.all(s <= target * _MET))
    met = met and (max_bench_s is None or bench_s <= max_bench_s)
    if target is None:
        ratio = s
    else:
        finite = np.isfinite(target)
        ratio = np.divide(s, target, out=np.zeros_like(s), where=finite)
    return {**meta, "frames": frames, "x": x, "y": y, "theta": theta, "covariance": cov,
            "sigma": sigma, "sigma_over_target": ratio, "met": met, "bench_s": bench_s,
            "points": int(np.size(x))}  # fmt: skip


def _weights(names: tuple[str, ...], target: np.ndarray | None, reference: Design) -> np.ndarray:
    """A-criterion weights 1/σ_j² of the target (or of the reference design's σ)."""
    ref = reference.sigma
    scale = np.array([ref[n] for n in names])
    if target is not None:
        scale = np.where(np.isfinite(target), target, np.inf)
    with np.errstate(divide="ignore"):
        return np.where(np.isfinite(scale) & (scale > 0), 1.0 / scale**2, 0.0)


def _count_search(
    family: Any,
    n_min: int,
    n_reference: int,
    reference: Design,
    target: np.ndarray | None,
    n_points: int | None,
    max_points: int | None,
    max_bench_s: float | None,
    step: Any,
) -> dict[str, Any] | None:
    """A fixed-shape family (poses as a function of their count N): N = n_points; or the
    fewest N meeting the target (σ ∝ 1/√N from the reference's count); or the most that
    fit max_bench_s. None when the shape is not reachable."""
    if n_points is not None:
        return family(n_points) if n_points >= n_min else None
    cap = max_points if max_points is not None else 20 * n_reference

    def most_that_fit() -> dict[str, Any] | None:
        lo, hi = n_min, cap
        if (f := family(lo)) is None or f["bench_s"] > max_bench_s:
            return f
        while lo < hi:
            mid = (lo + hi + 1) // 2
            g = family(mid)
            if g is None:
                return None
            if g["bench_s"] <= max_bench_s:
                lo, f = mid, g
            else:
                hi = mid - 1
        return f

    if target is None:  # budget only: the most points that fit
        return most_that_fit()
    ref = np.array(list(reference.sigma.values()))
    need = float(np.max(np.where(np.isfinite(target), (ref / target) ** 2, 0.0)))
    n = min(cap, max(n_min, int(math.floor(n_reference * need * 0.98))))
    best = None
    while n <= cap:
        f = family(n)
        if f is None:
            return None
        best = f
        if f["met"]:
            return f
        if max_bench_s is not None and f["bench_s"] > max_bench_s:
            return most_that_fit()
        n += step(n)
    return best


# --- what no design can beat -------------------------------------------------------------------


def camera_frames_within(bench_s: float, timing: BenchTiming | None = None) -> int:
    """The most camera frames `bench_s` seconds hold at the camera's rate (no move, no settle).

    A frame every `timing.frame_period_s` (1/7.5 s): the count no sequence within the
    budget can exceed, settled or taken during continuous motion.
    """
    timing = timing or BenchTiming()
    if not (bench_s >= 0 and math.isfinite(bench_s)):
        raise ValueError(f"bench_s must be finite and >= 0, got {bench_s}")
    return int(math.floor(bench_s / timing.frame_period_s + 1e-9)) + 1


def sigma_floor(
    method: str,
    prior: KinematicParameters,
    camera: CameraParameters,
    noise: NoiseModel = DESIGN_NOISE,
    *,
    frames: int,
    limits: JointLimits | None = None,
    target_px: tuple[float, float] = IMAGE_CENTRE_PX,
) -> dict[str, float]:
    """A lower bound on each parameter's σ for every design of `frames` camera frames in all.

    For F = Σ_i F_i, (F⁻¹)_jj ≥ 1/F_jj; a measurement of k frames has at most k times
    the information of the best one-frame measurement (its image covariance
    A + B/k ⪰ (A + B)/k), and a frame taken during motion no more than a settled one.
    So σ_j ≥ 1/√(frames · max_i F_i,jj), the max over a dense candidate grid
    (self: Θ every 0.5°; classical: 33 × 25 image points × 72 Θ levels, within
    `limits` and the field). Nothing is assumed about the poses, their count or order.
    """
    if frames < 1:
        raise ValueError(f"frames must be >= 1, got {frames}")
    if method == "self":
        names: tuple[str, ...] = SELF_PARAMETER_NAMES
        x, y, t = self_calibration_candidates(
            prior, camera, target_px=target_px, limits=limits, step=math.radians(0.5)
        )
        whitened = self_calibration_information(x, y, t, prior, camera, noise, 1)
    elif method == "classical":
        names = CLASSICAL_PARAMETER_NAMES
        x, y, t = classical_candidates(prior, camera, theta_levels=72, limits=limits)
        whitened = classical_information(x, y, t, prior, camera, noise, 1)
    else:
        raise ValueError(f"method must be 'self' or 'classical', got {method!r}")
    per_point = np.einsum("kip,kip->kp", whitened, whitened)[:, : len(names)]
    most = per_point.max(axis=0)
    with np.errstate(divide="ignore"):
        floor = 1.0 / np.sqrt(frames * most)
    return {n: float(f) for n, f in zip(names, floor, strict=True)}


def _budget_floor(
    method: str,
    prior: KinematicParameters,
    camera: CameraParameters,
    noise: NoiseModel,
    timing: BenchTiming,
    limits: JointLimits | None,
    target_px: tuple[float, float],
    names: tuple[str, ...],
    target: np.ndarray | None,
    max_bench_s: float | None,
    error: DesignError,
) -> DesignError:
    """`error`, told when the bench budget alone (camera frames) excludes the target."""
    if target is None or max_bench_s is None:
        return error
    frames = camera_frames_within(max_bench_s, timing)
    floor = sigma_floor(
        method, prior, camera, noise, frames=frames, limits=limits, target_px=target_px
    )
    below = [
        f"{n} >= {_describe(n, floor[n])}"
        for n, t in zip(names, target, strict=True)
        if math.isfinite(t) and floor[n] > t * _MET
    ]
    if not below:
        return error
    return DesignError(
        f"{error}. No design can meet it within {max_bench_s:g} bench s: the camera takes at "
        f"most {frames} frames in that time, and with {frames} frames every design has "
        + ", ".join(below),
        error.best_sigma,
        error.points,
        floor,
    )


# --- self-calibration -------------------------------------------------------------------------


def _sweep(_timing: BenchTiming, _frames: int):
    """Visiting order of self-calibration poses: increasing Θ, one sweep."""

    def arrange(x: np.ndarray, y: np.ndarray, t: np.ndarray, order: np.ndarray) -> np.ndarray:
        return order[np.argsort(t[order], kind="stable")]

    return arrange
