"""The four calibration runs on a `CalibrationSession`, without ROS.

Each run takes a request (the action goal's fields, 0 = default), refuses one it
cannot run (`session.Refused`, before anything moves), collects with
`xyt_core.procedures`, identifies, writes the report, activates when asked and
returns a typed outcome. Scale factor (eq. 7), self-calibration (II-B),
classical calibration (II-C), ISO 9283 validation (IV-B).

Self and classical runs take ``design``: "" or "paper" (the paper's protocol, as
given), or "optimal" (issue 13: poses chosen by ``xyt_core.design`` from the active
calibration as prior, for a target σ, a count or a bench-time budget, refused before
any motion when unreachable, the predicted σ reported as a "design" progress event).
With an active calibration that has kinematics and the image relation, the
self-calibration servo is the one-step servo (``servo.PosePredictor``). Both report
bench time (the rig's clock, first move to last frame) and frames (`BenchRecord`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from xyt_core.calibration_store import Calibration
from xyt_core.dataset import Dataset
from xyt_core.design import Design, DesignError, design_classical, design_self_calibration
from xyt_core.drift import (
    DriftError,
    DriftObservation,
    length_and_sigma,
    sequence_observation,
)
from xyt_core.extended_model import (
    EXTENDED_SQUARES,
    ROBOT_TERMS,
    ExtendedModel,
    classical_extended_trajectory,
    select_for_classical,
)
from xyt_core.identification import identify_classical, identify_self_calibration
from xyt_core.iso9283 import iso9283_summary
from xyt_core.kinematics import (
    CameraParameters,
    ScaleFactor,
    UnreachableError,
    joints_for_image_point,
    tool_tip_position,
)
from xyt_core.procedures import (
    CentroidSample,
    Joints,
    ProcedureError,
    Recorder,
    SelfCollection,
    Unreachable,
    collect_classical,
    collect_scale,
    collect_self_calibration,
    collect_validation,
    jacobian_from_increments,
    locate_frame,
    measure_noise_floor,
    validation_joints,
    zeta_from_jacobian,
    zeta_sigma_from_increments,
)
from xyt_core.report import RunReport, ValidationSummary, format_parameter
from xyt_core.resume import ResumeError, ResumePlan, resume_classical, resume_self
from xyt_core.sequences import (
    JointPose,
    RobotFrameLocation,
    RobotFrameProbe,
    ScalePath,
    ValidationPlan,
    classical_poses,
    origin_with_displacement,
    probe_tool_vector,
    scale_from_path,
    self_calibration_poses,
)
from xyt_core.servo import (
    JACOBIAN_KEY,
    TARGET_U_KEY,
    TARGET_V_KEY,
    PosePredictor,
    ServoConfig,
    jacobian_from_text,
    jacobian_to_text,
    servoed_joints,
)
from xyt_core.session import (
    CalibrationNotes,
    CalibrationSession,
    CalibrationState,
    ProgressEvent,
    Refused,
    camera_of,
    kinematics_of,
)
from xyt_core.synthetic import (
    CLASSICAL_MEASUREMENTS,
    CLASSICAL_SIDE_M,
    CLASSICAL_SQUARES,
    IMAGE_CENTRE_PX,
    SELF_CALIBRATION_POSES,
    SELF_CALIBRATION_STEP_RAD,
)
from xyt_core.uncertainty import (
    MODEL_ERROR_KEY,
    NOISE_FRAMES_MIN,
    LocatedFrame,
    Repeatability,
    combine_estimate,
    located_tool_tip_covariance,
    model_error_px,
    predict_tool_tip,
    radial_sigma,
    repeatability_covariance,
    scale_sigma,
    with_scale_uncertainty,
)

__all__ = [
    "BenchRecord",
    "CalibrationOutcome",
    "DESIGN_OPTIMAL",
    "DESIGN_PAPER",
    "ClassicalRequest",
    "ScaleOutcome",
    "ScaleRequest",
    "SelfRequest",
    "ValidateRequest",
    "ValidationOutcome",
    "CENTROID_SIGMA_KEY",
    "classical_model_for",
    "dataset_centroid_sigma",
    "model_error_note",
    "run_classical",
    "run_scale",
    "run_self",
    "run_validate",
    "summary_line",
    "target_sigma_pairs",
]

#: the ``design`` values of a self or classical request ("" is the paper's too)
DESIGN_PAPER, DESIGN_OPTIMAL = "paper", "optimal"


def summary_line(cal: Calibration) -> str:
    """'gamma = ... ± ..., L = ...' of the identified parameters."""
    return ", ".join(
        format_parameter(n, getattr(cal, n), cal.sigma(n)) for n in cal.parameter_names
    )


def _identify_progress(session: CalibrationSession) -> Any:
    def progress(generation: int, cost: float) -> None:
        fraction = min(0.99, 0.9 + 0.001 * generation)
        session.progress(
            ProgressEvent("identify", fraction, measurements=session.measurements, cost=cost)
        )

    return progress


# -- scale factor (eq. 7) ---------------------------------------------------------------------


@dataclass(frozen=True)
class ScaleRequest:
    width: float = 0.0  # [m] 0 = settings.scale_width
    height: float = 0.0  # [m] 0 = settings.scale_height
    repetitions: int = 0  # 0 = 5
    apply: bool = False


@dataclass
class ScaleOutcome:
    scale: ScaleFactor
    zeta: float  # [rad] X stage direction in the image
    measurements: int
    dataset_path: str
    report_path: str
    message: str


def run_scale(session: CalibrationSession, req: ScaleRequest) -> ScaleOutcome:
    """Track the rectangle, lambda from the corner increments (eq. 7), zeta from their Jacobian."""
    s = session.settings
    width, height = req.width or s.scale_width, req.height or s.scale_height
    repetitions = req.repetitions or 5
    if not (math.isfinite(width) and math.isfinite(height)) or width <= 0 or height <= 0:
        raise Refused(f"rectangle sides must be > 0, got {width} x {height} m")
    path = ScalePath.centred(s.workspace_x, s.workspace_y, width, height, repetitions)
    recorder = session.open_dataset(
        {"width_m": width, "height_m": height, "repetitions": repetitions}
    )
    start = path.poses()[0]  # the dataset is open: a failed first move still leaves it
    centroid_sigma, noise_note = _centroid_noise(session, (start.x, start.y), start.theta)
    with session.state.lock:  # the session's centroid σ: classical calibrations' model error
        session.state.centroid_sigma = centroid_sigma

    def progress(done: int, total: int, stage: str, **_kw: Any) -> None:
        session.progress(ProgressEvent(stage, done / total, measurements=recorder.count))

    got = collect_scale(session.unidirectional(), path, recorder, progress)
    session.collected = recorder.count
    session.close_dataset()
    scale = scale_from_path(got.joints, got.pixels)
    jac = jacobian_from_increments(np.array(got.joints), np.array(got.pixels))
    zeta_sigma = zeta_sigma_from_increments(np.array(got.joints), np.array(got.pixels))
    with session.state.lock:
        session.state.scale_jacobian = jac
        session.state.scale_sigma = (scale.scale, scale_sigma(scale))
        session.state.scale_zeta_sigma = zeta_sigma
    zeta = zeta_from_jacobian(jac)
    report = session.report("scale")
    report.add_note("noise", "Centroid noise of one measurement", noise_note, order=1)
    report.add_dataset(session.dataset_path)
    report.add_scale(scale, recorder.count, session.dataset_path)
    report.write_summary()
    if req.apply:
        base, _ = session.state.snapshot()
        base = base or Calibration(method="none")
        extra = {**base.extra, **CalibrationNotes(x_axis_zeta=zeta).extra(),
                 "scale_dataset": session.dataset_path, "scale_std": scale.scale_std,
                 "scale_sigma": scale_sigma(scale)}  # fmt: skip
        session.activate(base.with_updates(scale=scale.scale, extra=extra))
    message = (
        f"lambda = {scale.scale * 1e6:.5f} um/px (X {scale.scale_x * 1e6:.5f}, "
        f"Y {scale.scale_y * 1e6:.5f}) from {scale.n_x + scale.n_y} increments; "
        f"X axis at zeta = {math.degrees(zeta):.3f} deg in the image; report {report.path}"
    )
    return ScaleOutcome(
        scale, zeta, recorder.count, session.dataset_path, str(report.path), message
    )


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


@dataclass
class BenchRecord:
    """What a collection cost and what its design predicted (issue 13)."""

    predicted_sigma: dict[str, float] = field(default_factory=dict)  # [rad|m|px] ({} = no design)
    predicted_bench_s: float = math.nan  # [s] the design's BenchTiming
    bench_s: float = math.nan  # [s] the rig's clock, first move to last frame (NaN: no clock)
    frames: int = 0  # settled frames taken
    frames_per_pose: float = math.nan  # frames / poses (or measurements) kept


@dataclass
class CalibrationOutcome:
    calibration: Calibration
    collected: int  # poses (self) or measurements (classical)
    dataset_path: str
    report_path: str
    message: str
    saved_path: str = ""  # where it was stored when made active
    failed: list[tuple[int, float, str]] = field(default_factory=list)
    resumed: int = 0  # of `collected`, the samples copied from the resumed dataset
    bench: BenchRecord = field(default_factory=BenchRecord)


def target_sigma_pairs(names: Any, values: Any) -> tuple[tuple[str, float], ...]:
    """A goal's target_sigma_names / _values as (name, σ) pairs (Refused if they differ)."""
    if len(names) != len(values):
        raise Refused(f"{len(names)} target_sigma_names but {len(values)} target_sigma_values")
    return tuple((str(n), float(v)) for n, v in zip(names, values, strict=True))


