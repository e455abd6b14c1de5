"""calibration_node: the graph's calibration service (ROS wiring of xyt_calibration).

Actions (feedback = progress; cancel stops the stages and keeps what was collected):
``/xyt_calibration/calibrate_scale`` (eq. 7), ``self_calibrate`` (II-B, visual servo),
``classical_calibrate`` (II-C), ``validate`` (ISO 9283, IV-B), ``move_tool_tip`` and
``identify_dataset`` (a recorded dataset of any size; feedback per DE generation),
``reanchor`` (issue 11: a few poses re-estimate the drift against the active calibration;
with apply the drift model stored in the calibration gains it, and forward/inverse
kinematics, MoveToolTip and validation apply its current estimate at the bench
temperature of ``temperature_topic``; ``drift_check_period`` re-anchors periodically;
with ``validation_drift`` a classical validation is a drift observation too).
Services: ``identify``, ``get_calibration``, ``load_calibration``,
``save_calibration``, ``forward_kinematics``, ``inverse_kinematics``
(`calibration_services`). Topics: `calibration_outputs`.

The node is wiring: the runs are `xyt_core.protocol.run_*` on a ROS-free
`xyt_core.protocol.session.CalibrationSession`; each action callback here turns the goal into
the run's request, the session's progress into feedback and its outcome (or the
partial result of a failure) into the result. The rig (`calibration_io.RosRig`) moves
through the driver's ``/xyt/move_joints`` action and takes centroids from
``/xyt/centroid``, trusting only frames stamped after the move that preceded them
had finished. Identification runs in a worker thread so the executor keeps serving.
Every wait has a timeout and ends the action with a reason (unreachable point,
sphere out of view, vision silent, driver abort). Parameters: `calibration_params`.
"""

from __future__ import annotations

import math
import sys
from typing import Any

from rcl_interfaces.msg import SetParametersResult
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import Temperature
from xyt_common.guard import guard_cancel, guard_execute, guard_goal, guard_service
from xyt_common.rclpy_fixes import SafeActionServer, SideNode
from xyt_core.protocol.session import IdentificationRunner
from xyt_core.protocol.state import CalibrationState
from xyt_core.records.calibration import CalibrationFileError
from xyt_core.records.data_roots import DataRoots
from xyt_core.records.store import CalibrationStore
from xyt_interfaces.action import (
    CalibrateScale,
    ClassicalCalibrate,
    IdentifyDataset,
    MoveToolTip,
    Reanchor,
    SelfCalibrate,
    Validate,
)
from xyt_interfaces.srv import (
    ForwardKinematics,
    GetCalibration,
    Identify,
    InverseKinematics,
    LoadCalibration,
    SaveCalibration,
)

from xyt_calibration.calibration_actions import CalibrationActions
from xyt_calibration.calibration_io import Driver, Inputs
from xyt_calibration.calibration_outputs import NS, Outputs
from xyt_calibration.calibration_params import (
    DATA_ROOTS,
    PARAMETERS,
    check_parameters,
    declare_parameters,
    directory,
)
from xyt_calibration.calibration_services import CalibrationServices

NODE_NAME = "calibration_node"
__all__ = ["NODE_NAME", "PARAMETERS", "CalibrationNode", "main"]


