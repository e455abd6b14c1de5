"""The scale-factor run (eq. 7) on a `CalibrationSession`, without ROS.

Moves the stage by known increments along X and Y, measures the image displacement
and gives λ [m/px] with its σ and ζ from the same increments.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from xyt_core.model.kinematics import (
    ScaleFactor,
)
from xyt_core.model.uncertainty import (
    scale_sigma,
)
from xyt_core.protocol.procedures import (
    collect_scale,
    jacobian_from_increments,
    zeta_from_jacobian,
    zeta_sigma_from_increments,
)
from xyt_core.protocol.run_common import _centroid_noise
from xyt_core.protocol.sequences import (
    ScalePath,
    scale_from_path,
)
from xyt_core.protocol.session import CalibrationSession, ProgressEvent
from xyt_core.protocol.state import CalibrationNotes, Refused
from xyt_core.records.calibration import Calibration

__all__ = [
    "ScaleOutcome",
    "ScaleRequest",
    "run_scale",
]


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
