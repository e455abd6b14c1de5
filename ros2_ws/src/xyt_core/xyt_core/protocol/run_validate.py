"""The ISO 9283 validation run (paper §IV-B) on a `CalibrationSession`, without ROS.

Places the tool tip at the test points by inverse kinematics of the chosen model,
measures where it went, and gives AP and RP with the predicted σ of each point.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from xyt_core.identification.extended_basis import ROBOT_TERMS
from xyt_core.identification.extended_model import ExtendedModel
from xyt_core.model.iso9283 import ValidationSummary, iso9283_summary
from xyt_core.model.kinematics import (
    CameraParameters,
    UnreachableError,
    tool_tip_position,
)
from xyt_core.model.prediction import predict_tool_tip
from xyt_core.model.uncertainty import (
    LocatedFrame,
    Repeatability,
    combine_estimate,
    located_tool_tip_covariance,
    radial_sigma,
    repeatability_covariance,
)
from xyt_core.protocol.drift import (
    DriftError,
    DriftObservation,
    length_and_sigma,
    sequence_observation,
)
from xyt_core.protocol.procedures import (
    collect_validation,
    locate_frame,
    validation_joints,
    zeta_from_jacobian,
)
from xyt_core.protocol.rig import ProcedureError, Unreachable
from xyt_core.protocol.run_common import _centroid_noise, _scale_sigma_of
from xyt_core.protocol.sequences import (
    RobotFrameLocation,
    RobotFrameProbe,
    ValidationPlan,
    origin_with_displacement,
    probe_tool_vector,
)
from xyt_core.protocol.session import CalibrationSession, ProgressEvent
from xyt_core.protocol.state import CalibrationNotes, Refused, camera_of, kinematics_of
from xyt_core.records.calibration import Calibration
from xyt_core.records.report import RunReport

__all__ = [
    "ValidateRequest",
    "ValidationOutcome",
    "run_validate",
]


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
    rep = Repeatability.from_settings(settings)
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
    rep = Repeatability.from_settings(session.settings)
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
