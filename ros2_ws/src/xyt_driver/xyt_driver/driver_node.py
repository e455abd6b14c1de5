"""driver_node: the X, Y (PI C-863) and Θ (SmarAct MCS) stages on ROS 2.

Interface (docs/conventions.md): `/xyt/joint_states` (JointState, m, m, rad, at
`publish_rate`), action `/xyt/move_joints` (MoveJoints), action `/xyt/reference`
(Reference), service `/xyt/stop` (Trigger), service `/xyt/controller_info`
(GetControllerInfo), `/diagnostics` at 1 Hz. Parameters: `driver_config.PARAMETERS`
(config/driver.yaml), validated before any port is opened; a nonsensical value
ends start-up with exit code 2 and a message naming the parameter.

The motion contract (one goal at a time, refusals, supervision, cancel, stop) is
`motion.MotionController` over `controller_backend.ControllerStageBackend`, served
by `motion_ros.MotionInterface`, the same as sim_stage's over the simulated stage:
- One goal at a time (move or reference). An invalid goal, or any goal while
  another runs, is accepted and aborted at once with `"refused: <reason>"`
  (docs/conventions.md); the running goal is not disturbed.
- Cancel is always accepted; the cancel callback itself stops the stages, so
  the stop commands leave within milliseconds of the request (the result
  message reports how long the stop took).
- Any controller fault while a goal runs (error code, no/garbled/truncated/slow
  reply, disconnect) aborts it with the fault in the message and the
  controller's code in `error_code`; the other stages are stopped.
- A succeeded move's `settled_at` is the ROS time of the sampling that found the
  joints on target (converted from the monotonic clock as joint-state stamps are).
- A lost port is reported in /diagnostics and reopened every `reconnect_period`;
  reconnecting never moves a stage. Joint states then carry the joints that
  could be read.

A lifecycle (managed) node. Parameters are validated on construction, before
any port is opened. `configure` opens the ports (and `cleanup` closes them);
`activate` enables motion and `deactivate` disables it, stopping the stages and
aborting a running goal. With `autostart` (default true) the node configures and
activates itself at start, so a bench without a lifecycle manager (or without
ros2cli, as in the embedded set-up) needs nothing more. Outside the active
state, move and reference goals are refused with the state named; joint states
and diagnostics are published whenever the ports are open (inactive or active);
`/xyt/stop` is always answered. A transition the current state does not have is
refused (success=false, logged), never fatal (`rclpy_fixes.guard_lifecycle_transitions`).
sim_stage offers the same interface unmanaged.
"""

from __future__ import annotations

import math
import sys
import threading
import time
import traceback

from builtin_interfaces.msg import Time as TimeMsg
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.duration import Duration
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from sensor_msgs.msg import JointState
from xyt_common.instance_lock import InstanceLock, InstanceLockError, port_lock_path
from xyt_common.node_runner import parameter_help, run_node
from xyt_common.rclpy_fixes import guard_lifecycle_transitions
from xyt_common.topics import JOINT_STATES_DEPTH, JOINT_STATES_TOPIC

from xyt_driver.controller_backend import ControllerStageBackend
from xyt_driver.driver_config import PARAMETERS, DriverConfig
from xyt_driver.motion import JointReading, MotionController
from xyt_driver.motion_ros import MotionInterface, diagnostic_status, node_log
from xyt_driver.stage import Joint, Stage

NODE_NAME = "driver_node"
CLOSED = "ports closed (driver_node unconfigured): nothing can move"


