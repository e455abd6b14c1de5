"""What the calibration runs on a `CalibrationSession` share, without ROS.

One module per run: ``run_scale`` (eq. 7), ``run_self`` (§II-B), ``run_classical``
(§II-C), ``run_validate`` (ISO 9283, §IV-B) and ``run_reanchor`` (drift). Each takes a
request (the action goal's fields, 0 = default), refuses one it cannot run
(`state.Refused`, before anything moves), collects with
`xyt_core.protocol.procedures`, identifies, writes the report, activates when asked and
returns a typed outcome. This module holds their common parts: the outcome and bench
record, the optimal-design choice, resuming an interrupted run, the centroid noise.

Self and classical runs take ``design``: "" or "paper" (the paper's protocol, as
given), or "optimal" (poses chosen by ``xyt_core.design.optimal`` from the active
calibration as prior, for a target σ, a count or a bench-time budget, refused before
any motion when unreachable, the predicted σ reported as a "design" progress event).
Both report bench time (the rig's clock, first move to last frame) and frames
(`BenchRecord`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from xyt_core.design.optimal import design_classical, design_self_calibration
from xyt_core.design.result import Design, DesignError
from xyt_core.model.kinematics import (
    UnreachableError,
    joints_for_image_point,
)
from xyt_core.model.parameters import format_parameter
from xyt_core.model.uncertainty import (
    MODEL_ERROR_KEY,
    NOISE_FRAMES_MIN,
)
from xyt_core.protocol.procedures import measure_noise_floor
from xyt_core.protocol.resume import ResumeError, ResumePlan
from xyt_core.protocol.rig import BenchClock, CentroidSample, Joints, Recorder, Unreachable
from xyt_core.protocol.self_collection import SelfCollection
from xyt_core.protocol.sequences import (
    JointPose,
)
from xyt_core.protocol.servo import (
    JACOBIAN_KEY,
    jacobian_from_text,
)
from xyt_core.protocol.session import CalibrationSession, ProgressEvent
from xyt_core.protocol.state import NotDetermined, Refused, camera_of, kinematics_of
from xyt_core.records.calibration import Calibration
from xyt_core.records.dataset import Dataset
from xyt_core.records.report import RunReport

__all__ = [
    "BenchRecord",
    "CalibrationOutcome",
    "DESIGN_OPTIMAL",
    "DESIGN_PAPER",
    "CENTROID_SIGMA_KEY",
    "dataset_centroid_sigma",
    "model_error_note",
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


@dataclass
class BenchRecord:
    """What a collection cost and what its design predicted."""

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
    not_applied: str = ""  # apply was asked and refused (`state.activation_refusal`): why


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
    """Bench seconds and frames of the collection: the rig's when it is a `BenchClock`
    (RosRig), else `frames` and no clock.

    The predicted bench seconds are the design's from where the stages were when the
    first move went out (the rig's `start_joints`), as `bench_span_s` counts them: the
    design's own `bench_s` starts at its first pose (on the simulator the travel there
    took up to 6 s of Θ, about what was missing from the prediction)."""
    clock = session.rig if isinstance(session.rig, BenchClock) else None
    used = clock.frames_used if clock is not None else None
    frames = int(used) if isinstance(used, int) and used > 0 else frames
    predicted = float(design.bench_s) if design is not None else math.nan
    start = clock.start_joints if clock is not None else None
    if design is not None and len(design) and isinstance(start, Joints):
        predicted = session.settings.timing().sequence_s(
            design.x, design.y, design.theta, design.frames, start=(start.x, start.y, start.theta)
        )
    return BenchRecord(
        predicted_sigma=design.sigma if design is not None else {},
        predicted_bench_s=predicted,
        bench_s=float(clock.bench_span_s()) if clock is not None else math.nan,
        frames=frames,
        frames_per_pose=frames / kept if kept else math.nan,
    )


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
    refusal = ""
    try:
        path = session.activate(cal) if apply else ""
    except NotDetermined as exc:  # the one activation gate: reported, not made active
        path, refusal = "", str(exc)
    note = f"; {len(failed)} poses failed and were left out" if failed else ""
    message = (
        summary_line(cal)
        + f" from {collected} {what}{note}; identifiability: {cal.identifiability}"
        + (f"; active, saved to {path}" if path else "")
    )
    if refusal:  # first: a bounded message keeps its head
        message = f"{refusal}; {message}"
    return CalibrationOutcome(
        cal, collected, session.dataset_path, str(report.path), message, path,
        list(failed or []), not_applied=refusal,
    )  # fmt: skip


# -- resuming an interrupted run (xyt_core.protocol.resume)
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


def _servo_start(session: CalibrationSession, target: Any, theta: float) -> tuple[float, float]:
    """X, Y to start servoing from: inverse kinematics when known, else the workspace centre."""
    cal, _ = session.state.snapshot()
    if cal is not None and cal.has_kinematics and cal.has_image:
        try:
            return joints_for_image_point(target, theta, kinematics_of(cal), camera_of(cal))
        except UnreachableError:
            pass
    return session.settings.workspace_x, session.settings.workspace_y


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


def _scale_sigma_of(cal: Calibration | None, scale: float) -> float:
    """σ of λ [m/px] known for the active calibration's λ (scale path, or identified)."""
    if cal is None or not math.isclose(cal.scale, scale, rel_tol=1e-12):
        return math.nan
    if "scale" in cal.parameter_names:
        return cal.sigma("scale")
    value = cal.extra.get("scale_sigma")
    return float(value) if isinstance(value, int | float) else math.nan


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
