"""The self-calibration's collection (paper §II-B) against a `Rig` (no ROS import).

For each Θ_n the tool tip is servoed to the fixed image point moving X and Y and
the joints are recorded; with a predictor (the one-step servo) each pose is one
predicted move and one settled frame, pipelined on a rig that can.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import partial
from typing import Any

import numpy as np

from xyt_core.protocol.rig import (
    ApproachingRig,
    Cancelled,
    CentroidSample,
    Joints,
    PendingSample,
    ProcedureError,
    Progress,
    Recorder,
    Rig,
    _check_cancel,
    _no_progress,
    measure_found,
    pipelined,
)
from xyt_core.protocol.servo import (
    CirclePredictor,
    PosePredictor,
    ServoConfig,
    ServoController,
    ServoFailed,
    correct_servo_residuals,
)

__all__ = [
    "collect_self_calibration",
]


#: a re-seated pose further than this many servo tolerances off target has failed
RESEAT_LIMIT = 10.0


# -- self-calibration (II-B) ---------------------------------------------------------------


@dataclass
class SelfCollection:
    """Servoed poses: joints recorded with the tool tip at the fixed image point."""

    x: list[float] = field(default_factory=list)
    y: list[float] = field(default_factory=list)
    theta: list[float] = field(default_factory=list)
    u: list[float] = field(default_factory=list)
    v: list[float] = field(default_factory=list)
    servo_error: list[float] = field(default_factory=list)
    iterations: list[int] = field(default_factory=list)
    failed: list[tuple[int, float, str]] = field(default_factory=list)  # pose, theta, reason
    jacobian: np.ndarray | None = None
    frames: list[int] = field(default_factory=list)  # settled frames taken per kept pose

    @property
    def frames_per_pose(self) -> float:
        """Mean settled frames per kept pose (NaN before the first)."""
        return float(np.mean(self.frames)) if self.frames else math.nan

    def __len__(self) -> int:
        return len(self.x)


def collect_self_calibration(
    rig: Rig,
    thetas: Sequence[float],
    target: tuple[float, float],
    start: tuple[float, float],
    recorder: Recorder,
    *,
    servo: ServoConfig | None = None,
    jacobian: np.ndarray | None = None,
    max_failed_fraction: float = 0.1,
    reseat: bool = True,
    progress: Progress = _no_progress,
    predictor: PosePredictor | CirclePredictor | None = None,
) -> SelfCollection:
    """For each Theta_n: servo the tool tip to `target` (px) moving X, Y; record the joints.

    With a `predictor` (one-step servo), each pose is one move to the predicted joints
    and one settled frame, kept when within `servo.accept_px` of the target, else one
    Newton move and frame more (up to `servo.max_iterations` frames): see
    `_one_step_pose`. `start` and `reseat` are then unused; `jacobian` defaults to the
    predictor's.

    `start` (m) is the X, Y to begin from at Theta_0; each next pose starts from the
    previous pose's joints. A pose that does not converge is reported in `failed`
    (not kept); more than `max_failed_fraction` of failed poses ends the sequence.

    With `reseat` (default), once the servo has converged the stages approach its
    final Newton target afresh (`rig.approach` on an `ApproachingRig`) and that frame
    is recorded. The servo stops on the first frame within the tolerance, so the
    positioning error of the move before it (which the encoders do not see) is
    selected to cancel the servo's own lag: recorded as is, it biased L by +0.03 µm
    (3 σ) on the simulator. The fresh move's error is independent of that choice;
    what the recorded frame still shows off target is corrected before
    identification (`servo.servoed_joints`), so it may exceed the tolerance.
    """
    config = servo or ServoConfig()
    if predictor is not None and jacobian is None:
        jacobian = predictor.jacobian
    out = SelfCollection(jacobian=None if jacobian is None else np.array(jacobian, dtype=float))
    x, y = start
    total = len(thetas)
    allowed = max(1, int(max_failed_fraction * total))
    if predictor is not None:
        _one_step_sequence(rig, thetas, target, recorder, config, predictor, out, allowed, progress)
        return out
    for n, theta in enumerate(thetas):
        _check_cancel(rig)
        rig.move(x, y, float(theta))
        ctl = ServoController(target[0], target[1], config, jacobian=out.jacobian)
        try:
            while True:
                _check_cancel(rig)
                centroid, joints = measure_found(
                    rig, f"while servoing pose {n} (theta {math.degrees(theta):.1f} deg)"
                )
                step = ctl.update(centroid.u, centroid.v, joints.x, joints.y)
                progress(
                    done=n,
                    total=total,
                    stage="servo",
                    servo_iterations=step.iteration,
                    servo_error=step.error_px,
                )
                if step.converged:
                    break
                rig.move(step.x, step.y, float(theta))
            out.jacobian = ctl.jacobian
            error_px = step.error_px
            if reseat and out.jacobian is not None:
                # the Newton target: where the converged frame says the tip is on target
                (x_on,), (y_on,) = correct_servo_residuals(
                    [joints.x], [joints.y], [centroid.u], [centroid.v], target, out.jacobian
                )
                approach = rig.approach if isinstance(rig, ApproachingRig) else rig.move
                approach(float(x_on), float(y_on), float(theta))
                centroid, joints = measure_found(
                    rig, f"after re-seating pose {n} (theta {math.degrees(theta):.1f} deg)"
                )
                error_px = math.hypot(centroid.u - target[0], centroid.v - target[1])
                if error_px > RESEAT_LIMIT * config.tolerance_px:
                    raise ServoFailed(
                        f"re-seated {error_px:.2f} px off the target (converged within "
                        f"{step.error_px:.2f} px): the stages did not return to the pose",
                        step.iteration,
                        error_px,
                    )
        except ServoFailed as exc:
            out.failed.append((n, float(theta), exc.reason))
            if len(out.failed) > allowed:
                reasons = "; ".join(f"pose {p}: {r}" for p, _, r in out.failed[-3:])
                raise ProcedureError(
                    f"visual servo failed at {len(out.failed)} of {n + 1} poses "
                    f"(more than {allowed} allowed): {reasons}"
                ) from exc
            if ctl.jacobian is not None and out.jacobian is None:
                out.jacobian = ctl.jacobian
            continue
        recorder.record(n, 0, joints, centroid, servo_error=error_px)
        out.x.append(joints.x)
        out.y.append(joints.y)
        out.theta.append(joints.theta)
        out.u.append(centroid.u)
        out.v.append(centroid.v)
        out.servo_error.append(error_px)
        out.iterations.append(step.iteration)
        out.frames.append(step.iteration + (1 if reseat and out.jacobian is not None else 0))
        x, y = joints.x, joints.y
        progress(
            done=n + 1,
            total=total,
            stage="servo",
            servo_iterations=step.iteration,
            servo_error=error_px,
        )
    return out


def _one_step_pose(
    rig: Rig,
    n: int,
    theta: float,
    target: tuple[float, float],
    config: ServoConfig,
    predictor: PosePredictor | CirclePredictor,
    jacobian: np.ndarray,
    first: tuple[CentroidSample, Joints] | None = None,
) -> tuple[CentroidSample, Joints, int]:
    """One self-calibration pose by the one-step servo: (centroid, joints, frames taken).

    Move to the predictor's joints, take a settled frame; within `config.accept_px` of
    the target it is kept (no selection on the positioning error: the move did not
    depend on it, and the residual is corrected before identification). Otherwise a
    Newton move q + J⁻¹(w* − w) and a fresh frame, kept on the same test, up to
    `config.max_iterations` frames (ServoFailed). The predictor learns the
    residual-corrected joints.

    `first`: the frame a pipelined rig already took after the move to the predicted
    joints (`_one_step_pipelined`); found, the servo goes on from it; not found, the
    pose is done afresh on the sequential path (that frame counted).
    """
    where = f"pose {n} (theta {math.degrees(theta):.1f} deg)"
    if first is not None and not first[0].found:
        centroid, joints, frames = _one_step_pose(
            rig, n, theta, target, config, predictor, jacobian
        )
        return centroid, joints, frames + 1
    if first is None:
        x, y = predictor.predict(theta)
        rig.move(x, y, theta)
    frames = 0
    while True:
        if first is not None:  # taken already: kept even once the goal is cancelled
            (centroid, joints), first = first, None
        else:
            _check_cancel(rig)
            centroid, joints = measure_found(rig, f"at one-step {where}")
        frames += 1
        error = math.hypot(centroid.u - target[0], centroid.v - target[1])
        (x_on,), (y_on,) = correct_servo_residuals(
            [joints.x], [joints.y], [centroid.u], [centroid.v], target, jacobian
        )
        if error <= config.accept_px:
            predictor.learn(theta, float(x_on), float(y_on))
            return centroid, joints, frames
        if frames >= config.max_iterations:
            raise ServoFailed(
                f"one-step servo still {error:.2f} px off the target after {frames} frames "
                f"(accepting {config.accept_px} px)",
                frames,
                error,
            )
        step = np.array([x_on - joints.x, y_on - joints.y])
        norm = float(np.linalg.norm(step))
        if norm > config.max_step_m:
            step *= config.max_step_m / norm
        rig.move(joints.x + float(step[0]), joints.y + float(step[1]), theta)


def _one_step_sequential(
    rig: Rig,
    thetas: Sequence[float],
    target: tuple[float, float],
    config: ServoConfig,
    predictor: PosePredictor | CirclePredictor,
    jacobian: np.ndarray,
) -> Any:
    """(n, theta, finish) per pose: `finish()` moves there and servoes (`_one_step_pose`)."""
    for n, theta in enumerate(thetas):
        _check_cancel(rig)
        yield (
            n,
            float(theta),
            partial(_one_step_pose, rig, n, float(theta), target, config, predictor, jacobian),
        )


def _one_step_pipelined(
    rig: Rig,
    thetas: Sequence[float],
    target: tuple[float, float],
    config: ServoConfig,
    predictor: PosePredictor | CirclePredictor,
    jacobian: np.ndarray,
) -> Any:
    """(n, theta, finish) per pose, in order, with pose n+1's frame taken before pose n's
    `finish()` (resolve its centroid; off target or not found: `_one_step_pose` goes on
    sequentially). The move to pose n+1 is predicted before pose n is learned; while the
    predictor is not `ready` (a circle fitted on line from the first poses), each pose is
    done sequentially, after the one pending."""
    pending: tuple[int, float, PendingSample] | None = None
    sequential = partial(_one_step_pose, rig, target=target, config=config,
                         predictor=predictor, jacobian=jacobian)  # fmt: skip

    def finisher(n: int, theta: float, frame: PendingSample) -> Callable[[], Any]:
        def finish() -> tuple[CentroidSample, Joints, int]:
            return _one_step_pose(
                rig, n, theta, target, config, predictor, jacobian, first=rig.resolve(frame)
            )

        return finish

    try:
        for n, theta in enumerate(thetas):
            _check_cancel(rig)
            if not predictor.ready:
                if pending is not None:
                    yield pending[0], pending[1], finisher(*pending)
                    pending = None
                if not predictor.ready:
                    yield n, float(theta), partial(sequential, n=n, theta=float(theta))
                    continue
            x, y = predictor.predict(float(theta))
            rig.move(x, y, float(theta))
            frame = rig.capture()
            if pending is not None:
                yield pending[0], pending[1], finisher(*pending)
            pending = (n, float(theta), frame)
    except Cancelled:
        if pending is not None:  # its frame is taken: measure it if its centroid is in
            yield pending[0], pending[1], finisher(*pending)
        raise
    if pending is not None:
        yield pending[0], pending[1], finisher(*pending)


def _one_step_sequence(
    rig: Rig,
    thetas: Sequence[float],
    target: tuple[float, float],
    recorder: Recorder,
    config: ServoConfig,
    predictor: PosePredictor | CirclePredictor,
    out: SelfCollection,
    allowed: int,
    progress: Progress,
) -> None:
    """collect_self_calibration's loop with the one-step servo (fills `out`).

    On a `pipelined` rig the next pose's move starts once this pose's frame is taken;
    its centroid is resolved after that move (`_one_step_pipelined`)."""
    assert out.jacobian is not None
    total = len(thetas)
    if pipelined(rig):
        poses = _one_step_pipelined(rig, thetas, target, config, predictor, out.jacobian)
    else:
        poses = _one_step_sequential(rig, thetas, target, config, predictor, out.jacobian)
    for n, theta, finish in poses:
        try:
            centroid, joints, frames = finish()
        except ServoFailed as exc:
            out.failed.append((n, float(theta), exc.reason))
            if len(out.failed) > allowed:
                reasons = "; ".join(f"pose {p}: {r}" for p, _, r in out.failed[-3:])
                raise ProcedureError(
                    f"visual servo failed at {len(out.failed)} of {n + 1} poses "
                    f"(more than {allowed} allowed): {reasons}"
                ) from exc
            continue
        error_px = math.hypot(centroid.u - target[0], centroid.v - target[1])
        recorder.record(n, 0, joints, centroid, servo_error=error_px)
        out.x.append(joints.x)
        out.y.append(joints.y)
        out.theta.append(joints.theta)
        out.u.append(centroid.u)
        out.v.append(centroid.v)
        out.servo_error.append(error_px)
        out.iterations.append(frames)
        out.frames.append(frames)
        progress(
            done=n + 1, total=total, stage="servo", servo_iterations=frames, servo_error=error_px
        )