def _wants_design(req: Any) -> bool:
    """True for design "optimal"; Refused for an unknown design or targets without one."""
    if req.design not in ("", DESIGN_PAPER, DESIGN_OPTIMAL):
        raise Refused(f"design must be '', 'paper' or 'optimal', got {req.design[:40]!r}")
    if req.design != DESIGN_OPTIMAL and (req.target_sigma or req.max_bench_s):
        raise Refused("target sigma and max_bench_s need design 'optimal'")
    if not (math.isfinite(req.max_bench_s) and req.max_bench_s >= 0):
        raise Refused(f"max_bench_s must be >= 0 s, got {req.max_bench_s}")
    return req.design == DESIGN_OPTIMAL


def _designed(session: CalibrationSession, method: str, req: Any, count: int, default: int,
              **kw: Any) -> Design | None:  # fmt: skip
    """The optimal design of `method` for the request, or None (paper preset).

    Prior: the active calibration (kinematics and image relation, eqs. 1 and 8);
    target: the request's σ, else its count (`count`, 0 = `default` unless only a
    bench-time budget is given); one frame per measurement. Refused, before any
    motion, when there is no prior or no reachable design meets the target (the
    message gives the best achievable σ). The predicted σ goes out as a "design"
    progress event.
    """
    if not _wants_design(req):
        return None
    cal, _ = session.state.snapshot()
    if cal is None or not (cal.has_kinematics and cal.has_image):
        raise Refused(
            "design 'optimal' needs an active calibration with kinematics (gamma, L, tau) and "
            "the image relation (lambda, zeta, u0, v0) as its prior: run or load one first"
        )
    target = dict(req.target_sigma) or None
    if target is not None and not all(math.isfinite(v) and v > 0 for v in target.values()):
        raise Refused(f"target sigma must be finite and > 0, got {target}")
    n_points = None if target is not None or (count == 0 and req.max_bench_s) else count or default
    design_fn = design_self_calibration if method == "self" else design_classical
    try:
        design = design_fn(
            kinematics_of(cal), camera_of(cal), target_sigma=target, n_points=n_points,
            limits=session.limits(), frames_options=(1,), max_bench_s=req.max_bench_s or None,
            timing=session.settings.timing(), **kw,
        )  # fmt: skip
    except DesignError as exc:
        if not exc.best_sigma:
            raise Refused(f"no {method} design: {exc}") from exc
        best = ", ".join(f"{n} {v:.3g}" for n, v in exc.best_sigma.items())
        # what no design can beat, then the best achievable: a goal's message is bounded
        floor = ", ".join(
            f"{n} >= {v:.3g}" for n, v in exc.floor.items() if v > (target or {}).get(n, math.inf)
        )
        lead = f"no design within {req.max_bench_s:g} bench s can ({floor}); " if floor else ""
        raise Refused(f"{lead}best achievable sigma {best} (rad, m, px): {exc}") from exc
    except (ValueError, TypeError) as exc:
        raise Refused(f"{method} design: {exc}") from exc
    session.progress(ProgressEvent("design", 0.0, predicted=tuple(design.sigma.items())))
    return design


