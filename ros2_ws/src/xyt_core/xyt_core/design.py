"""Optimal experiment design: the fewest bench seconds for a requested uncertainty (issue 13).

From a prior model (nominal or last calibration: ``KinematicParameters`` +
``CameraParameters``) and a noise model, the Fisher information of the identified
parameters is predicted for any candidate set of poses, and poses are chosen
greedily (sequential D- or A-optimal design, each candidate used at most once)
until every parameter reaches its requested σ, or a requested count is reached.

* **Self-calibration** (§II-B, eq. 2): a pose is a Θ value; its joints are the
  prior's inverse kinematics putting the tool tip on the fixed image point.
* **Classical calibration** (§II-C, eq. 3): a measurement is (X, Y, Θ) with the
  tool tip inside the camera's field; parameters γ, L, τ, ζ, u0, v0 with λ known.

The predicted covariance (``design_information``: Fisher information, the Cramér–Rao
bound the least-squares identification attains) and the bench time
(``bench_time.BenchTiming``) live in their own modules; both are re-exported here.

Design families compete: the greedy selection (for the classical method with 3, 4
or 6 Θ levels), and fixed shapes scaled in count (self: N poses evenly over one
turn, the D-optimal shape; classical: the paper's five squares, whose monotone tour
is quick), each with 1 or 2 frames per measurement. With a target σ the cheapest
family meeting it is returned; with a count (`n_points`) or a time budget only
(`max_bench_s`) the most precise (least Σ (σ_j / σ_preset,j)²). ``DesignError``
(with ``best_sigma``) refuses a σ that no reachable design (within the budgets)
meets, before anything moves. The paper's protocols are presets
(``paper_self_calibration_design``, ``paper_classical_design``) whose σ is predicted
the same way, so ``sigma_ratio`` compares a design with them.

A bound worth knowing: ∂w/∂L is a unit vector over λ at every classical point, so
σ_L ≥ s λ / √N for any design (s the per-axis image noise); the paper's 1081 points
sit on it, and no design with fewer settled points matches their σ_L. ``sigma_floor``
generalises it to every parameter and to any design of N camera frames, settled or
taken on the fly, and ``camera_frames_within`` says how many frames a bench budget
holds at the camera's rate: a target below the floor is refused as physics, not as a
shortfall of the search (the message says so). No ROS import.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from xyt_core.bench_time import BenchTiming
from xyt_core.costs import CLASSICAL_PARAMETER_NAMES, SELF_PARAMETER_NAMES
from xyt_core.design_information import (
    DESIGN_NOISE,
    SIM_CAMERA_CENTROID_SIGMA_PX,
    classical_information,
    covariance_from_information,
    predict_classical,
    predict_self_calibration,
    self_calibration_information,
)
from xyt_core.kinematics import (
    CameraParameters,
    JointLimits,
    KinematicParameters,
    joints_for_image_point,
    robot_to_image,
    tool_tip_position,
)
from xyt_core.sequences import JointPose, classical_poses, self_calibration_poses
from xyt_core.synthetic import (
    IMAGE_CENTRE_PX,
    IMAGE_HEIGHT_PX,
    IMAGE_WIDTH_PX,
    SPHERE_DIAMETER_M,
    NoiseModel,
)

__all__ = [
    "BenchTiming",
    "DESIGN_NOISE",
    "Design",
    "DesignError",
    "SIM_CAMERA_CENTROID_SIGMA_PX",
    "classical_candidates",
    "classical_information",
    "design_classical",
    "design_self_calibration",
    "paper_classical_design",
    "paper_self_calibration_design",
    "predict_classical",
    "predict_self_calibration",
    "self_calibration_candidates",
    "self_calibration_information",
    "camera_frames_within",
    "sigma_floor",
    "sigma_ratio",
]

#: Margin [px] kept between the sphere's edge and the image border (prior model error).
FIELD_MARGIN_PX = 10.0
_UNITS = {"gamma": "rad", "length": "m", "tau": "rad", "zeta": "rad", "u0": "px", "v0": "px"}
_TWO_PI = 2.0 * math.pi
#: a σ within this factor of its target meets it (rounding)
_MET = 1.0 + 1e-9


class DesignError(ValueError):
    """No reachable design meets the requested σ; `best_sigma` is the best achievable.

    `floor`: when the bench budget alone excludes the target, ``sigma_floor`` of the
    frames the budget holds (empty otherwise).
    """

    def __init__(
        self,
        message: str,
        best_sigma: Mapping[str, float],
        points: int,
        floor: Mapping[str, float] | None = None,
    ) -> None:
        super().__init__(message)
        self.best_sigma = dict(best_sigma)
        self.points = points
        self.floor = dict(floor or {})


# --- candidates ---------------------------------------------------------------------------------


def _field_box(camera: CameraParameters, margin_px: float) -> tuple[float, float, float, float]:
    radius = SPHERE_DIAMETER_M / 2.0 / float(camera.scale)
    edge = radius + margin_px
    lo_u, hi_u = edge, IMAGE_WIDTH_PX - 1 - edge
    lo_v, hi_v = edge, IMAGE_HEIGHT_PX - 1 - edge
    if not (lo_u < hi_u and lo_v < hi_v):
        raise DesignError(
            f"the sphere ({2 * radius:.0f} px across at lambda = {float(camera.scale) * 1e6:.4f}"
            f" um/px) plus {margin_px} px margins does not fit the "
            f"{IMAGE_WIDTH_PX} x {IMAGE_HEIGHT_PX} px field",
            {},
            0,
        )
    return lo_u, hi_u, lo_v, hi_v


def self_calibration_candidates(
    prior: KinematicParameters,
    camera: CameraParameters,
    *,
    target_px: tuple[float, float] = IMAGE_CENTRE_PX,
    limits: JointLimits | None = None,
    step: float = math.radians(1.0),
    start: float = 0.0,
    margin_px: float = FIELD_MARGIN_PX,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Reachable self-calibration poses (x, y, Θ) [m, rad]: Θ on a grid over one turn.

    Θ = start + k·step in [start, start + 2π), the joints from the prior's inverse
    kinematics for the fixed image point; poses outside `limits` are dropped.
    DesignError if the target is outside the field or no pose is reachable.
    """
    if not (math.isfinite(step) and 0 < step <= math.pi):
        raise ValueError(f"step must be in (0, pi] rad, got {step}")
    lo_u, hi_u, lo_v, hi_v = _field_box(camera, margin_px)
    if not (lo_u <= target_px[0] <= hi_u and lo_v <= target_px[1] <= hi_v):
        raise DesignError(
            f"self-calibration target ({target_px[0]:.1f}, {target_px[1]:.1f}) px puts the "
            f"sphere outside the field: u must be in [{lo_u:.0f}, {hi_u:.0f}], v in "
            f"[{lo_v:.0f}, {hi_v:.0f}] px",
            {},
            0,
        )
    theta = start + step * np.arange(int(math.floor(_TWO_PI / step + 1e-9)))
    x, y = joints_for_image_point(np.asarray(target_px, float), theta, prior, camera)
    x, y = np.asarray(x), np.asarray(y)
    if limits is not None:
        ok = np.asarray(limits.contains(x, y, theta))
        x, y, theta = x[ok], y[ok], theta[ok]
    if theta.size == 0:
        raise DesignError("no self-calibration pose is reachable within the joint limits", {}, 0)
    return x, y, theta


