"""The data-collection procedures, run against an abstract rig (no ROS import).

`calibration_node` implements `Rig` with the driver's MoveJoints action and the
vision node's centroids; the tests implement it with a synthetic plant. Every
procedure records each sample through a `Recorder` as soon as it is taken (CSV
row + Measurement message), reports progress through a callback, checks for
cancellation between moves, and raises a `ProcedureError` subclass whose message
is the reason the action ends with.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import partial
from typing import Any, Protocol

import numpy as np

from xyt_core.kinematics import (
    CameraParameters,
    JointLimits,
    KinematicParameters,
    UnreachableError,
    image_to_robot,
    joints_for_image_point,
    joints_for_tool_tip,
)
from xyt_core.sequences import (
    JointPose,
    RobotFrameLocation,
    RobotFrameProbe,
    ScalePath,
    ValidationPlan,
    locate_robot_frame,
)
from xyt_core.servo import (
    PosePredictor,
    ServoConfig,
    ServoController,
    ServoFailed,
    correct_servo_residuals,
)
from xyt_core.uncertainty import centroid_noise_sigma

__all__ = [
    "Cancelled",
    "CentroidSample",
    "Joints",
    "MoveFailed",
    "NoiseFloor",
    "PendingSample",
    "ProcedureError",
    "Recorder",
    "Rig",
    "SphereLost",
    "Unreachable",
    "VisionTimeout",
    "collect_classical",
    "collect_scale",
    "collect_self_calibration",
    "collect_validation",
    "jacobian_from_increments",
    "locate_frame",
    "measure_noise_floor",
    "pipelined",
    "UnidirectionalRig",
    "zeta_from_jacobian",
    "zeta_sigma_from_increments",
]


class ProcedureError(RuntimeError):
    """A sequence cannot go on; the message is the reason reported to the user."""


class MoveFailed(ProcedureError):
    """The driver refused or aborted a move, or it did not finish in time."""


class VisionTimeout(ProcedureError):
    """No centroid from a frame taken after the stages settled arrived in time."""


class SphereLost(ProcedureError):
    """The sphere is not (fully) in the field of view."""


class Unreachable(ProcedureError):
    """A target needs joints outside the limits."""


class Cancelled(ProcedureError):
    """The goal was cancelled."""


@dataclass(frozen=True)
class Joints:
    """Joint readings (m, m, rad)."""

    x: float
    y: float
    theta: float


@dataclass(frozen=True)
class CentroidSample:
    """One centroid from the vision node (px), with its frame's stamp (s, node clock)."""

    found: bool
    u: float
    v: float
    stamp: float
    reason: str = ""


@dataclass(frozen=True)
class PendingSample:
    """The settled frames of a pose, taken but not yet measured (`Rig.capture`).

    stamps_ns: the frames' stamps [ns, node clock], all after the move settled; joints:
    the readings at the pose. `Rig.resolve` later matches their centroids by stamp.
    """

    stamps_ns: tuple[int, ...]
    joints: Joints


class Rig(Protocol):
    """What a procedure needs from the stages and the camera.

    A rig may also offer pipelining (issue 13, "no idle waits"): ``capture() ->
    PendingSample`` returns once the frame(s) measuring the pose have been *taken*
    (stamped after the move settled) and ``resolve(pending) -> (CentroidSample,
    Joints)`` waits for their centroids, matched by stamp; ``pipeline`` (default True)
    says whether to use them. The procedures then move on to the next pose before
    the centroid arrives (`pipelined`). Rigs without them keep the sequential path.
    """

    def move(self, x: float, y: float, theta: float) -> Joints:
        """Move to the joint targets and wait until settled (MoveFailed, Cancelled)."""
        ...

    def measure(self) -> tuple[CentroidSample, Joints]:
        """A centroid from a frame taken after the last move settled, and the joints then."""
        ...

    def cancelled(self) -> bool:
        """True once the goal has been cancelled."""
        ...


