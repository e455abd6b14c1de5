"""The classical calibration run (paper §II-C) on a `CalibrationSession`, without ROS.

Measures the image position at the poses of the sequence (the paper's 1081 on five
squares, or an optimal design), identifies γ, L, τ, ζ, u0, v0 (eq. 8) and, with
the extended error model, selects its terms.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from xyt_core.identification.extended_basis import EXTENDED_SQUARES, MIN_EXTENDED_THETAS
from xyt_core.identification.extended_model import ExtendedModel, classical_extended_trajectory
from xyt_core.identification.extended_selection import select_for_classical
from xyt_core.identification.solver import identify_classical
from xyt_core.model.paper import (
    CLASSICAL_MEASUREMENTS,
    CLASSICAL_SIDE_M,
    CLASSICAL_SQUARES,
)
from xyt_core.model.uncertainty import (
    MODEL_ERROR_KEY,
    Repeatability,
    model_error_px,
    repeatability_covariance,
    with_scale_uncertainty,
)
from xyt_core.protocol.procedures import (
    collect_classical,
)
from xyt_core.protocol.resume import resume_classical
from xyt_core.protocol.run_common import (
    CENTROID_SIGMA_KEY,
    CalibrationOutcome,
    _after_kept,
    _bench_record,
    _classical_todo,
    _copy_kept,
    _designed,
    _finish,
    _identify_progress,
    _kept_first,
    _note_resumed,
    _refused_unless,
    _resume_metadata,
    _resumed_outcome,
    _scale_sigma_of,
    model_error_note,
)
from xyt_core.protocol.sequences import (
    JointPose,
    classical_poses,
)
from xyt_core.protocol.session import CalibrationSession, ProgressEvent
from xyt_core.protocol.state import CalibrationState, Refused, kinematics_of
from xyt_core.records.calibration import Calibration
from xyt_core.records.dataset import Dataset

__all__ = [
    "ClassicalRequest",
    "classical_model_for",
    "run_classical",
]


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
    # the extended model's terms need Θ spread: a design with fewer distinct Θ would leave
    # it unidentified (a 90 bench s design chose 3 levels: the model stayed plain)
    extended = session.settings.error_model == "extended"
    design = _designed(session, "classical", req, req.measurements, CLASSICAL_MEASUREMENTS,
                       min_thetas=MIN_EXTENDED_THETAS if extended else 0)  # fmt: skip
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
    rep = Repeatability.from_settings(s)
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
