"""The data-collection procedures, run against an abstract rig (no ROS import).

Scale factor (eq. 7), classical calibration (§II-C), the robot frame of a
self-calibrated model (§IV-B-1), the centroid's noise at rest and the ISO 9283 test
points; the self-calibration's servoed collection is `self_collection`. Each runs on a
`xyt_core.protocol.rig.Rig`, records each sample through a `Recorder` as soon as it is
taken (CSV row + Measurement message), reports progress through a callback, checks
for cancellation between moves, and raises a `ProcedureError` subclass whose message
is the reason the action ends with.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from xyt_core.model.kinematics import (
    CameraParameters,
    JointLimits,
    KinematicParameters,
    UnreachableError,
    image_to_robot,
    joints_for_image_point,
    joints_for_tool_tip,
)
from xyt_core.model.uncertainty import centroid_noise_sigma
from xyt_core.protocol.rig import (
    Cancelled,
    CentroidSample,
    Joints,
    PendingSample,
    Progress,
    Recorder,
    Rig,
    Unreachable,
    _check_cancel,
    _no_progress,
    measure_found,
    pipelined,
)
from xyt_core.protocol.sequences import (
    JointPose,
    RobotFrameLocation,
    RobotFrameProbe,
    ScalePath,
    ValidationPlan,
    locate_robot_frame,
)

__all__ = [
    "NoiseFloor",
    "collect_classical",
    "collect_scale",
    "collect_validation",
    "jacobian_from_increments",
    "locate_frame",
    "measure_noise_floor",
    "zeta_from_jacobian",
    "zeta_sigma_from_increments",
]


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