@dataclass
class Recorder:
    """Records each sample: `sink(sample_dict)` (CSV row and Measurement) and a count."""

    sequence: str
    sink: Callable[[dict[str, Any]], None] = lambda _s: None
    count: int = 0

    def record(
        self,
        pose: int,
        cycle: int,
        joints: Joints,
        centroid: CentroidSample | None = None,
        servo_error: float = math.nan,
    ) -> dict[str, Any]:
        has = centroid is not None and centroid.found
        sample = {
            "sequence": self.sequence,
            "index": self.count,
            "pose": int(pose),
            "cycle": int(cycle),
            "x": joints.x,
            "y": joints.y,
            "theta": joints.theta,
            "has_centroid": has,
            "u": centroid.u if has else math.nan,
            "v": centroid.v if has else math.nan,
            "servo_error": servo_error,
            "stamp": centroid.stamp if centroid is not None else math.nan,
        }
        self.sink(sample)
        self.count += 1
        return sample


Progress = Callable[..., None]


def _no_progress(**_kw: Any) -> None:
    return None


def _check_cancel(rig: Rig) -> None:
    if rig.cancelled():
        raise Cancelled("cancelled")


def pipelined(rig: Any) -> bool:
    """Whether `rig` captures frames ahead of their centroids (`Rig` docstring)."""
    return (
        callable(getattr(rig, "capture", None))
        and callable(getattr(rig, "resolve", None))
        and bool(getattr(rig, "pipeline", True))
    )


def measure_found(rig: Rig, where: str, attempts: int = 3) -> tuple[CentroidSample, Joints]:
    """A centroid with the sphere found, trying up to `attempts` frames (SphereLost)."""
    centroid, joints = rig.measure()
    for _ in range(attempts - 1):
        if centroid.found:
            break
        centroid, joints = rig.measure()
    if not centroid.found:
        raise SphereLost(
            f"sphere not in the field of view {where} "
            f"(vision: {centroid.reason or 'not found'}; joints x={joints.x * 1e6:.1f} um, "
            f"y={joints.y * 1e6:.1f} um, theta={math.degrees(joints.theta):.2f} deg)"
        )
    return centroid, joints


class UnidirectionalRig:
    """A rig whose every move ends moving in +X and +Y (backlash always on the same side).

    When a target lies below the current X or Y target, the stages first go `margin`
    (m) beyond it on the negative side, then to the target: the encoders (motor side)
    then lag the platform by the same half backlash at every recorded pose, a constant
    offset instead of an error that depends on the last direction of motion.
    """

    def __init__(self, rig: Rig, margin: float = 5e-6, hold: float = 20e-9) -> None:
        self.rig = rig
        self.margin = margin
        self.hold = hold  # [m] a target this close to the last one is the last one
        self.last: tuple[float, float] | None = None
        self.extra_moves = 0

    def move(self, x: float, y: float, theta: float) -> Joints:
        # Re-commanding a joint reading (quantised, a few nm off the last target) must
        # not count as a move backwards: keep the last target.
        if self.last is not None:
            x = self.last[0] if abs(x - self.last[0]) < self.hold else x
            y = self.last[1] if abs(y - self.last[1]) < self.hold else y
        return self._go(x, y, theta, fresh=self.last is None)

    def approach(self, x: float, y: float, theta: float) -> Joints:
        """Move to (x, y) afresh: from `margin` below on both axes, even when already there.

        Every move leaves its own positioning error, which the encoders do not see;
        a fresh approach draws a new one.
        """
        return self._go(x, y, theta, fresh=True)

    def _go(self, x: float, y: float, theta: float, fresh: bool) -> Joints:
        """To (x, y), first `margin` below on each axis that would else end moving down
        (on both axes when `fresh`)."""
        if self.margin > 0:
            low_x = fresh or x < self.last[0]
            low_y = fresh or y < self.last[1]
            if low_x or low_y:
                self.rig.move(x - self.margin * low_x, y - self.margin * low_y, theta)
                self.extra_moves += 1
        joints = self.rig.move(x, y, theta)
        self.last = (x, y)
        return joints

    def measure(self) -> tuple[CentroidSample, Joints]:
        return self.rig.measure()

    @property
    def pipeline(self) -> bool:
        """Pipelining when the wrapped rig offers it."""
        return pipelined(self.rig)

    def capture(self) -> PendingSample:
        return self.rig.capture()

    def resolve(self, pending: PendingSample) -> tuple[CentroidSample, Joints]:
        return self.rig.resolve(pending)

    def cancelled(self) -> bool:
        return self.rig.cancelled()


