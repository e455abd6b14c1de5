"""Resuming an interrupted sequence from its dataset (no ROS).

A sequence's dataset is on disk as it is collected, so after a crash, a cancel
or a lost driver the samples already taken are there. `plan_resume` compares
them with the planned sequence: what was collected is kept (and copied first
into the resumed run's dataset), only the rest is collected again, and the
servo starts where the interrupted run stopped. Self-calibration poses are
matched by their Θ (the sequence's one free variable, eq. 2), classical
measurements by their place in the trajectory (pose = square, cycle = place
along it). A dataset taken for another servo target is refused: its poses
would not be on the same circle.

`resume_self` / `resume_classical` are what a run uses: the plan, refused
(`ResumeError`) unless the dataset holds samples of the method, every one of them
at a planned pose (same Θ; classical: same place and joints), and something is
left to collect. `read_resume_dataset` reads the dataset through the data roots.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from xyt_core.protocol.sequences import JointPose
from xyt_core.protocol.servo import TARGET_U_KEY, TARGET_V_KEY
from xyt_core.records.data_roots import DataPathError, DataRoots
from xyt_core.records.dataset import Dataset, DatasetError, read_dataset
from xyt_core.records.text import bounded, bounded_path

#: Θ values closer than this are the same planned pose [rad] (MCS resolution is 1.7e-8)
THETA_MATCH_RAD = 1e-6
#: servo targets closer than this are the same target [px]
TARGET_MATCH_PX = 1e-6
#: a kept classical measurement's joint readings are at its planned pose within [m, rad]
JOINT_MATCH_M = 2e-6
JOINT_MATCH_RAD = 1e-4


class ResumeError(ValueError):
    """The dataset cannot be resumed as asked (the message says why)."""


@dataclass(frozen=True)
class ResumePlan:
    """What an interrupted run left and what is still to collect."""

    done: Dataset  # the usable samples of the method, in the order collected
    remaining: tuple[int, ...]  # indices into the planned sequence still to collect
    start: tuple[float, float] | None  # X, Y [m] of the last usable pose (servo start)

    @property
    def collected(self) -> int:
        return len(self.done)


def _rows(data: Dataset, method: str) -> Dataset:
    mine = data.sequence == method
    usable = mine & np.isfinite(data.x) & np.isfinite(data.y) & np.isfinite(data.theta)
    if method == "classical":
        usable &= np.isfinite(data.u) & np.isfinite(data.v)
    return data.select(usable)


def plan_self_resume(
    data: Dataset, thetas: Sequence[float], target: tuple[float, float]
) -> ResumePlan:
    """Which of `thetas` [rad] a self-calibration dataset already holds, servoed to `target`."""
    done = _rows(data, "self")
    recorded = data.metadata.get(TARGET_U_KEY), data.metadata.get(TARGET_V_KEY)
    if len(done) and all(recorded):
        try:
            was = (float(recorded[0]), float(recorded[1]))
        except ValueError as exc:
            raise ResumeError(
                bounded(f"the dataset's servo target is not a number: {exc}")
            ) from exc
        if math.dist(was, target) > TARGET_MATCH_PX:
            raise ResumeError(
                f"the dataset was servoed to ({was[0]:.3f}, {was[1]:.3f}) px, not to "
                f"({target[0]:.3f}, {target[1]:.3f}) px: its poses are not on this circle"
            )
    planned = np.asarray(thetas, dtype=float)
    have = np.zeros(planned.size, dtype=bool)
    for theta in done.theta:
        near = np.abs(planned - theta) < THETA_MATCH_RAD
        have |= near
    if len(done) and not have.any():
        raise ResumeError("none of the dataset's self-calibration poses is in the planned sequence")
    start = (float(done.x[-1]), float(done.y[-1])) if len(done) else None
    return ResumePlan(done, tuple(int(i) for i in np.flatnonzero(~have)), start)


def plan_classical_resume(data: Dataset, places: Sequence[tuple[int, int]]) -> ResumePlan:
    """Which planned (pose, cycle) places of the classical trajectory a dataset holds."""
    done = _rows(data, "classical")
    seen = {(int(p), int(c)) for p, c in zip(done.pose, done.cycle, strict=True)}
    remaining = tuple(i for i, place in enumerate(places) if tuple(place) not in seen)
    if len(done) and len(remaining) == len(places):
        raise ResumeError("none of the dataset's classical measurements is in the planned sequence")
    start = (float(done.x[-1]), float(done.y[-1])) if len(done) else None
    return ResumePlan(done, remaining, start)


# -- what a run uses ---------------------------------------------------------------------------


def read_resume_dataset(roots: DataRoots, requested: str) -> Dataset:
    """The dataset at `requested` (relative: in the sessions root), read inside the roots.

    ResumeError (its message says why) for a path outside the roots, a missing or
    non-regular file, or a malformed dataset.
    """
    try:
        path = roots.resolve(requested, root="sessions" if "sessions" in roots.roots else None)
        return read_dataset(path, roots)
    except (DataPathError, DatasetError) as exc:
        raise ResumeError(bounded(f"resume dataset: {exc}")) from exc


def _of_method(data: Dataset, method: str) -> None:
    if not len(_rows(data, method)):
        names = ", ".join(bounded(n, 20) for n in data.sequences[:8]) or "none"
        raise ResumeError(
            bounded(
                f"{bounded_path(data.path) if data.path else 'the dataset'} holds no "
                f"{method} samples to resume (its sequences: {names})"
            )
        )


def _something_left(plan: ResumePlan, total: int, what: str) -> ResumePlan:
    if not plan.remaining:
        raise ResumeError(
            f"nothing to resume: the dataset already holds all {total} planned {what} "
            "(identify it with the identify_dataset action)"
        )
    return plan


def resume_self(data: Dataset, thetas: Sequence[float], target: tuple[float, float]) -> ResumePlan:
    """`plan_self_resume`, refused unless every kept pose is a planned Θ and some remain."""
    _of_method(data, "self")
    plan = plan_self_resume(data, thetas, target)
    planned = np.asarray(thetas, dtype=float)
    stray = [t for t in plan.done.theta if not np.any(np.abs(planned - t) < THETA_MATCH_RAD)]
    if stray:
        raise ResumeError(
            f"{len(stray)} of the dataset's {plan.collected} poses (first at Θ "
            f"{math.degrees(stray[0]):.4f}°) are not in the planned sequence: resume with "
            "the interrupted goal's poses, theta_step and theta_start"
        )
    return _something_left(plan, planned.size, "poses")


def resume_classical(data: Dataset, poses: Sequence[JointPose]) -> ResumePlan:
    """`plan_classical_resume`, refused unless each kept measurement is at its planned joints."""
    _of_method(data, "classical")
    plan = plan_classical_resume(data, [(p.pose, p.cycle) for p in poses])
    where = {(p.pose, p.cycle): p for p in poses}
    done = plan.done
    for x, y, theta, square, along in zip(
        done.x, done.y, done.theta, done.pose, done.cycle, strict=True
    ):
        p = where.get((int(square), int(along)))
        if (
            p is None
            or max(abs(x - p.x), abs(y - p.y)) > JOINT_MATCH_M
            or abs(theta - p.theta) > JOINT_MATCH_RAD
        ):
            raise ResumeError(
                f"the dataset's measurement {int(along)} of square {int(square)} is not at "
                "the planned trajectory's pose: resume with the interrupted goal's squares, "
                "measurements and side"
            )
    return _something_left(plan, len(poses), "measurements")
