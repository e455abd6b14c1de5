"""Optimal experiment design: the fewest bench seconds for a requested uncertainty.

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
from typing import Any

import numpy as np

from xyt_core.design.bench_time import BenchTiming
from xyt_core.design.candidates import (
    _TWO_PI,
    _field_box,
    classical_candidates,
    self_calibration_candidates,
)
from xyt_core.design.information import (
    DESIGN_NOISE,
    SIM_CAMERA_CENTROID_SIGMA_PX,
    classical_information,
    covariance_from_information,
    predict_classical,
    predict_self_calibration,
    self_calibration_information,
)
from xyt_core.design.result import Design
from xyt_core.design.search import (
    _budget_floor,
    _check_common,
    _count_search,
    _family,
    _pick,
    _run_families,
    _sweep,
    _targets,
    _weights,
)
from xyt_core.identification.costs import CLASSICAL_PARAMETER_NAMES, SELF_PARAMETER_NAMES
from xyt_core.model.kinematics import (
    CameraParameters,
    JointLimits,
    KinematicParameters,
    joints_for_image_point,
    robot_to_image,
    tool_tip_position,
)
from xyt_core.model.paper import (
    CLASSICAL_MEASUREMENTS,
    IMAGE_CENTRE_PX,
    SELF_CALIBRATION_POSES,
    SELF_CALIBRATION_STEP_RAD,
)
from xyt_core.protocol.sequences import classical_poses, self_calibration_poses
from xyt_core.protocol.synthetic import NoiseModel

__all__ = [
    "BenchTiming",
    "DESIGN_NOISE",
    "SIM_CAMERA_CENTROID_SIGMA_PX",
    "classical_information",
    "design_classical",
    "design_self_calibration",
    "paper_classical_design",
    "paper_self_calibration_design",
    "predict_classical",
    "predict_self_calibration",
    "self_calibration_information",
]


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
        info = self_calibration_information(x, y, theta, prior, camera, noise, frames)
        return _in_order(SELF_PARAMETER_NAMES, info, 3, (x, y, theta), n, frames, timing,
                         target, max_bench_s, "evenly spaced")  # fmt: skip

    return _count_search(family, 3, len(reference), reference, target, n_points, max_points,
                         max_bench_s, step=lambda n: 1)  # fmt: skip


def _in_order(
    names: tuple[str, ...],
    information: np.ndarray,
    p: int,
    joints: tuple[np.ndarray, np.ndarray, np.ndarray],
    n: int,
    frames: int,
    timing: BenchTiming,
    target: np.ndarray | None,
    max_bench_s: float | None,
    shape: str,
) -> dict[str, Any] | None:
    """A family of `n` poses measured in the order given: its covariance (`p`
    parameters' information), bench seconds and `_family` record."""
    x, y, theta = joints
    cov = covariance_from_information(information, p)
    bench = timing.sequence_s(x, y, theta, frames)
    return _family(
        names, cov, x, y, theta, frames, bench, target, max_bench_s,
        order=list(range(n)), shape=shape,
    )  # fmt: skip


def paper_self_calibration_design(
    prior: KinematicParameters,
    camera: CameraParameters,
    noise: NoiseModel = DESIGN_NOISE,
    timing: BenchTiming | None = None,
    *,
    target_px: tuple[float, float] = IMAGE_CENTRE_PX,
    poses: int = SELF_CALIBRATION_POSES,
    step: float = SELF_CALIBRATION_STEP_RAD,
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
    measurements: int = CLASSICAL_MEASUREMENTS,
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
        info = classical_information(x, y, theta, prior, camera, noise, frames)
        return _in_order(CLASSICAL_PARAMETER_NAMES, info, 6, (x, y, theta), n, frames, timing,
                         target, max_bench_s, "paper squares")  # fmt: skip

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
    min_thetas: int = 0,
) -> Design:
    """Classical measurement points reaching `target_sigma` (γ, L, τ, ζ, u0, v0) in the least time.

    Or, with `n_points`, the best design of that many points. Candidates:
    ``classical_candidates`` (image grid × K Θ levels, each used once) for each K in
    `theta_levels_options`; greedy `criterion`; the cheapest family (K, frames) by
    `timing`. Points are visited level by level in rows of +X (one pre-move per row).
    `min_thetas`: only designs with at least that many distinct Θ (the extended error
    model needs ``extended_basis.MIN_EXTENDED_THETAS``): smaller K are left out (K =
    `min_thetas` and 1.5 times it when none is left), and so are the paper squares if
    they have fewer. Raises DesignError (best_sigma) when no reachable design meets the
    target.
    """
    _check_common(criterion, target_sigma, n_points, max_bench_s)
    theta_levels_options = tuple(k for k in theta_levels_options if k >= min_thetas) or (
        min_thetas,
        (3 * min_thetas) // 2,
    )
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
        if squares is not None and len(np.unique(squares["theta"])) >= min_thetas:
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