#: a re-seated pose further than this many servo tolerances off target has failed
RESEAT_LIMIT = 10.0


# -- scale factor (eq. 7) --------------------------------------------------------------------


@dataclass
class ScaleCollection:
    """Corners measured along the scale path: joints (m) and centroids (px)."""

    joints: list[tuple[float, float]] = field(default_factory=list)
    pixels: list[tuple[float, float]] = field(default_factory=list)


def collect_scale(
    rig: Rig, path: ScalePath, recorder: Recorder, progress: Progress = _no_progress
) -> ScaleCollection:
    """Track the rectangle, measuring the sphere at every corner (eq. 7 input)."""
    out = ScaleCollection()
    poses = path.poses()
    for k, pose in enumerate(poses):
        _check_cancel(rig)
        rig.move(pose.x, pose.y, pose.theta)
        centroid, joints = measure_found(rig, f"at scale corner {k} ({pose.pose})")
        recorder.record(pose.pose, pose.cycle, joints, centroid)
        out.joints.append((joints.x, joints.y))
        out.pixels.append((centroid.u, centroid.v))
        progress(done=k + 1, total=len(poses), stage="collect")
    return out


def jacobian_from_increments(joints: np.ndarray, pixels: np.ndarray) -> np.ndarray:
    """Least-squares image Jacobian d(u, v)/d(X, Y) [px/m] from consecutive moves."""
    dq = np.diff(np.asarray(joints, dtype=float)[:, :2], axis=0)
    dw = np.diff(np.asarray(pixels, dtype=float)[:, :2], axis=0)
    sol, *_ = np.linalg.lstsq(dq, dw, rcond=None)
    return sol.T


def zeta_from_jacobian(jacobian: np.ndarray) -> float:
    """Image direction of the X stage as zeta [rad]: J's first column is (1/lambda)(-cos, -sin)."""
    jac = np.asarray(jacobian, dtype=float)
    return math.atan2(-jac[1, 0], -jac[0, 0])


def zeta_sigma_from_increments(joints: np.ndarray, pixels: np.ndarray) -> float:
    """σ [rad] of ``zeta_from_jacobian(jacobian_from_increments(joints, pixels))``: the
    least-squares covariance of J's first column (residual variance per image axis, from
    the increments themselves) across its direction, over its length. NaN with too few
    increments to estimate the residual."""
    dq = np.diff(np.asarray(joints, dtype=float)[:, :2], axis=0)
    dw = np.diff(np.asarray(pixels, dtype=float)[:, :2], axis=0)
    if len(dq) <= 2:
        return math.nan
    sol, *_ = np.linalg.lstsq(dq, dw, rcond=None)
    resid = dw - dq @ sol
    var = float((resid**2).sum()) / (2 * (len(dq) - 2))  # per image axis
    info = dq.T @ dq
    if np.linalg.cond(info) > 1e12:
        return math.nan
    col_var = var * float(np.linalg.inv(info)[0, 0])  # of each component of J's first column
    return math.sqrt(col_var) / float(np.linalg.norm(sol[0]))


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
    predictor: PosePredictor | None = None,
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
    final Newton target afresh (`rig.approach` when the rig has one) and that frame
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
                approach = getattr(rig, "approach", rig.move)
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
    predictor: PosePredictor,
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
    predictor: PosePredictor,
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
    predictor: PosePredictor,
    jacobian: np.ndarray,
) -> Any:
    """(n, theta, finish) per pose, in order, with pose n+1's frame taken before pose n's
    `finish()` (resolve its centroid; off target or not found: `_one_step_pose` goes on
    sequentially). The move to pose n+1 is predicted before pose n is learned."""
    pending: tuple[int, float, PendingSample] | None = None

    def finisher(n: int, theta: float, frame: PendingSample) -> Callable[[], Any]:
        def finish() -> tuple[CentroidSample, Joints, int]:
            return _one_step_pose(
                rig, n, theta, target, config, predictor, jacobian, first=rig.resolve(frame)
            )

        return finish

    try:
        for n, theta in enumerate(thetas):
            _check_cancel(rig)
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
    predictor: PosePredictor,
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


# -- classical calibration (II-C) -----------------------------------------------------------


