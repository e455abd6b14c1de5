"""calibration_node: the graph's calibration service (ROS wiring of xyt_calibration).

Actions (feedback = progress; cancel stops the stages and keeps what was collected):
``/xyt_calibration/calibrate_scale`` (eq. 7), ``self_calibrate`` (II-B, visual servo),
``classical_calibrate`` (II-C), ``validate`` (ISO 9283, IV-B), ``move_tool_tip`` and
``identify_dataset`` (a recorded dataset of any size; feedback per DE generation),
``reanchor`` (a few poses re-estimate the drift against the active calibration;
with apply the drift model stored in the calibration gains it, and forward/inverse
kinematics, MoveToolTip and validation apply its current estimate at the bench
temperature of ``temperature_topic``; ``drift_check_period`` re-anchors periodically;
with ``validation_drift`` a classical validation is a drift observation too)
(`calibration_actions`). Services: ``identify``, ``get_calibration``,
``load_calibration``, ``save_calibration``, ``forward_kinematics``,
``inverse_kinematics`` (`calibration_services`). Topics: `calibration_outputs`. Both
objects share one `calibration_context.CalibrationContext`, built here.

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
import threading
import time
from typing import Any

from rcl_interfaces.msg import SetParametersResult
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import Temperature
from xyt_common.instance_lock import STORE_LOCK_NAME, InstanceLock
from xyt_common.rclpy_fixes import SideNode
from xyt_common.serving import Admission
from xyt_core.protocol.session import IdentificationRunner
from xyt_core.protocol.state import CalibrationState, NotDetermined
from xyt_core.records.calibration import CalibrationFileError
from xyt_core.records.data_roots import DataRoots
from xyt_core.records.store import CalibrationStore

from xyt_calibration.calibration_actions import CalibrationActions
from xyt_calibration.calibration_context import CalibrationContext, Stopping
from xyt_calibration.calibration_io import Driver, Inputs
from xyt_calibration.calibration_outputs import Outputs
from xyt_calibration.calibration_params import (
    DATA_ROOTS,
    PARAMETERS,
    check_parameters,
    declare_parameters,
    directory,
)
from xyt_calibration.calibration_services import CalibrationServices
from xyt_calibration.dataset_identify import IDENTIFICATIONS_AT_ONCE

NODE_NAME = "calibration_node"
#: [s] longest a SIGINT / SIGTERM waits for a running sequence to end with its result
STOP_WAIT_S = 20.0
#: [s] after the sequence ended, for its result response to leave
RESULT_GRACE_S = 0.5
__all__ = ["NODE_NAME", "PARAMETERS", "CalibrationNode", "main"]


class CalibrationNode(Node):
    """See the module docstring: the node owns the shared state (`CalibrationContext`) and
    composes the services and actions objects around it."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self.p: dict[str, Any] = {}
        self.p = declare_parameters(self)
        # the data roots, fixed for the node's life (the parameters are read-only)
        roots = DataRoots(
            {root: directory(self.p, param) for root, param in DATA_ROOTS.items()},
            default="store",
            create=True,
        )
        # one node per store: a second one beside a live holder ends start-up naming it
        self._store_lock = InstanceLock(
            roots.roots["store"] / STORE_LOCK_NAME, self.get_fully_qualified_name(),
            what=f"the calibration store {roots.roots['store']}",
        ).acquire()  # fmt: skip
        # /clock, joint states, centroids and session recording on a light side node:
        # on this node's executor they would delay every action and service answer
        side = SideNode(self)
        side.follow_clock()
        self.add_on_set_parameters_callback(self._on_set_parameters)
        group = ReentrantCallbackGroup()
        inputs = Inputs(self, side.node)
        driver = Driver(self, group, lambda: self.p["service_timeout"])
        known = lambda: driver.known_limits  # noqa: E731 - asked when used
        self._temperature_k = math.nan  # [K] the bench's, for the drift model
        if self.p["temperature_topic"]:
            side.node.create_subscription(
                Temperature, self.p["temperature_topic"], self._on_temperature, 10
            )
        state = CalibrationState(
            CalibrationStore(roots.roots["store"]), self._on_activated, known,
            conditions=lambda: (self.get_clock().now().nanoseconds * 1e-9, self._temperature_k),
        )  # fmt: skip
        outputs = Outputs(self, side.node, state, inputs, self.p, known)
        # the one state the services and actions share (the node reads it through ctx too)
        self.ctx = CalibrationContext(
            self, self.p, group, side, inputs, driver, roots, state, outputs,
            IdentificationRunner(), Admission("identifications", IDENTIFICATIONS_AT_ONCE),
            Stopping(),
        )  # fmt: skip
        self.calibration_services = CalibrationServices(self.ctx)
        self.calibration_actions = CalibrationActions(self.ctx)
        self._load_stored()
        self.calibration_actions.serve()
        self.calibration_services.serve()
        self.create_timer(1.0, lambda: outputs.publish_diagnostics(NODE_NAME), callback_group=group)
        self.create_timer(1.0, self.calibration_actions.drift_check, callback_group=group)
        # the driver's soft limits for the URDF, asked once the driver is there
        self._limits_timer = self.create_timer(
            1.0,
            self._limits_for_description,
            callback_group=group,
            clock=Clock(clock_type=ClockType.STEADY_TIME),
        )
        side.start()
        self.get_logger().info(
            f"calibration node up: store {state.store.directory}, data "
            f"{directory(self.p, 'data_dir')}, reports {directory(self.p, 'report_dir')}"
        )

    def _load_stored(self) -> None:
        try:
            cal = self.ctx.state.load()
            if cal is not None:
                self.get_logger().info(
                    f"loaded the {cal.method} calibration from {self.ctx.state.active_path}"
                )
        except (CalibrationFileError, NotDetermined) as exc:  # not physical, undetermined, ...
            self.get_logger().error(f"stored calibration not made active: {exc}")
        self.ctx.outputs.publish_calibration()
        self.ctx.outputs.publish_drift_history()

    # -- parameters and state ----------------------------------------------------------------

    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        values = {p.name: p.value for p in params if p.name in PARAMETERS}
        problems = check_parameters(values)
        if problems:
            return SetParametersResult(successful=False, reason="; ".join(problems))
        if self.p:
            self.p.update(values)
            if "publish_markers" in values:
                self.ctx.outputs.switch_markers(bool(values["publish_markers"]))
        return SetParametersResult(successful=True)

    def _on_temperature(self, msg: Temperature) -> None:
        """The bench temperature (sensor_msgs/Temperature is in degC) in K."""
        if math.isfinite(msg.temperature):
            self._temperature_k = float(msg.temperature) + 273.15

    def _on_activated(self, cal: Any, path: str) -> None:
        self.ctx.outputs.publish_calibration()
        self.get_logger().info(f"active calibration: {cal.method} ({path})")

    def _limits_for_description(self) -> None:
        """Timer: once the driver answers, its soft limits go into the URDF (asked once)."""
        if self.ctx.driver.known_limits is None:
            if not self.ctx.driver.info_client.service_is_ready():
                return  # the driver is not up yet: ask again on the next tick
            if self.ctx.driver.limits() is None:
                return
        self._limits_timer.cancel()
        self.ctx.outputs.publish_robot_description()

    def stop_sequences(self, signal_name: str, timeout: float = STOP_WAIT_S) -> None:
        """On SIGINT / SIGTERM (`node_runner.run_node`'s on_stop, the node still spinning):
        a running sequence ends aborted, saying why and where its samples are, its session
        bag flushed and closed; waits for that at most `timeout` s."""
        self.ctx.stopping.reason = f"calibration_node shutting down ({signal_name})"
        running = self.ctx.state.busy
        if running is None:
            return
        self.get_logger().warning(f"{self.ctx.stopping.reason}: ending {running}")
        idle, deadline = threading.Event(), time.monotonic() + timeout
        while self.ctx.state.busy is not None and time.monotonic() < deadline:
            idle.wait(0.05)
        if self.ctx.state.busy is not None:
            self.get_logger().error(f"{running} did not end within {timeout:g} s")
            return
        # the result goes out on an executor task scheduled as the goal ended
        idle.wait(RESULT_GRACE_S)

    def destroy_node(self) -> None:
        self.ctx.runner.shutdown()
        self.ctx.side.stop()
        super().destroy_node()
        self._store_lock.release()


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
        on_stop=lambda node, signal_name: node.stop_sequences(signal_name),
    )


if __name__ == "__main__":
    sys.exit(main())
