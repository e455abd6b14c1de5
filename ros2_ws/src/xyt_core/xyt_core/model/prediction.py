"""The predicted tool-tip position and its uncertainty from a calibration (no ROS import).

`predict_tool_tip` gives where the tool tip is at given joints and the covariance of
that position, from the calibration's covariance, the stage's repeatability, the
extended model's image terms and the drift model; `predict_joints` the joints that
place it at a target with the same covariance (``xyt_core.model.uncertainty`` for the
parts).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from xyt_core.model.kinematics import (
    CameraParameters,
    JointLimits,
    KinematicParameters,
    UnreachableError,
    image_rotation,
    joints_for_image_point,
    joints_for_tool_tip,
    robot_to_image,
    tool_tip_position,
)
from xyt_core.model.uncertainty import (
    _NAN22,
    _PLAIN6,
    Repeatability,
    extended_image_covariance,
    extended_tool_tip_covariance,
    image_point_covariance,
    model_error_of,
    radial_sigma,
    tool_tip_covariance,
)
from xyt_core.records.calibration import Calibration
from xyt_core.records.text import bounded

__all__ = [
    "ToolTipPrediction",
    "predict_joints",
    "predict_tool_tip",
]


@dataclass(frozen=True)
class ToolTipPrediction:
    """The tool tip at joints: robot frame [m], image [px] (NaN without an image relation),
    their predicted 2×2 covariances [m²], [px²] (NaN when the calibration has none), and
    whether the calibration's extended model (``extended_model``) was used."""

    robot: np.ndarray
    image: np.ndarray
    robot_covariance: np.ndarray
    image_covariance: np.ndarray
    extended: bool

    @property
    def robot_sigma_m(self) -> float:
        """Radial σ [m] of the robot-frame tool tip (``radial_sigma``)."""
        return float(radial_sigma(self.robot_covariance))

    @property
    def image_sigma_px(self) -> float:
        """Radial σ [px] of the image point."""
        return float(radial_sigma(self.image_covariance))


def _block(cal: Calibration, names: tuple[str, ...]) -> np.ndarray | None:
    """The covariance of `names` from the calibration's, None if any is not identified."""
    have = list(cal.parameter_names)
    if not cal.covariance or any(n not in have for n in names):
        return None
    idx = [have.index(n) for n in names]
    c = cal.covariance_matrix()[np.ix_(idx, idx)]
    return c if np.all(np.isfinite(c)) else None


def _image_block(cal: Calibration) -> np.ndarray | None:
    """6×6 (or 7×7 with λ) of the image relation; a self model's camera counts as exact."""
    with_scale = _block(cal, _PLAIN6 + ("scale",))
    if with_scale is not None:
        return with_scale
    plain = _block(cal, _PLAIN6)
    if plain is not None:
        return plain
    kin = _block(cal, ("gamma", "length", "tau"))
    if kin is None:
        return None
    out = np.zeros((6, 6))
    out[:3, :3] = kin
    return out