@dataclass
class ClassicalCollection:
    """Measured centroids (px) at the planned joints (readings, m, rad)."""

    x: list[float] = field(default_factory=list)
    y: list[float] = field(default_factory=list)
    theta: list[float] = field(default_factory=list)
    u: list[float] = field(default_factory=list)
    v: list[float] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.x)


def _measured(rig: Rig, poses: Sequence[JointPose], label: str) -> Any:
    """(k, pose, (centroid, joints)) for each pose in order: move there and measure.

    On a `pipelined` rig the move to pose k+1 starts once pose k's frame is taken and
    pose k is resolved after it (at most one pose late); a resolved frame without the
    sphere is measured again on the sequential path (`measure_found`). `label` names
    a pose (``{k}``: index, ``{p}``: its square).
    """
    if not pipelined(rig):
        for k, pose in enumerate(poses):
            _check_cancel(rig)
            rig.move(pose.x, pose.y, pose.theta)
            where = "at " + label.format(k=k, p=pose.pose)
            yield k, pose, measure_found(rig, where)
        return

    def resolved(k: int, pose: JointPose, frame: PendingSample) -> tuple[CentroidSample, Joints]:
        got = rig.resolve(frame)
        if got[0].found:
            return got
        rig.move(pose.x, pose.y, pose.theta)  # revisit: today's path
        return measure_found(rig, "at " + label.format(k=k, p=pose.pose))

    pending: tuple[int, JointPose, PendingSample] | None = None
    try:
        for k, pose in enumerate(poses):
            _check_cancel(rig)
            rig.move(pose.x, pose.y, pose.theta)
            frame = rig.capture()
            if pending is not None:
                yield pending[0], pending[1], resolved(*pending)
            pending = (k, pose, frame)
    except Cancelled:
        if pending is not None:  # its frame is taken: keep it if its centroid is in
            got = rig.resolve(pending[2])
            if got[0].found:
                yield pending[0], pending[1], got
        raise
    if pending is not None:
        yield pending[0], pending[1], resolved(*pending)


def collect_classical(
    rig: Rig,
    poses: Sequence[JointPose],
    recorder: Recorder,
    limits: JointLimits | None = None,
    progress: Progress = _no_progress,
) -> ClassicalCollection:
    """Move along the planned trajectory and measure the sphere at each pose."""
    if limits is not None:
        for k, pose in enumerate(poses):
            try:
                limits.check(pose.x, pose.y, pose.theta)
            except UnreachableError as exc:
                raise Unreachable(f"classical trajectory pose {k} is unreachable: {exc}") from exc
    out = ClassicalCollection()
    for k, pose, (centroid, joints) in _measured(rig, poses, "classical pose {k} (square {p})"):
        recorder.record(pose.pose, pose.cycle, joints, centroid)
        out.x.append(joints.x)
        out.y.append(joints.y)
        out.theta.append(joints.theta)
        out.u.append(centroid.u)
        out.v.append(centroid.v)
        progress(done=k + 1, total=len(poses), stage="collect")
    return out


# -- robot frame of the self-calibrated model (IV-B-1) ----------------------------------------


def locate_frame(
    rig: Rig,
    probe: RobotFrameProbe,
    gamma: float,
    scale: float | None,
    recorder: Recorder,
    zeta: float | None = None,
) -> RobotFrameLocation:
    """Image the tool tip at Theta = 0 / pi (and after an X move); locate the robot frame."""
    pixels = []
    for pose in probe.poses():
        _check_cancel(rig)
        rig.move(pose.x, pose.y, pose.theta)
        centroid, joints = measure_found(rig, f"locating the robot frame (probe {pose.pose})")
        recorder.record(pose.pose, 0, joints, centroid)
        pixels.append((centroid.u, centroid.v))
    return locate_robot_frame(probe, np.array(pixels), gamma, scale, zeta)


# -- the centroid's noise, measured at rest ----------------------------------------------------


@dataclass(frozen=True)
class NoiseFloor:
    """`frames` centroid measurements at rest at one pose and the σ of one of them [px] per
    image axis (``uncertainty.centroid_noise_sigma``): what a measured position's error has
    beyond the tool tip's."""

    pixels: tuple[tuple[float, float], ...]
    sigma_px: float
    joints: Joints