def _bench_record(
    session: CalibrationSession, design: Design | None, kept: int, frames: int
) -> BenchRecord:
    """Bench seconds and frames of the collection: the rig's (`bench_span_s()`,
    `frames_used`: RosRig) when it keeps them, else `frames` and no clock.

    The predicted bench seconds are the design's from where the stages were when the
    first move went out (the rig's `start_joints`), as `bench_span_s` counts them: the
    design's own `bench_s` starts at its first pose (on the simulator the travel there
    took up to 6 s of Θ, about what was missing from the prediction)."""
    span = getattr(session.rig, "bench_span_s", None)
    used = getattr(session.rig, "frames_used", None)
    frames = int(used) if isinstance(used, int) and used > 0 else frames
    predicted = float(design.bench_s) if design is not None else math.nan
    start = getattr(session.rig, "start_joints", None)
    if design is not None and len(design) and isinstance(start, Joints):
        predicted = session.settings.timing().sequence_s(
            design.x, design.y, design.theta, design.frames, start=(start.x, start.y, start.theta)
        )
    return BenchRecord(
        predicted_sigma=design.sigma if design is not None else {},
        predicted_bench_s=predicted,
        bench_s=float(span()) if callable(span) else math.nan,
        frames=frames,
        frames_per_pose=frames / kept if kept else math.nan,
    )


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


def _servo_start(session: CalibrationSession, target: Any, theta: float) -> tuple[float, float]:
    """X, Y to start servoing from: inverse kinematics when known, else the workspace centre."""
    cal, _ = session.state.snapshot()
    if cal is not None and cal.has_kinematics and cal.has_image:
        try:
            return joints_for_image_point(target, theta, kinematics_of(cal), camera_of(cal))
        except UnreachableError:
            pass
    return session.settings.workspace_x, session.settings.workspace_y


def _predictor(session: CalibrationSession, target: Any) -> PosePredictor | None:
    """The one-step servo's predictor from the active calibration (kinematics and image
    relation: eqs. 1, 8), else None (the iterative servo)."""
    cal, _ = session.state.snapshot()
    if cal is None or not (cal.has_kinematics and cal.has_image):
        return None
    return PosePredictor(kinematics_of(cal), camera_of(cal), float(target[0]), float(target[1]))


