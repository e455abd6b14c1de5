"""The self-calibration run (paper §II-B) on a `CalibrationSession`, without ROS.

Servoes the tool tip to one image point at each Θ of the sequence (the paper's 72
poses 5° apart, or an optimal design), identifies γ, L, τ by differential evolution
(eq. 2) and reports. With an active calibration that has kinematics and the image
relation, the servo is the one-step servo (``servo.PosePredictor``); without one, once
λ and ζ are known (the scale factor), the one-step servo predicts from the tool tip's
circle fitted on line from the first poses (``servo.CirclePredictor``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from xyt_core.identification.solver import identify_self_calibration
from xyt_core.model.kinematics import (
    UnreachableError,
)
from xyt_core.model.paper import (
    IMAGE_CENTRE_PX,
    SELF_CALIBRATION_POSES,
    SELF_CALIBRATION_STEP_RAD,
)
from xyt_core.protocol.procedures import zeta_from_jacobian
from xyt_core.protocol.resume import ResumePlan, resume_self
from xyt_core.protocol.run_common import (
    CalibrationOutcome,
    _after_kept,
    _bench_record,
    _copy_kept,
    _designed,
    _finish,
    _identify_progress,
    _kept_first,
    _note_resumed,
    _refused_unless,
    _resume_metadata,
    _resumed_jacobian,
    _resumed_outcome,
    _resumed_start,
)
from xyt_core.protocol.self_collection import collect_self_calibration
from xyt_core.protocol.sequences import (
    self_calibration_poses,
)
from xyt_core.protocol.servo import (
    JACOBIAN_KEY,
    TARGET_U_KEY,
    TARGET_V_KEY,
    CirclePredictor,
    PosePredictor,
    ServoConfig,
    correct_servo_residuals,
    jacobian_to_text,
    servoed_joints,
)
from xyt_core.protocol.session import CalibrationSession, ProgressEvent
from xyt_core.protocol.state import CalibrationNotes, Refused, camera_of, kinematics_of
from xyt_core.records.calibration import Calibration
from xyt_core.records.dataset import Dataset

__all__ = [
    "SelfRequest",
    "run_self",
]


# -- self-calibration (II-B) -----------------------------------------------------------------


@dataclass(frozen=True)
class SelfRequest:
    poses: int = 0  # 0 = 72
    theta_step: float = 0.0  # [rad] 0 = 5 deg
    theta_start: float = 0.0  # [rad]
    target: tuple[float, float] | None = None  # [px] None = the image centre
    tolerance: float = 0.0  # [px] 0 = settings.servo_tolerance
    seed: int = 0
    apply: bool = False
    resume: Dataset | None = None  # an interrupted run's dataset: its poses are kept
    design: str = ""  # "" / "paper": poses, theta_step as given; "optimal": designed
    target_sigma: tuple[tuple[str, float], ...] = ()  # design target (gamma, length, tau)
    max_bench_s: float = 0.0  # [s] design budget, 0 = none


#: dataset metadata "servo": how the poses were servoed, by predictor
_SERVO_KIND = {PosePredictor: "one-step", CirclePredictor: "one-step (circle fitted on line)",
               type(None): "iterative"}  # fmt: skip


def _self_plan(session: CalibrationSession, req: SelfRequest) -> tuple[Any, Any, float]:
    """The poses, servo target and tolerance of a self-calibration (Refused if bad)."""
    poses = req.poses or SELF_CALIBRATION_POSES
    step = req.theta_step or SELF_CALIBRATION_STEP_RAD
    tolerance = req.tolerance or session.settings.servo_tolerance
    if not (math.isfinite(step) and math.isfinite(req.theta_start)):
        raise Refused("theta_step and theta_start must be finite")
    if not (math.isfinite(tolerance) and tolerance > 0):
        raise Refused(f"tolerance must be > 0 px, got {tolerance}")
    if poses < 3:
        raise Refused(f"self-calibration needs at least 3 poses, got {poses}")
    target = req.target if req.target is not None else IMAGE_CENTRE_PX
    if not all(math.isfinite(t) for t in target):
        raise Refused(f"servo target must be finite, got {target}")
    thetas = self_calibration_poses(poses, step, req.theta_start)
    limits = session.limits()
    if limits is not None:
        s = session.settings
        try:
            limits.check(s.workspace_x, s.workspace_y, thetas)
        except UnreachableError as exc:
            raise Refused(f"self-calibration poses outside the joint limits: {exc}") from exc
    return thetas, target, tolerance


def _predictor(
    session: CalibrationSession, target: Any, start: tuple[float, float],
    jacobian: np.ndarray | None, plan: ResumePlan | None,
) -> PosePredictor | CirclePredictor | None:  # fmt: skip
    """The one-step servo's predictor: from the active calibration (kinematics and image
    relation: eqs. 1, 8); without one, the circle fitted on line from the first poses when
    the image Jacobian is known (λ and ζ, after the scale factor) and `servo_one_step` is on;
    else None (the iterative servo). A resumed run's kept poses are learned first."""
    cal, _ = session.state.snapshot()
    u, v = float(target[0]), float(target[1])
    predictor: PosePredictor | CirclePredictor
    if cal is not None and cal.has_kinematics and cal.has_image:
        predictor = PosePredictor(kinematics_of(cal), camera_of(cal), u, v)
    elif jacobian is not None and session.settings.servo_one_step:
        predictor = CirclePredictor(u, v, jacobian, start)
    else:
        return None
    if plan is not None and plan.collected:
        d = plan.done
        xs, ys = correct_servo_residuals(d.x, d.y, d.u, d.v, (u, v), predictor.jacobian)
        for theta, x, y in zip(d.theta, xs, ys, strict=True):
            predictor.learn(float(theta), float(x), float(y))
    return predictor


