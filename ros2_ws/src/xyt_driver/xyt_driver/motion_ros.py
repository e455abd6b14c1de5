"""The motion interface of driver_node and sim_stage on ROS, over one `MotionController`.

`MotionInterface(node, motion, ...)` attaches to a `Node` or a `LifecycleNode`
and serves what docs/conventions.md defines for both: actions `/xyt/move_joints`
(MoveJoints) and `/xyt/reference` (Reference), services `/xyt/stop` (Trigger) and
`/xyt/controller_info` (GetControllerInfo). Every goal is accepted (a refusal is
an abort with "refused: <reason>", decided by the controller); the cancel
callback stops the stages itself (`MotionController.cancel`), so the stop leaves
within milliseconds of the request. Each callback is guarded (`xyt_common.guard`).
What differs between the nodes comes in as hooks: how the backend's clock maps to
ROS time (for `settled_at`), an answer to `/xyt/stop` when nothing can move (the
driver's closed ports), and what to do after a move ended. Also shared by both
nodes: `node_log` (the controller's log on a node's logger) and `diagnostic_status`.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

from builtin_interfaces.msg import Time as TimeMsg
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from rclpy.action import CancelResponse
from rclpy.callback_groups import CallbackGroup, ReentrantCallbackGroup
from rclpy.node import Node
from std_srvs.srv import Trigger
from xyt_common.guard import guard_cancel, guard_execute, guard_goal, guard_service
from xyt_common.rclpy_fixes import SafeActionServer
from xyt_common.serving import create_service
from xyt_interfaces.action import MoveJoints, Reference
from xyt_interfaces.srv import GetControllerInfo

from xyt_driver.motion import Log, MotionController, MoveFeedback, Outcome, Status

CANCELING_WAIT = 2.0  # [s] longest a canceled goal waits for rclpy's canceling state


class MotionInterface:
    """The four motion endpoints of a stage node; see the module docstring.

    `ros_time(t)`: the ROS time of backend clock time `t` [s]. `stop_answer()`: a
    message when `/xyt/stop` has nothing to stop (answered with success, the
    controller not asked), else ''. `after_move(outcome)`: called once a move ended.
    """

    def __init__(
        self,
        node: Node,
        motion: MotionController,
        *,
        ros_time: Callable[[float], TimeMsg],
        stop_answer: Callable[[], str] = lambda: "",
        after_move: Callable[[Outcome], None] | None = None,
        callback_group: CallbackGroup | None = None,
    ) -> None:
        self.node, self.motion = node, motion
        self._ros_time, self._stop_answer, self._after_move = ros_time, stop_answer, after_move
        group = callback_group or ReentrantCallbackGroup()
        self.servers = [
            SafeActionServer(
                node,
                action,
                name,
                guard_execute(node, label, execute, action.Result),
                goal_callback=guard_goal(node, label),
                cancel_callback=guard_cancel(node, label, self._on_cancel),
                callback_group=group,
            )
            for action, name, label, execute in (
                (MoveJoints, "/xyt/move_joints", "move_joints", self._execute_move),
                (Reference, "/xyt/reference", "reference", self._execute_reference),
            )
        ]
        self.services = [
            create_service(
                node,
                Trigger,
                "/xyt/stop",
                guard_service(node, "stop", self._on_stop),
                callback_group=group,
            ),
            create_service(
                node,
                GetControllerInfo,
                "/xyt/controller_info",
                guard_service(node, "controller_info", self._on_info),
                callback_group=group,
            ),
        ]

    # -- actions --------------------------------------------------------------------------

    def _on_cancel(self, handle: object) -> CancelResponse:
        self.motion.cancel(handle)  # stops the stages now if `handle` owns them
        return CancelResponse.ACCEPT

    def _execute_move(self, handle: object) -> MoveJoints.Result:
        """goal → motion.move → result (positions read, code, message, settled_at)."""
        goal = handle.request

        def feedback(progress: MoveFeedback) -> None:
            x, y, theta = (float(p) for p in progress.positions)
            handle.publish_feedback(
                MoveJoints.Feedback(x=x, y=y, theta=theta, remaining=float(progress.remaining))
            )

        outcome = self.motion.move(
            (goal.x, goal.y, goal.theta),
            goal.timeout,
            token=handle,
            feedback=feedback,
            cancel_requested=lambda: handle.is_cancel_requested,
        )
        result = MoveJoints.Result(error_code=outcome.error_code, message=outcome.message)
        for attr, value in zip(("x", "y", "theta"), outcome.joints, strict=True):
            if value is not None:
                setattr(result, attr, float(value))
        if outcome.settled_at is not None:
            result.settled_at = self._ros_time(outcome.settled_at)
        _end(handle, outcome)
        if self._after_move is not None:
            self._after_move(outcome)
        return result

    def _execute_reference(self, handle: object) -> Reference.Result:
        """goal → motion.reference → result (every joint's referenced flag, message)."""
        goal = handle.request
        outcome = self.motion.reference(
            (goal.x, goal.y, goal.theta),
            token=handle,
            feedback=lambda stage: handle.publish_feedback(Reference.Feedback(stage=stage)),
            cancel_requested=lambda: handle.is_cancel_requested,
        )
        result = Reference.Result(referenced=list(outcome.referenced), message=outcome.message)
        _end(handle, outcome)
        return result

    # -- services -------------------------------------------------------------------------

    def _on_stop(self, _request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        idle = self._stop_answer()
        if idle:
            response.success, response.message = True, idle
        else:
            response.success, response.message = self.motion.stop()
        return response

    def _on_info(
        self, _request: GetControllerInfo.Request, response: GetControllerInfo.Response
    ) -> GetControllerInfo.Response:
        joints = self.motion.backend.joints()
        response.axes = [j.name for j in joints]
        response.identities = [j.identity for j in joints]
        response.ports = [j.port for j in joints]
        response.connected = [j.connected for j in joints]
        response.referenced = [j.referenced for j in joints]
        response.lower_limits = [float(j.limits[0]) for j in joints]
        response.upper_limits = [float(j.limits[1]) for j in joints]
        return response


def _end(handle: object, outcome: Outcome) -> None:
    """End the goal the way `outcome` says (refusals are aborts, docs/conventions.md).

    rclpy marks a goal as canceling only after the cancel callback returned, and
    the controller may end the goal before that: a canceled outcome waits (at
    most CANCELING_WAIT s) for the mark, without which `canceled()` is invalid.
    """
    if outcome.status is Status.SUCCEEDED:
        handle.succeed()
        return
    if outcome.status is Status.CANCELED:
        pause, deadline = threading.Event(), time.monotonic() + CANCELING_WAIT
        while not handle.is_cancel_requested and time.monotonic() < deadline:
            pause.wait(0.001)
        if handle.is_cancel_requested:
            handle.canceled()
            return
    handle.abort()


def node_log(node: Node) -> Log:
    """A `motion.Log` writing to `node`'s logger (levels info, warn, error)."""

    def log(level: str, message: str) -> None:
        # one call site per severity: rclpy refuses a severity change at one site
        if level == "info":
            node.get_logger().info(message)
        elif level == "warn":
            node.get_logger().warning(message)
        else:
            node.get_logger().error(message)

    return log


def diagnostic_status(
    level: bytes, name: str, message: str, hardware_id: str, **values: object
) -> DiagnosticStatus:
    """A DiagnosticStatus with `values` as key-value pairs (str() of each, in order)."""
    status = DiagnosticStatus(level=level, name=name, hardware_id=hardware_id, message=message)
    status.values = [KeyValue(key=key, value=str(value)) for key, value in values.items()]
    return status