def run_self(session: CalibrationSession, req: SelfRequest) -> CalibrationOutcome:
    """Servo the tool tip to a fixed image point at each Theta_n; identify (gamma, L, tau)."""
    s = session.settings
    thetas, target, tolerance = _self_plan(session, req)
    design = _designed(session, "self", req, req.poses, SELF_CALIBRATION_POSES, target_px=target)
    if design is not None:
        thetas = design.theta
    plan = _refused_unless(resume_self, req.resume, thetas, target)
    predictor = _predictor(session, target)
    config = ServoConfig(
        tolerance_px=tolerance, gain=s.servo_gain, max_step_m=s.servo_max_step,
        max_iterations=s.servo_max_iterations,
        probe_step_m=min(s.servo_probe_step, s.servo_max_step),
    )  # fmt: skip
    todo = thetas if plan is None else [thetas[i] for i in plan.remaining]
    start = _resumed_start(session, plan, target, float(todo[0]))
    jacobian = session.state.servo_jacobian()
    jacobian = _resumed_jacobian(jacobian, plan)
    if jacobian is None and predictor is not None:
        jacobian = predictor.jacobian
    metadata: dict[str, Any] = {
        "seed": req.seed, TARGET_U_KEY: target[0], TARGET_V_KEY: target[1],
        "tolerance_px": tolerance,
        "jacobian": "known" if jacobian is not None else "estimated on line",
        "servo": "one-step" if predictor is not None else "iterative",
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


def _finish(
    session: CalibrationSession,
    cal: Calibration,
    apply: bool,
    collected: int,
    report: RunReport,
    what: str,
    failed: list[tuple[int, float, str]] | None = None,
) -> CalibrationOutcome:
    """Remember the result, activate it if asked, say what was identified."""
    session.state.remember(cal)
    path = session.activate(cal) if apply else ""
    note = f"; {len(failed)} poses failed and were left out" if failed else ""
    message = (
        summary_line(cal)
        + f" from {collected} {what}{note}; identifiability: {cal.identifiability}"
        + (f"; active, saved to {path}" if path else "")
    )
    return CalibrationOutcome(
        cal, collected, session.dataset_path, str(report.path), message, path, list(failed or [])
    )


# -- classical calibration (II-C) ---------------------------------------------------------------


@dataclass(frozen=True)
class ClassicalRequest:
    squares: int = 0  # 0 = 5
    measurements: int = 0  # 0 = 1081
    side: float = 0.0  # [m] 0 = the paper's
    seed: int = 0
    apply: bool = False
    resume: Dataset | None = None  # an interrupted run's dataset: its measurements are kept
    design: str = ""  # "" / "paper": squares, measurements as given; "optimal": designed
    target_sigma: tuple[tuple[str, float], ...] = ()  # design target (gamma ... v0)
    max_bench_s: float = 0.0  # [s] design budget, 0 = none


def run_classical(session: CalibrationSession, req: ClassicalRequest) -> CalibrationOutcome:
    """Measure the sphere along five squares with Theta varied; identify the six parameters."""
    squares = req.squares or _default_squares(session)
    count = req.measurements or CLASSICAL_MEASUREMENTS
    side = req.side or CLASSICAL_SIDE_M
    if count < squares:
        raise Refused(f"need at least one measurement per square, got {count} for {squares}")
    if not (math.isfinite(side) and side > 0):
        raise Refused(f"side must be > 0 m, got {side}")
    scale = session.state.scale()
    if not math.isfinite(scale):
        raise Refused("lambda is unknown: run CalibrateScale (apply) or load a calibration")
    centre = (session.settings.classical_centre_x, session.settings.classical_centre_y)
    design = _designed(session, "classical", req, req.measurements, CLASSICAL_MEASUREMENTS)
    if design is None:
        poses = _classical_poses(session, req, count, squares, side, centre)
    else:
        poses = design.poses()
    plan = _refused_unless(resume_classical, req.resume, poses)
    todo = _classical_todo(poses, plan)
    metadata: dict[str, Any] = {"seed": req.seed, "squares": squares, "side_m": side,
                                **_resume_metadata(plan)}  # fmt: skip
    if design is not None:
        metadata["design"] = f"optimal ({design.notes[0]}, {len(design)} measurements)"
    with session.state.lock:  # measured at rest by the scale path (model error)
        centroid_sigma = session.state.centroid_sigma
    if math.isfinite(centroid_sigma):
        metadata[CENTROID_SIGMA_KEY] = repr(centroid_sigma)  # for offline identification
    recorder = session.open_dataset(metadata)
    _copy_kept(recorder, plan)

    def progress(done: int, total: int, stage: str, **_kw: Any) -> None:
        session.progress(ProgressEvent("collect", 0.9 * done / total, measurements=recorder.count))

    progress = _after_kept(progress, plan)
    got = collect_classical(
        session.unidirectional(), todo, recorder, limits=session.limits(), progress=progress
    )
    bench = _bench_record(session, design, len(got), len(got))  # this run's own
    got = _kept_first(got, plan)
    session.collected = len(got)
    session.close_dataset()
    arrays = [np.array(a) for a in (got.x, got.y, got.theta, got.u, got.v)]
    ident = session.identify(
        identify_classical, *arrays, scale, progress=_identify_progress(session),
        seed=int(req.seed),
    )  # fmt: skip
    cal = Calibration.from_identification(ident, dataset_path=session.dataset_path)
    cal, extended = classical_model(session, cal, arrays, centroid_sigma)
    report = session.report("classical")
    report.add_note("model-error", "Model error (lack of fit)", model_error_note(cal), order=1)
    report.add_dataset(session.dataset_path)
    report.add_calibration(cal, *arrays)
    _note_resumed(report, plan, "measurements")
    if session.settings.error_model == "extended":
        report.add_extended_model(extended, str(cal.extra.get("extended_model_note", "")))
    report.write_summary()
    out = _finish(session, cal, req.apply, len(got), report, "measurements")
    out.bench = bench
    return _resumed_outcome(out, plan, "measurements")


# -- resuming an interrupted run (xyt_core.resume) -------------------------------------------
#
# The kept samples are copied first into the new run's dataset (complete on its own, and
# resumable again), only the plan's remaining poses are collected, and the identification
# uses kept + new. The collection functions themselves do not know about resuming.


def _refused_unless(planner: Any, data: Dataset | None, *args: Any) -> ResumePlan | None:
    """`planner(data, *args)`, its ResumeError a refusal (before anything moves); None: fresh."""
    if data is None:
        return None
    try:
        return planner(data, *args)
    except ResumeError as exc:
        raise Refused(f"cannot resume: {exc}") from exc


def _resumed_start(
    session: CalibrationSession, plan: ResumePlan | None, target: Any, theta: float
) -> tuple[float, float]:
    """Servo start: the known model's joints, else where the interrupted run stopped."""
    cal, _ = session.state.snapshot()
    known = cal is not None and cal.has_kinematics and cal.has_image
    if plan is not None and plan.start is not None and not known:
        return plan.start
    return _servo_start(session, target, theta)


def _resumed_jacobian(known: np.ndarray | None, plan: ResumePlan | None) -> np.ndarray | None:
    """The servo Jacobian: the known one, else the one the interrupted run recorded.

    So the kept poses' residuals are corrected as the interrupted run would have (eq. 8).
    """
    if known is not None or plan is None:
        return known
    text = plan.done.metadata.get(JACOBIAN_KEY, "").strip()
    try:
        return jacobian_from_text(text) if text else None
    except ValueError as exc:
        raise Refused(f"cannot resume: the dataset's {JACOBIAN_KEY} is malformed: {exc}") from exc


def _resume_metadata(plan: ResumePlan | None) -> dict[str, Any]:
    if plan is None:
        return {}
    return {"resumed_from": str(plan.done.path or ""), "resumed_samples": plan.collected}


def _copy_kept(recorder: Recorder, plan: ResumePlan | None) -> None:
    """Record the kept samples as they were; later self poses keep their planned number."""
    if plan is None:
        return
    d = plan.done
    for k in range(plan.collected):
        centroid = CentroidSample(bool(np.isfinite(d.u[k])), float(d.u[k]), float(d.v[k]),
                                  float(d.stamp[k]))  # fmt: skip
        joints = Joints(float(d.x[k]), float(d.y[k]), float(d.theta[k]))
        recorder.record(int(d.pose[k]), int(d.cycle[k]), joints, centroid,
                        servo_error=float(d.servo_error[k]))  # fmt: skip
    if recorder.sequence == "self":  # collect_self_calibration numbers the poses it gets
        sink, planned = recorder.sink, plan.remaining
        recorder.sink = lambda sample: sink({**sample, "pose": planned[sample["pose"]]})


def _after_kept(progress: Any, plan: ResumePlan | None) -> Any:
    """A collection's progress callback counted over the whole plan (kept ones done)."""
    if plan is None:
        return progress
    kept = plan.collected

    def shifted(done: int, total: int, stage: str, **kw: Any) -> None:
        progress(done=done + kept, total=total + kept, stage=stage, **kw)

    return shifted


def _kept_first(got: Any, plan: ResumePlan | None) -> Any:
    """The collection with the kept samples before the new ones (identified together)."""
    if plan is None:
        return got
    d = plan.done
    for name in ("x", "y", "theta", "u", "v"):
        getattr(got, name)[:0] = getattr(d, name).tolist()
    if isinstance(got, SelfCollection):
        got.servo_error[:0] = d.servo_error.tolist()
    return got


def _classical_todo(poses: list[JointPose], plan: ResumePlan | None) -> list[JointPose]:
    return poses if plan is None else [poses[i] for i in plan.remaining]


def _note_resumed(report: RunReport, plan: ResumePlan | None, what: str) -> None:
    if plan is not None:
        report.add_note(
            "resumed",
            "Resumed run",
            f"{plan.collected} {what} kept from {plan.done.path} (copied first into this "
            f"run's dataset); {len(plan.remaining)} collected now.",
        )


def _resumed_outcome(
    out: CalibrationOutcome, plan: ResumePlan | None, what: str
) -> CalibrationOutcome:
    if plan is not None:
        out.resumed = plan.collected
        out.message += f"; {plan.collected} {what} resumed from {plan.done.path}"
    return out


def _default_squares(session: CalibrationSession) -> int:
    """The paper's 5 squares, or EXTENDED_SQUARES with settings.error_model "extended"."""
    return EXTENDED_SQUARES if session.settings.error_model == "extended" else CLASSICAL_SQUARES


def _classical_poses(
    session: CalibrationSession,
    req: ClassicalRequest,
    count: int,
    squares: int,
    side: float,
    centre: tuple[float, float],
) -> list[JointPose]:
    """The paper's concentric squares; with error_model "extended" and squares left at 0 the
    extended model's grid instead (``extended_model.classical_extended_trajectory``: the same
    k × k grid over side × side at each of EXTENDED_SQUARES Θ, k = round(√(count / 12)),
    so every held-out Θ sees the same points)."""
    if session.settings.error_model != "extended" or req.squares:
        return classical_poses(count, squares, side, centre)
    k = max(2, round(math.sqrt(count / squares)))
    x, y, theta = classical_extended_trajectory(squares, k, side, centre)
    return [
        JointPose(float(x[n]), float(y[n]), float(theta[n]), n // (k * k), n % (k * k))
        for n in range(x.size)
    ]


def classical_model(
    session: CalibrationSession,
    cal: Calibration,
    arrays: list[np.ndarray],
    centroid_sigma_px: float = math.nan,
) -> tuple[Calibration, ExtendedModel | None]:
    """`classical_model_for` with the session's state, settings.error_model and
    repeatability."""
    s = session.settings
    rep = Repeatability(s.repeatability_linear, s.repeatability_rotary)
    return classical_model_for(session.state, s.error_model, cal, arrays, centroid_sigma_px, rep)


def classical_model_for(
    state: CalibrationState,
    error_model: str,
    cal: Calibration,
    arrays: list[np.ndarray],
    centroid_sigma_px: float = math.nan,
    repeatability: Repeatability | None = None,
) -> tuple[Calibration, ExtendedModel | None]:
    """λ's σ in the classical covariance (``uncertainty.with_scale_uncertainty``) and, with
    `error_model` "extended", the extended model selected on the same measurements
    (``extended_model.select_model``) in the calibration's extended_model section; with the
    measurements' centroid σ known, the model error (lack of fit) of the model used
    (``uncertainty.model_error_px``) in ``extra`` (MODEL_ERROR_KEY), which the predicted
    covariances add.

    `arrays`: the identified measurements x, y [m], theta [rad], u, v [px]. λ's σ is the
    active calibration's (same λ) or the last scale path's; unknown: the 6-name covariance
    stays. The one home of this step for ClassicalCalibrate, Identify and IdentifyDataset.
    """
    cal, model = _classical_model(state, error_model, cal, arrays)
    x, y, theta = arrays[:3]
    rms, n_params = cal.residual_rms_px, 6
    if model is not None:
        rms, n_params = model.residual_rms_px, len(model.base) + len(model.coefficients)
    rep_px = 0.0
    if repeatability is not None and len(x):
        tip = repeatability_covariance(x, y, theta, kinematics_of(cal), repeatability)
        rep_px = math.sqrt(float(np.trace(tip.mean(axis=0))) / 2.0) / cal.scale
    lack = model_error_px(rms, len(x), n_params, centroid_sigma_px, rep_px)
    if not math.isfinite(lack):
        return cal, model
    extra = {**cal.extra, MODEL_ERROR_KEY: lack, CENTROID_SIGMA_KEY: float(centroid_sigma_px)}
    return cal.with_updates(extra=extra), model


def _classical_model(
    state: CalibrationState, error_model: str, cal: Calibration, arrays: list[np.ndarray]
) -> tuple[Calibration, ExtendedModel | None]:
    """``classical_model_for`` up to the model error."""
    x, y, theta, u, v = arrays
    base, _ = state.snapshot()
    with state.lock:
        last = state.scale_sigma
    sigma = _scale_sigma_of(base, cal.scale)
    if not math.isfinite(sigma) and last is not None and last[0] == cal.scale:
        sigma = last[1]
    cal = with_scale_uncertainty(cal, x, y, theta, sigma)
    if error_model != "extended":
        return cal, None
    values = [cal.gamma, cal.length, cal.tau, cal.zeta, cal.u0, cal.v0]
    model, why = select_for_classical(x, y, theta, u, v, cal.scale, values)
    if why:
        return cal.with_updates(extra={**cal.extra, "extended_model_note": why[:300]}), None
    return cal.with_updates(extended_model=model.to_dict()), model


def _scale_sigma_of(cal: Calibration | None, scale: float) -> float:
    """σ of λ [m/px] known for the active calibration's λ (scale path, or identified)."""
    if cal is None or not math.isclose(cal.scale, scale, rel_tol=1e-12):
        return math.nan
    if "scale" in cal.parameter_names:
        return cal.sigma("scale")
    value = cal.extra.get("scale_sigma")
    return float(value) if isinstance(value, int | float) else math.nan


# -- ISO 9283 validation (IV-B) -----------------------------------------------------------------


@dataclass(frozen=True)
class ValidateRequest:
    model: str = ""  # "self", "classical" or "" (the active one)
    points: tuple[tuple[float, float], ...] = ()  # [m|px] empty = Table IV
    cycles: int = 0  # 0 = 30
    theta: float = 0.0  # [rad]

    @classmethod
    def from_lists(
        cls, model: str, points_a: Any, points_b: Any, cycles: int, theta: float
    ) -> ValidateRequest:
        """A request from the goal's two coordinate lists (Refused if their lengths differ)."""
        if len(points_a) != len(points_b):
            raise Refused(f"{len(points_a)} values in points_a but {len(points_b)} in points_b")
        return cls(model, tuple(zip(points_a, points_b, strict=True)), cycles, theta)


@dataclass
class ValidationOutcome:
    summary: ValidationSummary
    frame: str
    cycles: int
    dataset_path: str
    report_path: str
    message: str
    drift: DriftObservation | None = None  # fed to the drift model (settings.validation_drift)


def _validation_plan(session: CalibrationSession, req: ValidateRequest, model: str) -> Any:
    cycles = req.cycles or 30
    if cycles < 2:
        raise Refused(f"ISO 9283 repeatability needs at least 2 cycles, got {cycles}")
    if not math.isfinite(req.theta):
        raise Refused("theta must be finite")
    offset = -session.settings.validation_approach
    if req.points:
        frame = "robot" if model == "self" else "image"
        return ValidationPlan(frame, tuple(req.points), cycles, req.theta, (offset, offset))
    paper = ValidationPlan.paper(model, cycles, req.theta)
    return ValidationPlan(paper.frame, paper.points, cycles, req.theta, (offset, offset))


def run_validate(session: CalibrationSession, req: ValidateRequest) -> ValidationOutcome:
    """ISO 9283 AP and RP of a model, its test points reached by inverse kinematics.

    With settings.validation_drift, a classical validation of the active calibration also
    feeds its mean image error to the drift model (``drift.sequence_observation``)."""
    validated = session.state.model(req.model)
    applied = session.state.drift_estimate()  # what `compensated` applies now
    cal, _ = session.state.compensated(validated)  # drift applied
    model = cal.method
    plan = _validation_plan(session, req, model)
    if model == "classical" and not cal.has_image:
        raise Refused("the classical calibration has no image relation")
    scale = cal.scale if math.isfinite(cal.scale) else session.state.scale()
    if not math.isfinite(scale):
        raise Refused("lambda is unknown: run CalibrateScale first")
    limits = session.limits()
    extended, compensated, cal = _validation_model(session, cal)
    try:
        first = validation_joints(plan, kinematics_of(cal), camera_of(cal) if model == "classical"
                                  else None, limits, extended)[0]  # fmt: skip
    except Unreachable as exc:
        raise ProcedureError(str(exc)) from exc
    recorder = session.open_dataset({"model": model, "frame": plan.frame, "cycles": plan.cycles})
    report = session.report(f"validate-{model}")
    centroid_sigma, noise_note = _centroid_noise(session, first, plan.theta)
    report.add_note("noise", "Centroid noise of one measurement", noise_note, order=1)
    # The plan approaches every point from the same side itself; the probe poses of the
    # robot frame location go through the unidirectional rig.
    frame = None
    if model == "self":
        camera, frame, location = _locate_self_frame(
            session, cal, scale, report, centroid_sigma, store=not compensated
        )
        if compensated and extended is not None:
            cal, extended, camera, note = _reanchored_tool(
                session, cal, extended, frame, location, camera
            )
            compensated += note
    else:
        camera = camera_of(cal)

    def progress(done: int, total: int, point: int, cycle: int, **_kw: Any) -> None:
        session.progress(ProgressEvent(
            "validate", done / total, measurements=recorder.count, point=point, cycle=cycle
        ))  # fmt: skip

    got = collect_validation(
        session.rig, plan, kinematics_of(cal), camera, recorder, limits=limits,
        progress=progress, model=extended,
    )  # fmt: skip
    session.collected = recorder.count
    session.close_dataset()
    iso = iso9283_summary(np.array(plan.points), [np.array(a) for a in got.attained])
    predicted = predicted_sigmas(
        cal, plan.frame, got.joints, plan.theta, scale, session.settings, frame
    )
    summary = ValidationSummary(
        model, plan.frame, iso, scale, session.dataset_path, predicted, compensated,
        centroid_sigma,
    )  # fmt: skip
    session.events.validated(iso.points, plan.frame, camera)
    report.add_dataset(session.dataset_path)
    report.add_validation(summary)
    drift, note = _validation_drift(session, validated, plan, got.attained, applied)
    if note:
        report.add_note("drift", "Drift observation from this validation", note)
    report.write_summary()
    message = (
        f"{model} model{' (compensated)' if compensated else ''}, "
        f"{len(plan.points)} points x {plan.cycles} cycles: "
        f"AP max {summary.ap_max_m * 1e6:.3f} um, RP max {summary.rp_max_m * 1e6:.3f} um"
        + (f"; {note}" if note else "")
    )
    return ValidationOutcome(
        summary, plan.frame, plan.cycles, session.dataset_path, str(report.path), message, drift
    )


#: a classical dataset's metadata key of its measurements' centroid σ [px] (model error)
CENTROID_SIGMA_KEY = "centroid_sigma_px"


def dataset_centroid_sigma(metadata: Mapping[str, Any]) -> float:
    """The centroid σ [px] a classical dataset's header records (NaN: none, an older one)."""
    try:
        value = float(metadata.get(CENTROID_SIGMA_KEY, "nan"))
    except (TypeError, ValueError):
        return math.nan
    return value if math.isfinite(value) and value >= 0 else math.nan


def model_error_note(cal: Calibration) -> str:
    """What a classical calibration's model error is and what it came from (report)."""
    if MODEL_ERROR_KEY not in cal.extra:
        return (
            "unknown: the measurements' centroid σ is not known (CalibrateScale measures it); "
            "the predictions omit it."
        )
    return (
        f"σ = {float(cal.extra[MODEL_ERROR_KEY]):.4f} px per image axis: the residuals' "
        f"variance beyond the centroid's σ ({float(cal.extra[CENTROID_SIGMA_KEY]):.4f} px) and "
        "the repeatability's; the predicted covariances of FK, IK, MoveToolTip and Validate "
        "add it."
    )


def _centroid_noise(
    session: CalibrationSession, joints: tuple[float, float], theta: float
) -> tuple[float, str]:
    """σ [px] of one centroid measurement, and how it was had: measured at rest at `joints`
    (a validation's first test point, the scale path's first pose;
    settings.noise_frames, ``procedures.measure_noise_floor``), or settings.centroid_sigma
    assumed."""
    s = session.settings
    limits = session.limits()
    if limits is not None:
        try:
            limits.check(joints[0], joints[1], theta)
        except UnreachableError as exc:
            raise Unreachable(f"centroid noise pose unreachable: {exc}") from exc
    if s.noise_frames < NOISE_FRAMES_MIN:
        return float(s.centroid_sigma), (
            f"assumed σ = {s.centroid_sigma:.4f} px per image axis (noise_frames 0)."
        )
    floor = measure_noise_floor(session.rig, joints[0], joints[1], theta, s.noise_frames)
    return floor.sigma_px, (
        f"σ = {floor.sigma_px:.4f} px per image axis, measured from {len(floor.pixels)} "
        f"centroids at rest at joints ({joints[0] * 1e6:.1f}, {joints[1] * 1e6:.1f}) µm, "
        f"Θ {math.degrees(theta):.2f}° (successive differences); the measured errors have "
        "it beyond the tool tip's."
    )


def _validation_drift(
    session: CalibrationSession,
    validated: Calibration,
    plan: ValidationPlan,
    attained: list[Any],
    applied: tuple[np.ndarray, np.ndarray] | None,
) -> tuple[DriftObservation | None, str]:
    """With settings.validation_drift, the validation's drift observation added to the active
    calibration's drift model (it becomes active with it), and a note; else (None, "").

    Only a classical (image-frame) validation of the active calibration: its errors are
    measured against that calibration at known joints. A self validation's camera is
    located by the validation itself, which absorbs an image offset: not used."""
    if not session.settings.validation_drift:
        return None, ""
    state = session.state
    active, _ = state.snapshot()
    if validated is not active or plan.frame != "image":
        return None, "no drift observation: only a classical validation of the active one"
    errors = np.concatenate(
        [np.asarray(a, float) - np.asarray(p, float) for p, a in zip(plan.points, attained,
                                                                      strict=True)]
    )  # fmt: skip
    t_s, temperature = state.now()
    try:
        obs = sequence_observation(errors, plan.theta, active.parameters,
                                   None if applied is None else applied[0],
                                   t_s if math.isfinite(t_s) else 0.0, temperature)  # fmt: skip
        model = state.drift_model(active)
        model.add(obs)
    except DriftError as exc:
        return None, f"no drift observation: {exc}"
    session.activate(active.with_updates(drift_model=model.to_dict()))
    d, cov = np.array(obs.offset[:2]), np.array(obs.covariance)[:2, :2]
    size, sigma = length_and_sigma(d, cov)
    return obs, (
        f"drift observation: tool tip offset {size * 1e6:.3f} ± {sigma * 1e6:.3f} um against "
        f"the calibration, the drift model now holds {len(model.observations)}"
    )


def _validation_model(
    session: CalibrationSession, cal: Calibration
) -> tuple[ExtendedModel | None, str, Calibration]:
    """The extended model that places the test points, how ("" = plain), and the
    calibration the validation uses.

    Only with settings.error_model "extended" (so one bench validates a calibration both
    plain and compensated): a classical calibration with an extended_model section is
    validated through it. The self model has no image terms and its data (one image point)
    cannot identify the extended ones: it takes the robot-frame terms of the latest classical
    calibration's extended model about its own L, τ (``ExtendedModel.with_base``), and its γ
    combined with that model's (``uncertainty.combine_estimate``): γ is a robot-frame term
    too (the linear axes' non-orthogonality, degree 1 of the axis polynomials), which the
    self-calibration sees only over its 2L circle (σ several times the classical one's, and
    biased by the axes' curvature there); the measurement through the located camera stays
    plain.
    """
    if session.settings.error_model != "extended":
        return None, "", cal
    if cal.method == "classical":
        ext = cal.extended()
        return ext, (f"extended model, terms {list(ext.terms)}" if ext is not None else ""), cal
    with session.state.lock:
        classical = session.state.latest.get("classical")
    ext = classical.extended() if classical is not None else None
    if ext is None:
        return None, "", cal
    own = cal.gamma
    cal = combine_estimate(cal, "gamma", float(ext.base[0]), float(ext.std_dev[0]))
    ext = ext.with_base(gamma=cal.gamma, length=cal.length, tau=cal.tau)
    terms = [t for t in ext.terms if t in ROBOT_TERMS]
    return (
        ext,
        (
            f"robot-frame terms {terms} of the classical extended model; gamma "
            f"{math.degrees(own):.4f} deg combined with its {math.degrees(ext.base[0]):.4f} deg "
            f"-> {math.degrees(cal.gamma):.4f} deg"
        ),
        cal,
    )


def predicted_sigmas(
    cal: Calibration,
    frame: str,
    joints: list[tuple[float, float]],
    theta: float,
    scale: float,
    settings: Any,
    located: LocatedFrame | None = None,
) -> tuple[float, ...]:
    """Predicted radial σ [m] of the tool tip at each test point's joints (robot frame for a
    robot-frame plan, image frame × λ otherwise), ``uncertainty.predict_tool_tip``; a self
    model measured through its located frame (`located`) with that frame's own errors,
    ``uncertainty.located_tool_tip_covariance``."""
    rep = Repeatability(settings.repeatability_linear, settings.repeatability_rotary)
    kin_cov = cal.covariance_matrix() if cal.covariance else None
    names = list(cal.parameter_names)
    out = []
    for x, y in joints:
        if (
            located is not None
            and frame == "robot"
            and kin_cov is not None
            and all(n in names for n in ("gamma", "length", "tau"))
        ):
            idx = [names.index(n) for n in ("gamma", "length", "tau")]
            cov = located_tool_tip_covariance(
                x, y, theta, kinematics_of(cal), kin_cov[np.ix_(idx, idx)], located, rep
            )[0]
            out.append(float(radial_sigma(cov)))
            continue
        pred = predict_tool_tip(cal, x, y, theta, rep)
        out.append(pred.robot_sigma_m if frame == "robot" else pred.image_sigma_px * scale)
    return tuple(float(v) for v in out)


def _locate_self_frame(
    session: CalibrationSession,
    cal: Calibration,
    scale: float,
    report: RunReport,
    centroid_sigma: float,
    store: bool = True,
) -> tuple[CameraParameters, LocatedFrame, RobotFrameLocation]:
    """Robot frame of the self model in the image from the 0 / 180 deg rotation centre, how
    it was located (for its uncertainty) and the location itself (its probe images).
    `centroid_sigma`: [px] of one probe image's centroid (``_centroid_noise``). `store`:
    keep it as the self model's frame (and the active one's when the self model is active)."""
    s, state = session.settings, session.state
    notes = CalibrationNotes.of(cal)
    if notes.fixed_point_m is not None:
        y = notes.fixed_point_m[1] / math.cos(cal.gamma)
        x = notes.fixed_point_m[0] - y * math.sin(cal.gamma)
    else:
        x, y = s.workspace_x, s.workspace_y
    probe = RobotFrameProbe(x=x, y=y, dx=s.probe_dx)
    limits = session.limits()
    if limits is not None:
        for pose in probe.poses():
            try:
                limits.check(pose.x, pose.y, pose.theta)
            except UnreachableError as exc:
                raise Unreachable(f"robot frame probe pose unreachable: {exc}") from exc
    with state.lock:
        jac, zeta_sigma = state.scale_jacobian, state.scale_zeta_sigma
    zeta = zeta_from_jacobian(jac) if jac is not None else notes.x_axis_zeta
    if jac is None:
        zeta_sigma = math.nan
    assert session.recorder is not None
    frame = locate_frame(session.unidirectional(), probe, cal.gamma, scale, session.recorder,
                         zeta=zeta)  # fmt: skip
    report.add_note(
        "frame",
        "Robot frame of the self-calibrated model (IV-B-1)",
        f"Rotation centre (Θ = 0° / 180°) at ({frame.centre_u:.3f}, {frame.centre_v:.3f}) px "
        f"for joints ({x * 1e6:.2f}, {y * 1e6:.2f}) µm; x axis along the X stage: "
        f"ζ = {math.degrees(frame.zeta):.4f}° "
        f"({'scale path' if zeta is not None else 'probe X move'}); "
        f"origin u0 = {frame.u0:.3f} px, v0 = {frame.v0:.3f} px; λ = {scale * 1e6:.5f} µm/px.",
        order=2,
    )
    if zeta is None:  # from the probe's X move: two centres of two images each
        zeta_sigma = centroid_sigma * scale / abs(probe.dx)
    lam_sigma = _scale_sigma_of(cal, scale)
    with state.lock:
        last = state.scale_sigma
    if not math.isfinite(lam_sigma) and last is not None and math.isclose(last[0], scale):
        lam_sigma = last[1]
    frame_info = LocatedFrame(x, y, probe.theta0, scale, lam_sigma, zeta_sigma, centroid_sigma)
    camera = CameraParameters(scale, frame.zeta, frame.u0, frame.v0)
    if not store:
        return camera, frame_info, frame
    located = cal.with_updates(
        scale=scale, zeta=frame.zeta, u0=frame.u0, v0=frame.v0,
        extra={**cal.extra, **CalibrationNotes(frame_located="0/180 deg rotation centre").extra()},
    )  # fmt: skip
    with state.lock:
        state.latest["self"] = located
        is_active = state.active is cal
    if is_active:
        session.activate(located)
    return camera_of(located), frame_info, frame


def _reanchored_tool(
    session: CalibrationSession,
    cal: Calibration,
    ext: ExtendedModel,
    info: LocatedFrame,
    location: RobotFrameLocation,
    camera: CameraParameters,
) -> tuple[Calibration, ExtendedModel, CameraParameters, str]:
    """The compensated self model's L and τ re-anchored on its frame's probe images
    (``sequences.probe_tool_vector``, the extended model's displacement at the probe poses
    removed): the tool drifts with temperature between the self-calibration and the
    validation, the probe sees where it is now. L, τ's covariance becomes the probe's:
    per axis (centroid² λ² + the tip's scatter) / 4 (two pairs, each a difference over 2);
    their correlation with γ is dropped, and with the frame's origin (the same images)
    ignored.

    The located `camera`'s origin moves by the model's mean displacement at the Θ0 / Θ0 + π
    probe pair (``sequences.locate_robot_frame`` takes the mean of the two images for eq.
    1's rotation centre; the second run-out harmonic and the axes' errors at the probe are
    the same at both and move that mean): w0 −= R Δ̄ / λ (eq. 8)."""
    names = list(cal.parameter_names)
    if not cal.covariance or not {"length", "tau"} <= set(names) or len(location.pixels) != 4:
        return cal, ext, camera, ""  # nothing to re-anchor against
    probe = RobotFrameProbe(x=info.x, y=info.y, dx=session.settings.probe_dx, theta0=info.theta0)
    poses = probe.poses()
    xs, ys, ts = (np.array([getattr(p, k) for p in poses]) for k in ("x", "y", "theta"))
    kin = ext.kinematics
    plain = np.asarray(tool_tip_position(xs, ys, ts, kin), float).reshape(4, 2)
    displacement = ext.tool_tip(xs, ys, ts) - plain
    t = probe_tool_vector(location, displacement)
    centre = displacement[:2].mean(axis=0)  # (Θ0, Θ0 + π) at X: locate_robot_frame's centre
    # `camera` is `location`'s (``_locate_self_frame``): its origin moves with the model
    camera = CameraParameters(
        camera.scale, camera.zeta, *origin_with_displacement(location, displacement)
    )
    length = float(np.hypot(*t))
    tau = float(math.atan2(t[1], t[0]) - info.theta0 + cal.gamma)
    tau = cal.tau + math.remainder(tau - cal.tau, 2 * math.pi)
    rep = Repeatability(
        session.settings.repeatability_linear, session.settings.repeatability_rotary
    )
    tip = repeatability_covariance(xs, ys, ts, kin, rep)
    var = (info.centroid_sigma_px * info.scale) ** 2 + float(np.trace(tip.mean(axis=0))) / 2
    var_t = var / 4.0
    cov = cal.covariance_matrix()
    for n, v in (("length", var_t), ("tau", var_t / max(length, 1e-12) ** 2)):
        i = names.index(n)
        cov[i, :] = 0.0
        cov[:, i] = 0.0
        cov[i, i] = v
    out = cal.with_updates(
        length=length, tau=tau,
        std_dev=tuple(float(math.sqrt(max(v, 0.0))) for v in np.diag(cov)),
        covariance=tuple(tuple(float(v) for v in row) for row in cov),
    )  # fmt: skip
    note = (
        f"; L, tau re-anchored on the frame's probe: {cal.length * 1e6:.3f} -> "
        f"{length * 1e6:.3f} um, {math.degrees(cal.tau):.3f} -> {math.degrees(tau):.3f} deg; "
        f"frame origin moved by the model's displacement at the probe "
        f"({centre[0] * 1e6:+.3f}, {centre[1] * 1e6:+.3f}) um"
    )
    return out, ext.with_base(length=length, tau=tau), camera, note
