"""Each commissioning step's bench seconds before it runs, from the bench-time model.

``xyt_core.design.bench_time.BenchTiming`` (the settings' approach margin and move
latency) over the poses each run will visit: the scale path's corners, the
self-calibration's Θ list at the workspace centre, the classical design's budget (or
its trajectory), the validation plan's approach and test moves. An estimate for the
progress display's ETA, not a promise: the servo's iterations and the validation's
joints are approximated (see each function). No ROS.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from xyt_core.model.paper import (
    CLASSICAL_MEASUREMENTS,
    CLASSICAL_SIDE_M,
    CLASSICAL_SQUARES,
    PAPER_CAMERA,
    SELF_CALIBRATION_POSES,
    SELF_CALIBRATION_STEP_RAD,
)
from xyt_core.protocol.sequences import (
    ScalePath,
    ValidationPlan,
    classical_poses,
    self_calibration_poses,
)
from xyt_core.protocol.session import SessionSettings

__all__ = ["ITERATIVE_SERVO_FRAMES", "step_eta_s"]

#: settled frames per pose of the iterative servo (no active calibration with kinematics
#: and the image relation): a fresh 72-pose self-calibration on the simulator took 3.4
#: (one-step servo: 1.0)
ITERATIVE_SERVO_FRAMES = 3.4
#: the self model's robot-frame probe before its validation: 4 poses (IV-B-1)
PROBE_POSES = 4


def _frames_s(settings: SessionSettings, frames: float) -> float:
    return frames * settings.timing().frame_period_s


def scale_eta_s(settings: SessionSettings, repetitions: int, width: float, height: float) -> float:
    """The rectangle's corners, one frame each, after the centroid noise frames."""
    path = ScalePath.centred(settings.workspace_x, settings.workspace_y, width or
                             settings.scale_width, height or settings.scale_height,
                             repetitions or 5)  # fmt: skip
    poses = path.poses()
    x, y, t = (np.array([getattr(p, k) for p in poses]) for k in ("x", "y", "theta"))
    return settings.timing().sequence_s(x, y, t) + _frames_s(settings, settings.noise_frames)


def self_eta_s(settings: SessionSettings, poses: int, step: float, start: float,
               one_step: bool) -> float:  # fmt: skip
    """The Θ list at the workspace centre: one frame per pose with the one-step servo,
    `ITERATIVE_SERVO_FRAMES` (and as many moves) without it."""
    n, step = poses or SELF_CALIBRATION_POSES, step or SELF_CALIBRATION_STEP_RAD
    thetas = np.asarray(self_calibration_poses(n, step, start))
    x = np.full(thetas.size, settings.workspace_x)
    y = np.full(thetas.size, settings.workspace_y)
    timing = settings.timing()
    base = timing.sequence_s(x, y, thetas)
    if one_step:
        return base
    extra = (ITERATIVE_SERVO_FRAMES - 1.0) * thetas.size
    return base + extra * (timing.move_s((0, 0, 0), (0, 0, 0)) + timing.frame_period_s)


def classical_eta_s(settings: SessionSettings, design: str, max_bench_s: float,
                    measurements: int, squares: int, side: float) -> float:  # fmt: skip
    """A designed run's budget when it has one, else the paper trajectory's seconds."""
    if design == "optimal" and max_bench_s > 0:
        return float(max_bench_s)
    centre = (settings.classical_centre_x, settings.classical_centre_y)
    poses = classical_poses(measurements or CLASSICAL_MEASUREMENTS, squares or CLASSICAL_SQUARES,
                            side or CLASSICAL_SIDE_M, centre)  # fmt: skip
    x, y, t = (np.array([getattr(p, k) for p in poses]) for k in ("x", "y", "theta"))
    return settings.timing().sequence_s(x, y, t)


def validate_eta_s(settings: SessionSettings, model: str, cycles: int, scale: float) -> float:
    """The plan's moves, each test point approached from `validation_approach` below and
    measured once; joints taken as the points themselves (the moves between points are as
    long as the points are apart), the self model's frame probe and the noise frames."""
    plan = ValidationPlan.paper(model, cycles or 30)
    to_m = 1.0 if plan.frame == "robot" else (scale if math.isfinite(scale) else PAPER_CAMERA.scale)
    timing = settings.timing()
    pts = [(a * to_m, b * to_m) for a, b in plan.points]
    off = settings.validation_approach
    total, last = 0.0, (pts[0][0] - off, pts[0][1] - off, 0.0)
    for _ in range(plan.cycles):
        for a, b in pts:
            approach = (a - off, b - off, 0.0)
            total += timing.move_s(last, approach) + timing.move_s(approach, (a, b, 0.0))
            total += timing.frame_period_s
            last = (a, b, 0.0)
    if model == "self":
        probe = (settings.probe_dx, 0.0, math.pi)
        total += PROBE_POSES * (timing.move_s((0, 0, 0), probe) + timing.frame_period_s)
    return total + _frames_s(settings, settings.noise_frames)


def step_eta_s(step: str, req: Any, settings: SessionSettings, state: Any) -> float:
    """The bench seconds `step` of a `commissioning.CommissionRequest` should take (NaN:
    unknown, e.g. the reference move, whose travel the driver alone knows)."""
    if step == "scale":
        s = req.scale
        return scale_eta_s(settings, s.repetitions, s.width, s.height)
    if step == "self":
        s = req.self_request
        cal, _ = state.snapshot()
        one_step = cal is not None and cal.has_kinematics and cal.has_image
        return self_eta_s(settings, s.poses, s.theta_step, s.theta_start, one_step)
    if step == "classical":
        c = req.classical
        return classical_eta_s(settings, c.design, c.max_bench_s, c.measurements, c.squares,
                               c.side)  # fmt: skip
    if step.startswith("validate-"):
        return validate_eta_s(settings, step.split("-", 1)[1], req.cycles, state.scale())
    if step == "activate":
        return 0.0
    return math.nan
