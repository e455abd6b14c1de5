"""calibration_node's services, around the node's `calibration_context.CalibrationContext`.

``identify`` (a dataset of at most `dataset_identify.MAX_SERVICE_ROWS` rows; larger
ones through the ``identify_dataset`` action), ``get_calibration``,
``load_calibration``, ``save_calibration``, ``forward_kinematics`` and
``inverse_kinematics``. Each answers a refusal naming what was wrong.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from xyt_common.guard import guard_service
from xyt_common.serving import create_service, request_problem
from xyt_core.model.kinematics import JointLimits, UnreachableError
from xyt_core.model.prediction import ToolTipPrediction, predict_joints, predict_tool_tip
from xyt_core.model.uncertainty import Repeatability
from xyt_core.protocol.state import NotDetermined
from xyt_core.records.calibration import Calibration, calibration_yaml, read_calibration
from xyt_core.records.calibration_checks import CalibrationError
from xyt_core.records.data_roots import DataPathError
from xyt_core.records.text import bounded, bounded_path
from xyt_interfaces.srv import (
    ForwardKinematics,
    GetCalibration,
    Identify,
    InverseKinematics,
    LoadCalibration,
    SaveCalibration,
)

from xyt_calibration.calibration_context import CalibrationContext
from xyt_calibration.calibration_outputs import NS
from xyt_calibration.dataset_identify import MAX_SERVICE_ROWS, IdentifyRequest, identify_dataset

#: kinematics requests beyond these are refused: no XYΘ stage travels a metre [m, rad]
MAX_ABS_POSITION_M = 1.0
MAX_ABS_ANGLE_RAD = 1000.0
FRAME_ROBOT = InverseKinematics.Request.FRAME_ROBOT
FRAME_IMAGE = InverseKinematics.Request.FRAME_IMAGE


def out_of_range(**values: float) -> str:
    """Why a kinematics request's positions [m] or angle [rad] are meaningless, or ''."""
    for name, value in values.items():
        limit = MAX_ABS_ANGLE_RAD if name == "theta" else MAX_ABS_POSITION_M
        unit = "rad" if name == "theta" else "m"
        if not math.isfinite(value):
            return f"{name} must be finite, got {value!r}"
        if abs(value) > limit:
            return f"|{name}| = {abs(value):.3g} {unit} is beyond {limit:g} {unit}: refused"
    return ""


def repeatability(p: dict[str, Any]) -> Repeatability:
    """The positioning repeatability of the node's parameters (predicted covariances)."""
    return Repeatability.from_settings(p)


def tool_tip_joints(
    cal: Calibration,
    frame: str,
    a: float,
    b: float,
    theta: float,
    limits: Callable[[], JointLimits | None],
    rep: Repeatability | None = None,
    drift_cov: np.ndarray | None = None,
) -> tuple[float, float, ToolTipPrediction]:
    """X, Y [m] that put the tool tip at (a, b) in `frame` ("robot" m, "image" px), and the
    predicted tool tip there with its covariances (``uncertainty.predict_joints``).

    Inverse kinematics of eq. 1 (robot frame) or of eqs. 1 and 8 (image frame), through the
    calibration's extended model when it has one, within the joint limits `limits()` asks
    the driver for; `drift_cov`: the applied drift estimate's 4×4 covariance, added to the
    predicted ones. UnreachableError says why not.
    """
    return predict_joints(cal, frame, a, b, theta, limits(), rep, drift_cov)


def fill_covariances(response: Any, prediction: ToolTipPrediction) -> None:
    """robot_covariance [m²], image_covariance [px²] (row-major) of a response or result."""
    response.robot_covariance = [float(v) for v in prediction.robot_covariance.ravel()]
    response.image_covariance = [float(v) for v in prediction.image_covariance.ravel()]