class CalibrationNode(CalibrationActions, CalibrationServices, Node):
    """See the module docstring."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self.p: dict[str, Any] = {}
        self.p = declare_parameters(self)
        # /clock, joint states, centroids and session recording on a light side node:
        # on this node's executor they would delay every action and service answer
        self.side = SideNode(self)
        self.side.follow_clock()
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.group = ReentrantCallbackGroup()
        self.inputs = Inputs(self, self.side.node)
        self.driver = Driver(self, self.group, lambda: self.p["service_timeout"])
        # the data roots, fixed for the node's life (the parameters are read-only)
        self.roots = DataRoots(
            {root: directory(self.p, param) for root, param in DATA_ROOTS.items()},
            default="store",
            create=True,
        )
        known = lambda: self.driver.known_limits  # noqa: E731 - asked when used
        self._temperature_k = math.nan  # [K] the bench's, for the drift model
        if self.p["temperature_topic"]:
            self.side.node.create_subscription(
                Temperature, self.p["temperature_topic"], self._on_temperature, 10
            )
        self.state = CalibrationState(
            CalibrationStore(self.roots.roots["store"]), self._on_activated, known,
            conditions=lambda: (self.get_clock().now().nanoseconds * 1e-9, self._temperature_k),
        )  # fmt: skip
        self.outputs = Outputs(self, self.side.node, self.state, self.inputs, self.p, known)
        self.runner = IdentificationRunner()
        self._load_stored()
        self._serve()
        self.create_timer(
            1.0, lambda: self.outputs.publish_diagnostics(NODE_NAME), callback_group=self.group
        )
        self.create_timer(1.0, self._drift_check, callback_group=self.group)
        # the driver's soft limits for the URDF, asked once the driver is there
        self._limits_timer = self.create_timer(
            1.0,
            self._limits_for_description,
            callback_group=self.group,
            clock=Clock(clock_type=ClockType.STEADY_TIME),
        )
        self.side.start()
        self.get_logger().info(
            f"calibration node up: store {self.state.store.directory}, data "
            f"{directory(self.p, 'data_dir')}, reports {directory(self.p, 'report_dir')}"
        )

    def _load_stored(self) -> None:
        try:
            cal = self.state.load()
            if cal is not None:
                self.get_logger().info(
                    f"loaded the {cal.method} calibration from {self.state.active_path}"
                )
        except CalibrationFileError as exc:  # not physical, not YAML, ...: not made active
            self.get_logger().error(f"stored calibration not made active: {exc}")
        self.outputs.publish_calibration()
        self.outputs.publish_drift_history()

    def _serve(self) -> None:
        for action_type, name, execute in (
            (CalibrateScale, "calibrate_scale", self._execute_scale),
            (SelfCalibrate, "self_calibrate", self._execute_self),
            (ClassicalCalibrate, "classical_calibrate", self._execute_classical),
            (Validate, "validate", self._execute_validate),
            (MoveToolTip, "move_tool_tip", self._execute_move_tool_tip),
            (Reanchor, "reanchor", self._execute_reanchor),
        ):
            SafeActionServer(
                self,
                action_type,
                f"{NS}/{name}",
                guard_execute(self, name, self._guarded(action_type, execute), action_type.Result),
                goal_callback=guard_goal(self, name),
                cancel_callback=guard_cancel(self, name),
                callback_group=self.group,
            )
        SafeActionServer(
            self,
            IdentifyDataset,
            f"{NS}/identify_dataset",
            guard_execute(
                self, "identify_dataset", self._execute_identify_dataset, IdentifyDataset.Result
            ),
            goal_callback=guard_goal(self, "identify_dataset"),
            cancel_callback=guard_cancel(self, "identify_dataset"),
            callback_group=self.group,
        )
        for srv_type, name, callback in (
            (Identify, "identify", self._on_identify),
            (GetCalibration, "get_calibration", self._on_get_calibration),
            (LoadCalibration, "load_calibration", self._on_load_calibration),
            (SaveCalibration, "save_calibration", self._on_save_calibration),
            (ForwardKinematics, "forward_kinematics", self._on_forward_kinematics),
            (InverseKinematics, "inverse_kinematics", self._on_inverse_kinematics),
        ):
            self.create_service(
                srv_type, f"{NS}/{name}", guard_service(self, name, callback),
                callback_group=self.group,
            )  # fmt: skip

    # -- parameters and state ----------------------------------------------------------------

    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        values = {p.name: p.value for p in params if p.name in PARAMETERS}
        problems = check_parameters(values)
        if problems:
            return SetParametersResult(successful=False, reason="; ".join(problems))
        if self.p:
            self.p.update(values)
            if "publish_markers" in values:
                self.outputs.switch_markers(bool(values["publish_markers"]))
        return SetParametersResult(successful=True)

    def _on_temperature(self, msg: Temperature) -> None:
        """The bench temperature (sensor_msgs/Temperature is in degC) in K."""
        if math.isfinite(msg.temperature):
            self._temperature_k = float(msg.temperature) + 273.15

    def _on_activated(self, cal: Any, path: str) -> None:
        self.outputs.publish_calibration()
        self.get_logger().info(f"active calibration: {cal.method} ({path})")

    def _limits_for_description(self) -> None:
        """Timer: once the driver answers, its soft limits go into the URDF (asked once)."""
        if self.driver.known_limits is None:
            if not self.driver.info_client.service_is_ready():
                return  # the driver is not up yet: ask again on the next tick
            if self.driver.limits() is None:
                return
        self._limits_timer.cancel()
        self.outputs.publish_robot_description()

    def destroy_node(self) -> None:
        self.runner.shutdown()
        self.side.stop()
        super().destroy_node()


def main(argv: list[str] | None = None) -> int:
    """Run the calibration node (parameters: see PARAMETERS, or --help)."""
    from xyt_common.node_runner import parameter_help, run_node

    return run_node(
        "calibration_node",
        "xyt calibration node: scale, self and classical calibration, ISO 9283 "
        "validation, kinematics services. " + parameter_help(PARAMETERS),
        CalibrationNode,
        argv,
        threads=8,
    )


if __name__ == "__main__":
    sys.exit(main())