class DriverNode(LifecycleNode):
    """The stage driver; see the module docstring."""

    def __init__(self, **kwargs: object) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self._log = node_log(self)
        for name, (default, text) in PARAMETERS.items():
            self.declare_parameter(
                name,
                default,
                ParameterDescriptor(description=text, read_only=True, dynamic_typing=True),
            )
        self.config = DriverConfig.from_parameters(
            {name: self.get_parameter(name).value for name in PARAMETERS}
        )
        # one driver per serial port: beside a live holder start-up ends, naming it
        self._port_locks = _lock_ports(
            [self.config[f"{axis}_port"] for axis in ("x", "y", "theta")],
            self.get_fully_qualified_name(),
        )
        self._poll_now = threading.Event()  # a move or a stop went out: sample at once
        # unopened until configure (which attaches a fresh one): joints and ports to report
        self.backend = ControllerStageBackend(Stage(self.config, log=self._log))
        self.backend.changed = self._poll_now.set
        self.motion = MotionController(
            self.backend,
            default_timeout=self.config["default_timeout"],
            reference_timeout=self.config["reference_timeout"],
            enabled=False,
            disabled_reason=self._inactive,
            log=self._log,
        )
        self._configured = False  # ports open: inactive or active
        # opening and closing the ports exclude the polling and the reconnecting (which
        # must not exclude each other: a retry never holds up the polling)
        self._poll_lock = threading.Lock()
        self._connect_lock = threading.Lock()
        self._last_read = -math.inf  # time of the reading published last [s, monotonic]
        self._published = 0
        self._rate_window = (time.monotonic(), 0)
        self._rate = 0.0

        connect_group = MutuallyExclusiveCallbackGroup()  # retries never hold up the polling
        group = ReentrantCallbackGroup()
        self._joint_pub = self.create_publisher(JointState, JOINT_STATES_TOPIC, JOINT_STATES_DEPTH)
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        # The serial polling runs on a thread of its own, on a fixed schedule: as an
        # executor timer, each cycle waited for the multi-threaded executor (its wait
        # set rebuilt for every entity of this node, rclpy_fixes.SideNode) and for the
        # GIL its threads held, so the joint states sagged and the motion thread's
        # serial replies came late.
        self._poll_stop = threading.Event()
        self._poll_thread = threading.Thread(
            target=self._poll_loop, name="joint-states", daemon=True
        )
        self.create_timer(
            min(0.1, self.config["reconnect_period"]), self._reconnect, callback_group=connect_group
        )
        self.create_timer(1.0, self._publish_diagnostics, callback_group=group)
        self.interface = MotionInterface(
            self,
            self.motion,
            ros_time=self._ros_time,
            stop_answer=lambda: "" if self._configured else CLOSED,
            callback_group=group,
        )
        guard_lifecycle_transitions(self)
        self._poll_thread.start()
        if self.config["autostart"]:
            self.trigger_configure()
            self.trigger_activate()
        else:
            self.get_logger().info("unconfigured: waiting for the 'configure' transition")

    @property
    def stage(self) -> Stage:
        """The stages the backend works on (a fresh one on each configure)."""
        return self.backend.stage

    # -- lifecycle --------------------------------------------------------------

    @property
    def lifecycle_state(self) -> str:
        """The current lifecycle state's label (unconfigured, inactive, active, ...)."""
        return self._state_machine.current_state[1]

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Open the ports (a port that is down is retried every reconnect_period)."""
        with self._poll_lock, self._connect_lock:
            self.backend.attach(Stage(self.config, log=self._log))
            self.stage.connect_due()
            self._configured = True
        ports = ", ".join(f"{p.url} ({'up' if p.connected else 'down'})" for p in self.stage.ports)
        self.get_logger().info(f"configured (motion disabled until activated): {ports}")
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Enable motion: goals are accepted from now on."""
        self.motion.enable()
        self.get_logger().info("active: motion enabled")
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Disable motion: stop the stages and abort a running goal."""
        self.motion.disable("driver_node deactivated", stop_stages=self._configured)
        self.get_logger().info("inactive: motion disabled")
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Close the ports."""
        self._close()
        self.get_logger().info("unconfigured: ports closed")
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Stop the stages and close the ports."""
        self._stand_down("driver_node shut down")
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        """A transition failed: stop, close the ports, and go back to unconfigured."""
        self._stand_down("driver_node lifecycle error")
        return TransitionCallbackReturn.SUCCESS

    def _stand_down(self, reason: str) -> None:
        """Disable motion, stop the stages, end a running goal with `reason`, close."""
        self.motion.disable(reason, stop_stages=self._configured)
        self._close()

    def _close(self) -> None:
        with self._poll_lock, self._connect_lock:
            self._configured = False
            self.stage.close()
            self._last_read = -math.inf

    def _inactive(self) -> str:
        """Why motion is refused in this lifecycle state."""
        return (
            f"driver_node is {self.lifecycle_state}: motion needs the active state "
            "(lifecycle transitions 'configure', then 'activate')"
        )

    # -- polling and joint states -----------------------------------------------

    def _poll_loop(self) -> None:
        """Poll every 1 / publish_rate s on the monotonic clock until `_stop_polling`.

        A cycle that overran its period starts the next one at once, but a late
        schedule is not caught up in a burst: it restarts from now. When a move's or a
        stop's commands went out (`backend.changed`), the next cycle starts at once and
        the schedule restarts from it: the joint states show a move's start and a
        stop's position within one sampling, not up to a period later.
        """
        period = 1.0 / self.config["publish_rate"]
        due = time.monotonic()
        while not self._poll_stop.is_set():
            self._poll()
            due += period
            now = time.monotonic()
            if due < now - period:
                due = now
            if self._poll_now.wait(max(0.0, due - now)):
                self._poll_now.clear()
                due = time.monotonic()

    def _stop_polling(self) -> None:
        self._poll_stop.set()
        self._poll_now.set()
        if self._poll_thread.is_alive() and self._poll_thread is not threading.current_thread():
            self._poll_thread.join(timeout=5.0)

    def _poll(self) -> None:
        try:
            self._poll_once()
        except Exception:  # noqa: BLE001 - a bug in one cycle must not stop the driver
            self.get_logger().error(f"poll cycle failed:\n{traceback.format_exc()}")

    def _reconnect(self) -> None:
        try:
            with self._connect_lock:
                if self._configured:
                    self.stage.connect_due()
        except Exception:  # noqa: BLE001 - a bug in one attempt must not stop the driver
            self.get_logger().error(f"reconnect attempt failed:\n{traceback.format_exc()}")

    def _poll_once(self) -> None:
        """Publish a reading begun after the last one published (never the same twice)."""
        with self._poll_lock:
            if not self._configured:
                return
            since = math.nextafter(self._last_read, math.inf)
            reading = self.backend.read(since=since, status=bool(self.motion.busy))
            self._last_read = reading.time
            self._publish_joint_state(reading)

    def _ros_time(self, t: float) -> TimeMsg:
        """The ROS time of monotonic time `t` [s] (the node's clock now, minus the age)."""
        age = max(0.0, time.monotonic() - t)
        return (self.get_clock().now() - Duration(seconds=age)).to_msg()

    def _publish_joint_state(self, reading: JointReading) -> None:
        read = [i for i, p in enumerate(reading.positions) if p is not None]
        if not read:
            return
        msg = JointState()
        stamp = reading.stamp if reading.stamp is not None else reading.time
        msg.header.stamp = self._ros_time(stamp)
        msg.name = [self.stage.joints[i].name for i in read]
        msg.position = [float(reading.positions[i]) for i in read]
        if all(reading.velocities[i] is not None for i in read):
            msg.velocity = [float(reading.velocities[i]) for i in read]
        self._joint_pub.publish(msg)
        self._published += 1

    # -- diagnostics ------------------------------------------------------------

    def _publish_diagnostics(self) -> None:
        """1 Hz: one status per joint, the joint state rate, the lifecycle state."""
        now = time.monotonic()
        array = DiagnosticArray()
        array.header.stamp = self.get_clock().now().to_msg()
        array.status = [self._joint_status(joint, now) for joint in self.stage.joints]
        array.status += [self._rate_status(now), self._lifecycle_status()]
        self._diag_pub.publish(array)

    def _joint_status(self, joint: Joint, now: float) -> DiagnosticStatus:
        port = joint.port
        recent = joint.last_error_time is not None and now - joint.last_error_time < 10.0
        if not self._configured:
            level, message = DiagnosticStatus.WARN, "port closed (driver_node unconfigured)"
        elif not port.connected:
            level, message = DiagnosticStatus.ERROR, f"disconnected: {port.reason}"
        elif recent:
            level, message = DiagnosticStatus.WARN, f"connected; last error: {joint.last_error}"
        else:
            level, message = DiagnosticStatus.OK, "connected"
        age = "" if joint.last_error_time is None else f"{now - joint.last_error_time:.1f}"
        return diagnostic_status(
            level,
            f"{NODE_NAME}: {joint.name}",
            message,
            joint.identity or port.url,
            connected=str(port.connected).lower(),
            referenced=str(joint.referenced).lower(),
            port=port.url,
            where=joint.where,
            last_error=joint.last_error,
            last_error_code=joint.last_error_code,
            last_error_age_s=age,
            errors=joint.errors,
            reconnects=port.reconnects,
        )

    def _rate_status(self, now: float) -> DiagnosticStatus:
        """The joint state rate over the last diagnostics period."""
        t0, n0 = self._rate_window
        if now > t0:
            self._rate = (self._published - n0) / (now - t0)
        self._rate_window = (now, self._published)
        target = self.config["publish_rate"]
        return diagnostic_status(
            DiagnosticStatus.OK if self._rate >= 0.8 * target else DiagnosticStatus.WARN,
            f"{NODE_NAME}: joint_states",
            f"{self._rate:.1f} Hz",
            NODE_NAME,
            publish_rate_hz=f"{self._rate:.2f}",
            target_rate_hz=f"{target:.2f}",
        )

    def _lifecycle_status(self) -> DiagnosticStatus:
        state, enabled = self.lifecycle_state, self.motion.enabled
        return diagnostic_status(
            DiagnosticStatus.OK if enabled else DiagnosticStatus.WARN,
            f"{NODE_NAME}: lifecycle",
            f"{state}: motion {'enabled' if enabled else 'disabled'}",
            NODE_NAME,
            state=state,
            ports_open=str(self._configured).lower(),
            motion_enabled=str(enabled).lower(),
        )

    def shutdown(self) -> None:
        """Stop the stages, end a running goal and close the ports (the process is ending)."""
        self._stop_polling()
        self._stand_down("driver_node exiting")

    def destroy_node(self) -> None:
        self._stop_polling()
        super().destroy_node()
        for lock in self._port_locks:
            lock.release()


def _lock_ports(ports: list[str], owner: str) -> list[InstanceLock]:
    """An `InstanceLock` on each distinct port (all or none: InstanceLockError names the
    holder of the first one that is taken)."""
    locks: list[InstanceLock] = []
    try:
        for port in dict.fromkeys(p.strip() for p in ports):
            locks.append(InstanceLock(port_lock_path(port), owner, what=f"port {port}").acquire())
    except InstanceLockError:
        for lock in locks:
            lock.release()
        raise
    return locks


#: [s] the interpreter's GIL switch interval in the driver (Python's default: 5 ms). Each
#: serial exchange releases the GIL while it waits for the reply and must take it back
#: after; with the default, a thread that holds it (the executor building its wait set)
#: kept the polling or the motion thread waiting up to 5 ms per exchange, and a cycle has
#: 3 to 6 of them.
GIL_SWITCH_INTERVAL_S = 0.0005


def main(argv: list[str] | None = None) -> int:
    """Run the driver (parameters: driver_config.PARAMETERS or config/driver.yaml)."""
    sys.setswitchinterval(GIL_SWITCH_INTERVAL_S)
    return run_node(
        NODE_NAME,
        "Driver of the XYTheta stages (PI C-863 X, Y; SmarAct MCS Theta). "
        + parameter_help(PARAMETERS),
        DriverNode,
        argv,
        threads=6,
        on_exit=lambda node: node.shutdown(),
    )


if __name__ == "__main__":
    sys.exit(main())
