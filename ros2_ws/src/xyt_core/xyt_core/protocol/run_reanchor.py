"""The re-anchor run on a `CalibrationSession` (`xyt_core.protocol.drift`), without ROS.

A few poses at Θ spread over the circle, each one move to the fixed image point with the
active calibration's inverse kinematics (one-step servo, ``servo.PosePredictor``),
re-estimate what drift moves (tool offset: L, τ; image origin: u0, v0) against the active
calibration; with ``apply`` the estimate joins the calibration's drift model (stored).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from xyt_core.model.kinematics import (
    CameraParameters,
    KinematicParameters,
    UnreachableError,
    joints_for_image_point,
)
from xyt_core.model.paper import IMAGE_CENTRE_PX, SELF_CALIBRATION_POSES
from xyt_core.protocol.drift import DriftError, ReanchorDesign, ReanchorResult, design_reanchor
from xyt_core.protocol.drift import estimate_reanchor as _estimate_reanchor
from xyt_core.protocol.rig import ProcedureError
from xyt_core.protocol.self_collection import collect_self_calibration
from xyt_core.protocol.servo import (
    TARGET_U_KEY,
    TARGET_V_KEY,
    PosePredictor,
    ServoConfig,
)
from xyt_core.protocol.session import CalibrationSession, ProgressEvent
from xyt_core.protocol.state import Refused, camera_of, kinematics_of
from xyt_core.records.calibration import Calibration

# -- re-anchor against drift (xyt_core.protocol.drift) ------------------------------------


@dataclass(frozen=True)
class ReanchorRequest:
    poses: int = 0  # 0 = the fewest that reach target_sigma (drift.design_reanchor)
    theta_start: float = 0.0  # [rad]
    target_sigma: float = 0.0  # [m] 0 = 0.1 um
    target: tuple[float, float] | None = None  # [px] None = the image centre
    apply: bool = False  # add the result to the calibration's drift model (stored)


@dataclass
class ReanchorOutcome:
    result: ReanchorResult
    design: ReanchorDesign
    bench_s: float  # [s] node-clock seconds the poses took (simulated seconds in simulation)
    temperature_k: float  # [K] bench temperature at the re-anchor, NaN if unknown
    t_s: float  # [s] node-clock time of the re-anchor
    calibration: Calibration  # the active calibration after (with its drift model if applied)
    dataset_path: str
    report_path: str
    message: str
    failed: list[tuple[int, float, str]] = field(default_factory=list)


def _reanchor_design(
    session: CalibrationSession, req: ReanchorRequest, base: dict[str, float]
) -> ReanchorDesign:
    """The poses (Refused if the request is bad or a pose is outside the joint limits)."""
    target = req.target if req.target is not None else IMAGE_CENTRE_PX
    sigma = req.target_sigma or 0.1e-6
    if not all(math.isfinite(v) for v in (*target, req.theta_start, sigma)) or sigma <= 0:
        raise Refused("theta_start, target_sigma and the target must be finite, sigma > 0")
    if req.poses == 1 or req.poses == 2:
        raise Refused(f"a re-anchor needs at least 3 poses, got {req.poses}")
    if req.poses > SELF_CALIBRATION_POSES:
        raise Refused(
            f"a re-anchor of {req.poses} poses is a recalibration: at most {SELF_CALIBRATION_POSES}"
        )
    try:
        design = design_reanchor(
            base, target_sigma_m=sigma, target_px=tuple(target), theta0=req.theta_start,
            max_poses=max(36, req.poses),
        )  # fmt: skip
    except DriftError as exc:
        raise Refused(str(exc)) from exc
    if req.poses:  # the poses asked for, equally spaced (design's bench time and sigma kept)
        theta = req.theta_start + 2 * math.pi * np.arange(req.poses) / req.poses
        kin = KinematicParameters(base["gamma"], base["length"], base["tau"])
        cam = CameraParameters(base["scale"], base["zeta"], base["u0"], base["v0"])
        x, y = joints_for_image_point(np.asarray(target, float), theta, kin, cam)
        design = ReanchorDesign(np.atleast_1d(x), np.atleast_1d(y), theta, math.nan,
                                math.nan, tuple(target), design.frames)  # fmt: skip
    limits = session.limits()
    if limits is not None:
        try:
            limits.check(design.x, design.y, design.theta)
        except UnreachableError as exc:
            raise Refused(f"re-anchor poses outside the joint limits: {exc}") from exc
    return design


def run_reanchor(session: CalibrationSession, req: ReanchorRequest) -> ReanchorOutcome:
    """A few poses at Θ spread over the circle, each one move (+ at most one correction) to
    the fixed image point predicted by the drift-compensated calibration; δ (tool offset,
    image offset) against the active calibration by least squares (`drift.estimate_reanchor`,
    eqs. 1 and 8); with apply, the drift model (stored in the calibration) gains it."""
    state = session.state
    cal, _ = state.snapshot()
    if cal is None or not cal.has_kinematics or not cal.has_image:
        raise Refused("re-anchor needs an active calibration with kinematics and image relation")
    base = cal.parameters
    design = _reanchor_design(session, req, base)
    current, _ = state.compensated(cal)  # aim with the drift known so far
    assert current is not None
    target = design.target_px
    predictor = PosePredictor(kinematics_of(current), camera_of(current), target[0], target[1])
    config = ServoConfig(
        tolerance_px=session.settings.servo_tolerance, max_iterations=2, accept_px=3.0,
        max_step_m=session.settings.servo_max_step,
    )  # fmt: skip
    recorder = session.open_dataset({
        TARGET_U_KEY: target[0], TARGET_V_KEY: target[1], "poses": int(design.theta.size),
        "calibration": cal.identified_at, "purpose": "re-anchor against drift",
    })  # fmt: skip
    total = int(design.theta.size)

    def progress(done: int, total: int, stage: str, **_kw: Any) -> None:
        session.progress(ProgressEvent("servo", done / total, measurements=recorder.count,
                                       pose=done))  # fmt: skip

    t0, _ = state.now()
    got = collect_self_calibration(
        session.unidirectional(), design.theta, target, (0.0, 0.0), recorder, servo=config,
        max_failed_fraction=0.0, progress=progress, predictor=predictor,
    )  # fmt: skip
    t1, temperature = state.now()
    session.collected = len(got)
    session.close_dataset()
    if len(got) < 3 or len(got) < total - 1:
        raise ProcedureError(f"re-anchor kept only {len(got)} of {total} poses")
    arrays = [np.array(a) for a in (got.x, got.y, got.theta, got.u, got.v)]
    extended = cal.extended()
    predicted = extended.image_point(*arrays[:3]) if extended is not None else None
    try:
        res = _estimate_reanchor(*arrays, base, predicted_px=predicted,
                                 reference_theta=req.theta_start)  # fmt: skip
    except DriftError as exc:
        raise ProcedureError(f"re-anchor impossible: {exc}") from exc
    bench_s = float(t1 - t0)
    after = cal
    model = state.drift_model(cal)
    if req.apply:
        model.add_reanchor(res, t1, temperature)
        after = cal.with_updates(drift_model=model.to_dict())
    report = session.report("reanchor")
    report.add_dataset(session.dataset_path)
    report.add_drift(model, res, bench_s)
    report.write_summary()
    path = session.activate(after) if req.apply else ""
    message = (
        f"tool tip drifted {res.tip_shift_m * 1e6:.3f} ± {res.tip_shift_sigma_m * 1e6:.3f} um "
        f"(tool {res.tool_drift_m * 1e6:.3f} ± {res.tool_drift_sigma_m * 1e6:.3f} um, image "
        f"{res.image_drift_px:.3f} ± {res.image_drift_sigma_px:.3f} px) from {len(got)} poses "
        f"in {bench_s:.1f} s"
        + (f"; drift model of {len(model.observations)} re-anchors, saved to {path}" if path
           else "; not applied")
    )  # fmt: skip
    return ReanchorOutcome(res, design, bench_s, float(temperature), float(t1), after,
                           session.dataset_path, str(report.path), message,
                           list(got.failed))  # fmt: skip