def _drift_parts(
    theta: float, kin: KinematicParameters, cam: CameraParameters | None, drift_cov: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Robot [m²] and image [px²] covariance from a drift state's 4×4 covariance
    (``drift.DRIFT_COMPONENTS``: the tool offset in the table frame, then δu0, δv0)."""
    c = np.asarray(drift_cov, float)
    if c.shape != (4, 4):
        raise ValueError(f"drift covariance must be 4 x 4 (drift.DRIFT_COMPONENTS), got {c.shape}")
    a = theta - kin.gamma
    table = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    robot = table @ c[:2, :2] @ table.T
    if cam is None:
        return robot, _NAN22
    jac = np.zeros((2, 4))
    jac[:, :2] = image_rotation(float(cam.zeta)) @ table / cam.scale
    jac[:, 2:] = np.eye(2)
    return robot, jac @ c @ jac.T


def predict_tool_tip(
    cal: Calibration,
    x: float,
    y: float,
    theta: float,
    repeatability: Repeatability | None = None,
    drift_cov: np.ndarray | None = None,
) -> ToolTipPrediction:
    """Forward kinematics of a calibration at joints with the predicted covariances.

    Eq. 1 (robot frame) and eq. 8 (image), or the calibration's extended model when it has
    one; covariances from its parameter covariance (λ's included when identified), the
    positioning repeatability, the model error of an image model (``model_error_of``) and,
    when given, a drift state's 4×4 covariance (drift_cov).
    """
    kin = KinematicParameters(cal.gamma, cal.length, cal.tau)
    cam = CameraParameters(cal.scale, cal.zeta, cal.u0, cal.v0) if cal.has_image else None
    ext = cal.extended()
    nan2 = np.full(2, math.nan)
    if ext is not None:
        p = ext.tool_tip(x, y, theta)[0]
        w = ext.image_point(x, y, theta)[0]
        rc = extended_tool_tip_covariance(ext, x, y, theta, repeatability)[0]
        ic = extended_image_covariance(ext, x, y, theta, repeatability)[0]
    else:
        p = np.asarray(tool_tip_position(x, y, theta, kin), float)
        w = np.asarray(robot_to_image(p, cam), float) if cam is not None else nan2
        kin_cov, img_cov = _block(cal, ("gamma", "length", "tau")), _image_block(cal)
        rc = ic = _NAN22
        if kin_cov is not None:
            rc = tool_tip_covariance(x, y, theta, kin, kin_cov, repeatability)[0]
        if cam is not None and img_cov is not None:
            ic = image_point_covariance(x, y, theta, kin, cam, img_cov, repeatability)[0]
    if cam is None:
        ic = _NAN22
    lack = model_error_of(cal)  # the image model's unmodelled error, isotropic
    if lack > 0 and cam is not None:
        rc, ic = rc + (lack * cam.scale) ** 2 * np.eye(2), ic + lack**2 * np.eye(2)
    if drift_cov is not None:
        dr, di = _drift_parts(float(theta), kin, cam, drift_cov)
        rc, ic = rc + dr, ic + di
    return ToolTipPrediction(p, w, rc, ic, ext is not None)


def predict_joints(
    cal: Calibration,
    frame: str,
    a: float,
    b: float,
    theta: float,
    limits: JointLimits | None = None,
    repeatability: Repeatability | None = None,
    drift_cov: np.ndarray | None = None,
) -> tuple[float, float, ToolTipPrediction]:
    """Inverse kinematics: X, Y [m] that put the tool tip at (a, b) in `frame` ("robot" m,
    "image" px) for Θ, within `limits`, and the prediction there (``predict_tool_tip``).

    Through the extended model when the calibration has one; UnreachableError says why not.
    """
    ext = cal.extended()
    kin = KinematicParameters(cal.gamma, cal.length, cal.tau)
    if frame == "robot":
        if ext is not None:
            xs, ys = ext.joints_for_tool_tip((a, b), theta)
        else:
            xs, ys = joints_for_tool_tip((a, b), theta, kin, limits)
    elif frame == "image":
        if not cal.has_image:
            raise UnreachableError("the active calibration has no image relation")
        if ext is not None:
            xs, ys = ext.joints_for_image_point((a, b), theta)
        else:
            cam = CameraParameters(cal.scale, cal.zeta, cal.u0, cal.v0)
            xs, ys = joints_for_image_point((a, b), theta, kin, cam, limits)
    else:
        raise UnreachableError(f"frame must be 'robot' or 'image', got {bounded(repr(frame), 40)}")
    x, y = float(np.ravel(xs)[0]), float(np.ravel(ys)[0])
    if not (math.isfinite(x) and math.isfinite(y)):
        raise UnreachableError("no finite joints put the tool tip there")
    if limits is not None:
        limits.check(x, y, theta)
    return x, y, predict_tool_tip(cal, x, y, theta, repeatability, drift_cov)