def classical_candidates(
    prior: KinematicParameters,
    camera: CameraParameters,
    *,
    theta_levels: Sequence[float] | int = 3,
    limits: JointLimits | None = None,
    grid: tuple[int, int] = (33, 25),
    margin_px: float = FIELD_MARGIN_PX,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Reachable classical measurements (x, y, Θ): a grid of tool tip image points × Θ levels.

    The image points (grid[0] × grid[1], evenly over the field shrunk by the sphere's
    radius and `margin_px`) are turned into joints by the prior's inverse kinematics
    for each Θ level (an int K: K levels evenly over one turn); outside `limits`
    dropped.
    """
    if isinstance(theta_levels, (int, np.integer)):
        if theta_levels < 1:
            raise ValueError(f"theta_levels must be >= 1, got {theta_levels}")
        levels = _TWO_PI * np.arange(int(theta_levels)) / int(theta_levels)
    else:
        levels = np.asarray(theta_levels, dtype=float)
    if grid[0] < 2 or grid[1] < 2:
        raise ValueError(f"grid must be at least 2 x 2, got {grid}")
    lo_u, hi_u, lo_v, hi_v = _field_box(camera, margin_px)
    uu, vv = np.meshgrid(np.linspace(lo_u, hi_u, grid[0]), np.linspace(lo_v, hi_v, grid[1]))
    w = np.stack([uu.ravel(), vv.ravel()], axis=-1)
    xs, ys, ts = [], [], []
    for level in levels:
        x, y = joints_for_image_point(w, float(level), prior, camera)
        xs.append(x)
        ys.append(y)
        ts.append(np.full(w.shape[0], float(level)))
    x, y, theta = np.concatenate(xs), np.concatenate(ys), np.concatenate(ts)
    if limits is not None:
        ok = np.asarray(limits.contains(x, y, theta))
        x, y, theta = x[ok], y[ok], theta[ok]
    if theta.size == 0:
        raise DesignError("no classical measurement point is reachable within the limits", {}, 0)
    return x, y, theta


# --- the design ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class Design:
    """Poses to measure, in visiting order, with their predicted covariance and bench time.

    x, y, theta: joint targets [m, rad]; u, v: the tool tip's planned image position
    [px] (self: the fixed point); covariance: predicted (names order), SI and px;
    bench_s: BenchTiming's seconds; frames: settled frames per measurement.
    """

    method: str
    label: str
    x: np.ndarray
    y: np.ndarray
    theta: np.ndarray
    u: np.ndarray
    v: np.ndarray
    names: tuple[str, ...]
    covariance: np.ndarray
    frames: int
    bench_s: float
    target_px: tuple[float, float] | None = None
    criterion: str = ""
    notes: tuple[str, ...] = field(default_factory=tuple)

    def __len__(self) -> int:
        return int(self.theta.size)

    @property
    def sigma(self) -> dict[str, float]:
        """Predicted standard deviation per parameter (rad, m, px)."""
        std = np.sqrt(np.clip(np.diag(self.covariance), 0.0, None))
        return {n: float(s) for n, s in zip(self.names, std, strict=True)}

    def poses(self) -> list[JointPose]:
        """The design as JointPose targets (pose: index of its Θ level; cycle: its place)."""
        levels = {t: k for k, t in enumerate(dict.fromkeys(np.round(self.theta, 12).tolist()))}
        out, along = [], {}
        for x, y, t in zip(self.x, self.y, self.theta, strict=True):
            k = levels[round(float(t), 12)]
            out.append(JointPose(float(x), float(y), float(t), k, along.get(k, 0)))
            along[k] = along.get(k, 0) + 1
        return out

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (without the pose list)."""
        return {
            "method": self.method,
            "label": self.label,
            "points": len(self),
            "frames_per_measurement": self.frames,
            "theta_levels": len(set(np.round(self.theta, 12).tolist())),
            "predicted_sigma": self.sigma,
            "units": {n: _UNITS[n] for n in self.names},
            "bench_s": self.bench_s,
            "criterion": self.criterion,
        }


def sigma_ratio(design: Design, reference: Design) -> dict[str, float]:
    """σ of `design` over σ of `reference` (e.g. the paper preset) per parameter; ≤ 1 is better."""
    if design.names != reference.names:
        raise ValueError(f"cannot compare {design.method} with {reference.method} designs")
    ref = reference.sigma
    return {n: s / ref[n] if ref[n] > 0 else math.inf for n, s in design.sigma.items()}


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


def _describe(name: str, value: float) -> str:
    if not math.isfinite(value):
        return "undetermined"
    if name in ("gamma", "tau", "zeta"):
        return f"{value:.3g} rad ({math.degrees(value) * 3600:.3g} arcsec)"
    if name == "length":
        return f"{value:.3g} m ({value * 1e9:.3g} nm)"
    return f"{value:.3g} px"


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


def _sigma_dict(names: tuple[str, ...], cov: np.ndarray) -> dict[str, float]:
    std = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    return {n: float(s) for n, s in zip(names, std, strict=True)}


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


def _uniform_self(
    prior: KinematicParameters,
    camera: CameraParameters,
    noise: NoiseModel,
    timing: BenchTiming,
    target_px: tuple[float, float],
    start: float,
    limits: JointLimits | None,
    frames: int,
    target: np.ndarray | None,
    n_points: int | None,
    max_points: int | None,
    max_bench_s: float | None,
    reference: Design,
) -> dict[str, Any] | None:
    """N poses evenly over one turn (the D-optimal shape: E cos Θ = E sin Θ = E sin 2Θ = 0,
    E cos² = 1/2), N the fewest meeting the target; None when limits exclude a pose."""

    def family(n: int) -> dict[str, Any] | None:
        theta = start + _TWO_PI * np.arange(n) / n
        x, y = joints_for_image_point(np.asarray(target_px, float), theta, prior, camera)
        x, y = np.asarray(x), np.asarray(y)
        if limits is not None and not np.all(limits.contains(x, y, theta)):
            return None
        cov = covariance_from_information(
            self_calibration_information(x, y, theta, prior, camera, noise, frames), 3
        )
        bench = timing.sequence_s(x, y, theta, frames)
        return _family(
            SELF_PARAMETER_NAMES, cov, x, y, theta, frames, bench, target, max_bench_s,
            order=list(range(n)), shape="evenly spaced",
        )  # fmt: skip

    return _count_search(family, 3, len(reference), reference, target, n_points, max_points,
                         max_bench_s, step=lambda n: 1)  # fmt: skip


def paper_self_calibration_design(
    prior: KinematicParameters,
    camera: CameraParameters,
    noise: NoiseModel = DESIGN_NOISE,
    timing: BenchTiming | None = None,
    *,
    target_px: tuple[float, float] = IMAGE_CENTRE_PX,
    poses: int = 72,
    step: float = math.radians(5.0),
    frames: int = 1,
) -> Design:
    """The paper's protocol (72 poses, 5° apart) as a design, with its predicted σ."""
    timing = timing or BenchTiming()
    theta = self_calibration_poses(poses, step)
    x, y = joints_for_image_point(np.asarray(target_px, float), theta, prior, camera)
    cov = covariance_from_information(
        self_calibration_information(x, y, theta, prior, camera, noise, frames), 3
    )
    return Design(
        method="self",
        label="paper preset",
        x=np.asarray(x),
        y=np.asarray(y),
        theta=theta,
        u=np.full(theta.size, float(target_px[0])),
        v=np.full(theta.size, float(target_px[1])),
        names=SELF_PARAMETER_NAMES,
        covariance=cov,
        frames=frames,
        bench_s=timing.sequence_s(x, y, theta, frames),
        target_px=(float(target_px[0]), float(target_px[1])),
        criterion="paper",
    )


def design_self_calibration(
    prior: KinematicParameters,
    camera: CameraParameters,
    noise: NoiseModel = DESIGN_NOISE,
    *,
    target_sigma: Mapping[str, float] | None = None,
    n_points: int | None = None,
    limits: JointLimits | None = None,
    timing: BenchTiming | None = None,
    target_px: tuple[float, float] = IMAGE_CENTRE_PX,
    step: float = math.radians(1.0),
    start: float = 0.0,
    criterion: str = "A",
    frames_options: Sequence[int] = (1, 2),
    max_points: int | None = None,
    max_bench_s: float | None = None,
) -> Design:
    """Self-calibration poses reaching `target_sigma` (γ, L, τ) in the least bench time.

    Or, with `n_points` (or only `max_bench_s`), the most precise design of that many
    poses (that fits). Families: N poses evenly over one turn (the D-optimal shape),
    and a greedy `criterion` selection ("A": Σ σ_j²/target_j², "D": det) from
    ``self_calibration_candidates`` (Θ grid of `step`, each used once); each with
    1 or 2 frames per pose; the cheapest by `timing`. Poses are visited in
    increasing Θ (one sweep). Raises DesignError (best_sigma) when no reachable
    design (within `max_points`, `max_bench_s`) meets the target.
    """
    _check_common(criterion, target_sigma, n_points, max_bench_s)
    names = SELF_PARAMETER_NAMES
    timing = timing or BenchTiming()
    target = _targets(names, target_sigma)
    reference = paper_self_calibration_design(prior, camera, noise, timing, target_px=target_px)
    cands = self_calibration_candidates(
        prior, camera, target_px=target_px, limits=limits, step=step, start=start
    )

    def information(x: np.ndarray, y: np.ndarray, t: np.ndarray, frames: int) -> np.ndarray:
        return self_calibration_information(x, y, t, prior, camera, noise, frames)

    families = _run_families(
        "self", names, 3, [({"shape": "greedy"}, cands)], information, _sweep, timing,
        frames_options, criterion, target, _weights(names, target, reference), n_points,
        max_points, max_bench_s,
    )  # fmt: skip
    for frames in frames_options if n_points is None else (min(frames_options),):
        uniform = _uniform_self(
            prior, camera, noise, timing, target_px, start, limits, frames,
            target, n_points, max_points, max_bench_s, reference,
        )  # fmt: skip
        if uniform is not None:
            families.append(uniform)
    best = _pick("self", names, families, target, n_points, max_points, max_bench_s,
                 reference)  # fmt: skip
    if "error" in best:
        raise _budget_floor("self", prior, camera, noise, timing, limits, target_px, names,
                            target, max_bench_s, best["error"])  # fmt: skip
    return Design(
        method="self",
        label="designed",
        x=best["x"],
        y=best["y"],
        theta=best["theta"],
        u=np.full(best["theta"].size, float(target_px[0])),
        v=np.full(best["theta"].size, float(target_px[1])),
        names=names,
        covariance=best["covariance"],
        frames=best["frames"],
        bench_s=best["bench_s"],
        target_px=(float(target_px[0]), float(target_px[1])),
        criterion=criterion,
        notes=(best.get("shape", "greedy"),),
    )


# --- classical calibration --------------------------------------------------------------------


def paper_classical_design(
    prior: KinematicParameters,
    camera: CameraParameters,
    noise: NoiseModel = DESIGN_NOISE,
    timing: BenchTiming | None = None,
    *,
    measurements: int = 1081,
    frames: int = 1,
) -> Design:
    """The paper's protocol (1081 measurements on five squares) as a design, with its σ."""
    timing = timing or BenchTiming()
    poses = classical_poses(measurements)
    x = np.array([p.x for p in poses])
    y = np.array([p.y for p in poses])
    theta = np.array([p.theta for p in poses])
    cov = covariance_from_information(
        classical_information(x, y, theta, prior, camera, noise, frames), 6
    )
    w = robot_to_image(tool_tip_position(x, y, theta, prior), camera)
    return Design(
        method="classical",
        label="paper preset",
        x=x,
        y=y,
        theta=theta,
        u=w[:, 0],
        v=w[:, 1],
        names=CLASSICAL_PARAMETER_NAMES,
        covariance=cov,
        frames=frames,
        bench_s=timing.sequence_s(x, y, theta, frames),
        criterion="paper",
    )


def _rows(x: np.ndarray, y: np.ndarray, t: np.ndarray, order: np.ndarray, serpentine: bool):
    """Θ levels in increasing order; in each, rows of increasing Y (1 µm bins), +X in each
    row, or alternately −X with `serpentine`."""
    yq = np.round(y[order] / 1e-6)
    tq = np.round(t[order], 9)
    level = np.unique(tq, return_inverse=True)[1]
    row = np.zeros(order.size, dtype=int)
    for k in np.unique(level):
        members = level == k
        row[members] = np.unique(yq[members], return_inverse=True)[1]
    sign = np.where(serpentine & (row % 2 == 1), -1.0, 1.0)
    keys = np.lexsort((sign * x[order], yq, tq))
    return order[keys]


def _nearest(
    timing: BenchTiming, x: np.ndarray, y: np.ndarray, t: np.ndarray, order: np.ndarray
) -> np.ndarray:
    """Θ levels in increasing order; in each, a nearest-neighbour tour by move cost
    (slowest axis, and the pre-move when an axis goes down), from the lowest X + Y."""
    out: list[np.ndarray] = []
    tq = np.round(t[order], 9)
    m = timing.approach_margin_m
    for level in np.unique(tq):
        idx = order[tq == level]
        px, py = x[idx], y[idx]
        left = np.ones(idx.size, dtype=bool)
        k = int(np.argmin(px + py))
        tour = [k]
        left[k] = False
        for _ in range(idx.size - 1):
            dx, dy = px - px[k], py - py[k]
            down = (dx < -timing.hold_m) | (dy < -timing.hold_m)
            travel = np.maximum(np.abs(dx), np.abs(dy)) / timing.velocity_m_s
            if m > 0:
                extra = np.maximum(np.abs(dx) + m, np.abs(dy) + m) / timing.velocity_m_s
                travel = np.where(down, extra + m / timing.velocity_m_s + timing.settle_s, travel)
            travel[~left] = math.inf
            k = int(np.argmin(travel))
            tour.append(k)
            left[k] = False
        out.append(idx[np.array(tour)])
    return np.concatenate(out) if out else order


def _tour(timing: BenchTiming, frames: int):
    """Visiting order of classical points: raster rows, serpentine rows or a nearest-neighbour
    tour per Θ level, whichever BenchTiming says is quickest."""

    def arrange(x: np.ndarray, y: np.ndarray, t: np.ndarray, order: np.ndarray) -> np.ndarray:
        tours = [_rows(x, y, t, order, serpentine) for serpentine in (False, True)]
        tours.append(_nearest(timing, x, y, t, order))
        times = [timing.sequence_s(x[o], y[o], t[o], frames) for o in tours]
        return tours[int(np.argmin(times))]

    return arrange


def _squares_classical(
    prior: KinematicParameters,
    camera: CameraParameters,
    noise: NoiseModel,
    timing: BenchTiming,
    limits: JointLimits | None,
    frames: int,
    target: np.ndarray | None,
    n_points: int | None,
    max_points: int | None,
    max_bench_s: float | None,
    reference: Design,
) -> dict[str, Any] | None:
    """The paper's five squares with N measurements (its monotone tour: small moves, few
    pre-moves), N the fewest meeting the target; None when limits or the field exclude it."""
    lo_u, hi_u, lo_v, hi_v = _field_box(camera, 0.0)

    def family(n: int) -> dict[str, Any] | None:
        poses = classical_poses(n)
        x = np.array([p.x for p in poses])
        y = np.array([p.y for p in poses])
        theta = np.array([p.theta for p in poses])
        if limits is not None and not np.all(limits.contains(x, y, theta)):
            return None
        w = robot_to_image(tool_tip_position(x, y, theta, prior), camera)
        if not (np.all((w[:, 0] >= lo_u) & (w[:, 0] <= hi_u))
                and np.all((w[:, 1] >= lo_v) & (w[:, 1] <= hi_v))):  # fmt: skip
            return None
        cov = covariance_from_information(
            classical_information(x, y, theta, prior, camera, noise, frames), 6
        )
        bench = timing.sequence_s(x, y, theta, frames)
        return _family(
            CLASSICAL_PARAMETER_NAMES, cov, x, y, theta, frames, bench, target, max_bench_s,
            order=list(range(n)), shape="paper squares",
        )  # fmt: skip

    return _count_search(family, 5, len(reference), reference, target, n_points, max_points,
                         max_bench_s, step=lambda n: 1)  # fmt: skip


def design_classical(
    prior: KinematicParameters,
    camera: CameraParameters,
    noise: NoiseModel = DESIGN_NOISE,
    *,
    target_sigma: Mapping[str, float] | None = None,
    n_points: int | None = None,
    limits: JointLimits | None = None,
    timing: BenchTiming | None = None,
    theta_levels_options: Sequence[int] = (3, 4, 6),
    grid: tuple[int, int] = (33, 25),
    criterion: str = "A",
    frames_options: Sequence[int] = (1, 2),
    max_points: int | None = None,
    max_bench_s: float | None = None,
) -> Design:
    """Classical measurement points reaching `target_sigma` (γ, L, τ, ζ, u0, v0) in the least time.

    Or, with `n_points`, the best design of that many points. Candidates:
    ``classical_candidates`` (image grid × K Θ levels, each used once) for each K in
    `theta_levels_options`; greedy `criterion`; the cheapest family (K, frames) by
    `timing`. Points are visited level by level in rows of +X (one pre-move per row).
    Raises DesignError (best_sigma) when no reachable design meets the target.
    """
    _check_common(criterion, target_sigma, n_points, max_bench_s)
    names = CLASSICAL_PARAMETER_NAMES
    timing = timing or BenchTiming()
    target = _targets(names, target_sigma)
    reference = paper_classical_design(prior, camera, noise, timing)
    sets = [
        ({"shape": f"{k} theta levels, greedy"}, classical_candidates(
            prior, camera, theta_levels=k, limits=limits, grid=grid))
        for k in theta_levels_options
    ]  # fmt: skip

    def information(x: np.ndarray, y: np.ndarray, t: np.ndarray, frames: int) -> np.ndarray:
        return classical_information(x, y, t, prior, camera, noise, frames)

    families = _run_families(
        "classical", names, 6, sets, information, _tour, timing, frames_options,
        criterion, target, _weights(names, target, reference), n_points, max_points, max_bench_s,
    )  # fmt: skip
    for frames in frames_options if n_points is None else (min(frames_options),):
        squares = _squares_classical(
            prior, camera, noise, timing, limits, frames, target, n_points, max_points,
            max_bench_s, reference,
        )  # fmt: skip
        if squares is not None:
            families.append(squares)
    best = _pick("classical", names, families, target, n_points, max_points, max_bench_s,
                 reference)  # fmt: skip
    if "error" in best:
        raise _budget_floor("classical", prior, camera, noise, timing, limits,
                            IMAGE_CENTRE_PX, names, target, max_bench_s,
                            best["error"])  # fmt: skip
    w = robot_to_image(tool_tip_position(best["x"], best["y"], best["theta"], prior), camera)
    return Design(
        method="classical",
        label="designed",
        x=best["x"],
        y=best["y"],
        theta=best["theta"],
        u=w[:, 0],
        v=w[:, 1],
        names=names,
        covariance=best["covariance"],
        frames=best["frames"],
        bench_s=best["bench_s"],
        criterion=criterion,
        notes=(best["shape"],),
    )