class CalibrationServices:
    """calibration_node's services around its `CalibrationContext` (`serve` creates them)."""

    def __init__(self, ctx: CalibrationContext) -> None:
        self.ctx = ctx

    def serve(self) -> None:
        """The services, under ``/xyt_calibration``."""
        node = self.ctx.node
        for srv_type, name, callback in (
            (Identify, "identify", self._on_identify),
            (GetCalibration, "get_calibration", self._on_get_calibration),
            (LoadCalibration, "load_calibration", self._on_load_calibration),
            (SaveCalibration, "save_calibration", self._on_save_calibration),
            (ForwardKinematics, "forward_kinematics", self._on_forward_kinematics),
            (InverseKinematics, "inverse_kinematics", self._on_inverse_kinematics),
        ):
            create_service(
                node, srv_type, f"{NS}/{name}",
                guard_service(node, name, callback, check=request_problem),
                callback_group=self.ctx.group,
            )  # fmt: skip

    def _on_identify(self, request: Identify.Request, response: Identify.Response) -> Any:
        req = IdentifyRequest(
            request.method, request.dataset_path, request.scale, int(request.seed), request.apply
        )
        with self.ctx.identifications.admit():  # beyond the bound: "busy: ..." at once
            outcome = identify_dataset(
                req, self.ctx.roots, self.ctx.state, self.ctx.runner,
                timeout=self.ctx.p["identify_timeout"], max_rows=MAX_SERVICE_ROWS,
                error_model=self.ctx.p["error_model"], repeatability=repeatability(self.ctx.p),
            )  # fmt: skip
        response.success, response.message = outcome.success, outcome.message
        response.calibration = self.ctx.outputs.calibration_msg(outcome.calibration)
        return response

    def _on_get_calibration(self, _request: Any, response: GetCalibration.Response) -> Any:
        cal, path = self.ctx.state.snapshot()
        response.success = cal is not None
        response.message = f"{cal.method} calibration" if cal else "no active calibration"
        response.calibration = self.ctx.outputs.calibration_msg(cal)
        response.path = path
        return response

    def _on_load_calibration(
        self, request: LoadCalibration.Request, response: LoadCalibration.Response
    ) -> Any:
        response.calibration = self.ctx.outputs.calibration_msg(None)
        store = self.ctx.state.store
        try:
            # inside the roots, no link followed, bounded, regular files only, UTF-8, every
            # value checked (field named)
            if request.path:
                cal = read_calibration(request.path, self.ctx.roots)
                path = self.ctx.roots.resolve(request.path)
            else:
                cal, path = store.load(), store.active_path
                if cal is None:
                    raise DataPathError(f"no stored calibration in {bounded_path(store.directory)}")
        except (CalibrationError, DataPathError) as exc:
            response.success = False
            response.message = bounded(f"refused: {exc}")
            return response
        try:
            self.ctx.state.activate(cal, str(path))
        except NotDetermined as exc:  # the one activation gate, as Identify(apply)
            response.success = False
            response.message = bounded(str(exc))
            return response
        response.success = True
        response.message = bounded(f"loaded the {cal.method} calibration from {bounded_path(path)}")
        response.calibration = self.ctx.outputs.calibration_msg(cal)
        return response

    def _on_save_calibration(
        self, request: SaveCalibration.Request, response: SaveCalibration.Response
    ) -> Any:
        cal, _ = self.ctx.state.snapshot()
        if cal is None:
            response.success = False
            response.message = "no active calibration to save"
            return response
        try:
            if request.path:
                if request.path.endswith("/") or Path(request.path).suffix not in (".yaml", ".yml"):
                    raise DataPathError(
                        f"a calibration is saved as .yaml or .yml, got {bounded_path(request.path)}"
                    )
                # inside the roots, existing folders only, atomic, mode 0o644
                path = str(self.ctx.roots.write_text(request.path, calibration_yaml(cal)))
            else:
                path = str(self.ctx.state.store.save(cal, self.ctx.driver.known_limits))
        except (DataPathError, OSError) as exc:
            response.success = False
            response.message = bounded(f"refused: cannot save: {exc}")
            return response
        with self.ctx.state.lock:
            self.ctx.state.active_path = path
        response.success = True
        response.path = path
        response.message = bounded(f"saved the {cal.method} calibration to {bounded_path(path)}")
        return response

    def _on_forward_kinematics(
        self, request: ForwardKinematics.Request, response: ForwardKinematics.Response
    ) -> Any:
        cal, drift_cov = self.ctx.state.compensated_with_covariance()  # drift model applied
        response.drift_compensated = drift_cov is not None
        response.robot_x = response.robot_y = response.u = response.v = math.nan
        if cal is None or not cal.has_kinematics:
            response.success = False
            response.message = "no active calibration with kinematic parameters"
            return response
        problem = out_of_range(x=request.x, y=request.y, theta=request.theta)
        if problem:
            response.success = False
            response.message = problem
            return response
        pred = predict_tool_tip(
            cal, request.x, request.y, request.theta, repeatability(self.ctx.p), drift_cov
        )
        p = pred.robot
        response.success = bool(np.all(np.isfinite(p)))
        response.robot_x, response.robot_y = float(p[0]), float(p[1])
        response.has_image = cal.has_image
        if cal.has_image:
            response.u, response.v = float(pred.image[0]), float(pred.image[1])
        fill_covariances(response, pred)
        response.message = "ok" if response.success else "joints must be finite"
        if pred.extended:
            response.message += " (extended model)"
        return response

    def _on_inverse_kinematics(
        self, request: InverseKinematics.Request, response: InverseKinematics.Response
    ) -> Any:
        cal, drift_cov = self.ctx.state.compensated_with_covariance()  # drift model applied
        response.drift_compensated = drift_cov is not None
        response.x = response.y = math.nan
        response.theta = request.theta
        if cal is None or not cal.has_kinematics:
            response.success = False
            response.message = "no active calibration with kinematic parameters"
            return response
        try:
            if not all(math.isfinite(v) for v in (request.a, request.b, request.theta)):
                raise UnreachableError("target and theta must be finite")
            problem = out_of_range(theta=request.theta)
            if request.frame == FRAME_ROBOT:
                problem = problem or out_of_range(a=request.a, b=request.b)
            if problem:
                raise UnreachableError(problem)
            x, y, pred = tool_tip_joints(
                cal, request.frame, request.a, request.b, request.theta, self.ctx.driver.limits,
                repeatability(self.ctx.p), drift_cov,
            )  # fmt: skip
        except UnreachableError as exc:
            response.success = False
            response.message = bounded(str(exc))
            return response
        response.success = True
        response.x, response.y = float(x), float(y)
        fill_covariances(response, pred)
        response.message = "ok (extended model)" if pred.extended else "ok"
        return response