def measure_noise_floor(rig: Rig, x: float, y: float, theta: float, frames: int) -> NoiseFloor:
    """Move to (x, y, θ) and measure the centroid `frames` times without moving (each
    measurement a new frame): the camera and vision's noise, not the stage's repeatability.
    Costs one move and `frames` frames of bench time."""
    rig.move(x, y, theta)
    pixels = []
    joints = None
    for k in range(int(frames)):
        _check_cancel(rig)
        centroid, joints = measure_found(
            rig, f"measuring the centroid noise at rest (frame {k + 1} of {frames})"
        )
        pixels.append((float(centroid.u), float(centroid.v)))
    assert joints is not None, "measure_noise_floor needs frames >= 1"
    return NoiseFloor(tuple(pixels), centroid_noise_sigma(pixels), joints)


# -- ISO 9283 validation (IV-B) ---------------------------------------------------------------


@dataclass
class ValidationCollection:
    """Attained positions per test point, in the plan's frame (m or px), and raw pixels."""

    attained: list[list[tuple[float, float]]]
    pixels: list[list[tuple[float, float]]]
    joints: list[tuple[float, float]]  # commanded joints per point


def validation_joints(
    plan: ValidationPlan,
    params: KinematicParameters,
    camera: CameraParameters | None,
    limits: JointLimits | None,
    model: Any = None,
) -> list[tuple[float, float]]:
    """Joints (X, Y) of every test point by inverse kinematics; Unreachable names the point.

    model: an ``extended_model.ExtendedModel`` to invert instead of eqs. 1 and 8 (compensated).
    """
    joints = []
    for i, (a, b) in enumerate(plan.points):
        label = (
            f"P{i + 1} ({a * 1e6:.1f}, {b * 1e6:.1f}) um"
            if plan.frame == "robot"
            else f"P{i + 1} ({a:.1f}, {b:.1f}) px"
        )
        try:
            if model is not None:
                robot = plan.frame == "robot"
                inverse = model.joints_for_tool_tip if robot else model.joints_for_image_point
                xs, ys = inverse((a, b), plan.theta)
                x, y = float(xs[0]), float(ys[0])
            elif plan.frame == "robot":
                x, y = joints_for_tool_tip((a, b), plan.theta, params)
            else:
                if camera is None:
                    raise Unreachable(f"{label}: the model has no image relation")
                x, y = joints_for_image_point((a, b), plan.theta, params, camera)
            if limits is not None:
                limits.check(x, y, plan.theta)
                limits.check(*plan.approach_joints(x, y), plan.theta)
        except UnreachableError as exc:
            raise Unreachable(f"test point {label} is unreachable: {exc}") from exc
        joints.append((float(x), float(y)))
    return joints


def collect_validation(
    rig: Rig,
    plan: ValidationPlan,
    params: KinematicParameters,
    camera: CameraParameters,
    recorder: Recorder,
    *,
    limits: JointLimits | None = None,
    progress: Progress = _no_progress,
    model: Any = None,
) -> ValidationCollection:
    """ISO 9283 cycles: each point approached from the same direction, attained pose measured.

    `camera` relates the image to the plan's frame: for a robot-frame plan the
    attained image positions are converted with it (eq. 8 inverse). `model`: an extended
    model whose inverse kinematics place the test points (``validation_joints``).
    """
    joints = validation_joints(
        plan, params, camera if plan.frame == "image" else None, limits, model
    )
    out = ValidationCollection(
        attained=[[] for _ in plan.points], pixels=[[] for _ in plan.points], joints=joints
    )
    total = plan.measurements
    done = 0
    for move in plan.moves():
        _check_cancel(rig)
        x, y = joints[move.point]
        if move.approach:
            rig.move(*plan.approach_joints(x, y), plan.theta)
            continue
        rig.move(x, y, plan.theta)
        centroid, reading = measure_found(
            rig, f"at test point P{move.point + 1}, cycle {move.cycle + 1}"
        )
        recorder.record(move.point, move.cycle, reading, centroid)
        w = (centroid.u, centroid.v)
        out.pixels[move.point].append(w)
        if plan.frame == "image":
            out.attained[move.point].append(w)
        else:
            p = image_to_robot(np.array(w), camera)
            out.attained[move.point].append((float(p[0]), float(p[1])))
        done += 1
        progress(done=done, total=total, point=move.point, cycle=move.cycle, stage="validate")
    return out