def run_self(session: CalibrationSession, req: SelfRequest) -> CalibrationOutcome:
    """Servo the tool tip to a fixed image point at each Theta_n; identify (gamma, L, tau)."""
    s = session.settings
    thetas, target, tolerance = _self_plan(session, req)
    design = _designed(session, "self", req, req.poses, SELF_CALIBRATION_POSES, target_px=target)
    if design is not None:
        thetas = design.theta
    plan = _refused_unless(resume_self, req.resume, thetas, target)
    config = ServoConfig(
        tolerance_px=tolerance, gain=s.servo_gain, max_step_m=s.servo_max_step,
        max_iterations=s.servo_max_iterations,
        probe_step_m=min(s.servo_probe_step, s.servo_max_step),
    )  # fmt: skip
    todo = thetas if plan is None else [thetas[i] for i in plan.remaining]
    start = _resumed_start(session, plan, target, float(todo[0]))
    jacobian = session.state.servo_jacobian()
    jacobian = _resumed_jacobian(jacobian, plan)
    predictor = _predictor(session, target, start, jacobian, plan)
    if jacobian is None and predictor is not None:
        jacobian = predictor.jacobian
    metadata: dict[str, Any] = {
        "seed": req.seed, TARGET_U_KEY: target[0], TARGET_V_KEY: target[1],
        "tolerance_px": tolerance,
        "jacobian": "known" if jacobian is not None else "estimated on line",
        "servo": _SERVO_KIND[type(predictor)],
    }  # fmt: skip
    if design is not None:
        metadata["design"] = f"optimal ({design.notes[0]}, {len(design)} poses)"
    if jacobian is not None:  # the servo residuals get corrected with it (eq. 8)
        metadata[JACOBIAN_KEY] = jacobian_to_text(jacobian)
    metadata.update(_resume_metadata(plan))
    known, _ = session.state.snapshot()
    session.events.self_started(known.gamma if known is not None and known.has_kinematics else 0.0)
    recorder = session.open_dataset(metadata)
    _copy_kept(recorder, plan)

    def progress(done: int, total: int, stage: str, **kw: Any) -> None:
        session.progress(ProgressEvent(
            "servo", 0.9 * done / total, measurements=recorder.count, pose=done,
            servo_iterations=int(kw.get("servo_iterations", 0)),
            servo_error=float(kw.get("servo_error", math.nan)),
        ))  # fmt: skip

    progress = _after_kept(progress, plan)
    got = collect_self_calibration(
        session.unidirectional(), todo, target, start, recorder, servo=config,
        jacobian=jacobian, max_failed_fraction=s.max_failed_fraction, reseat=s.servo_reseat,
        progress=progress, predictor=predictor,
    )  # fmt: skip
    bench = _bench_record(session, design, len(got), int(sum(got.frames)))  # this run's own
    got = _kept_first(got, plan)
    session.collected = len(got)
    session.close_dataset()
    with session.state.lock:
        if got.jacobian is not None and session.state.scale_jacobian is None:
            session.state.scale_jacobian = got.jacobian
    xs, ys, residuals = servoed_joints(
        got.x, got.y, got.u, got.v, {k: str(v) for k, v in metadata.items()}
    )
    theta = np.array(got.theta)
    ident = session.identify(
        identify_self_calibration, xs, ys, theta, progress=_identify_progress(session),
        seed=int(req.seed),
    )  # fmt: skip
    zeta = zeta_from_jacobian(got.jacobian) if got.jacobian is not None else None
    cal = Calibration.from_identification(
        ident,
        scale=session.state.scale(),
        dataset_path=session.dataset_path,
        extra={
            "target_px": [float(target[0]), float(target[1])],
            "servo_residuals": residuals,
            "failed_poses": len(got.failed),
            "servo_iterations_mean": float(np.mean(got.iterations)),
            **CalibrationNotes(x_axis_zeta=zeta).extra(),
        },
    )
    fixed = CalibrationNotes.of(cal).fixed_point_m
    if fixed is not None:
        session.events.self_fitted(fixed, cal.length, cal.gamma)
    report = session.report("self")
    report.add_dataset(session.dataset_path)
    report.add_calibration(cal, xs, ys, theta)
    if got.failed:
        report.add_note(
            "failed",
            "Poses that did not converge (not used)",
            "\n".join(f"- pose {n} (Θ {math.degrees(t):.1f}°): {r}" for n, t, r in got.failed),
        )
    _note_resumed(report, plan, "poses")
    report.write_summary()
    out = _finish(session, cal, req.apply, len(got), report, "poses", got.failed)
    out.bench = bench
    return _resumed_outcome(out, plan, "poses")
