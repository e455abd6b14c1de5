"""sim_stage: the driver node's ROS interface on a simulated XYΘ micropositioner.

Same topics, actions and services as `driver_node` (docs/conventions.md), backed
by `xyt_driver.sim_model.SimulatedStage` with known true parameters. Also
publishes the true tool tip (`/xyt/sim/ground_truth/tool_tip`, for tests and
benchmarks only) and, with `publish_clock`, the simulated clock on `/clock`
running `time_scale` times faster than real time, so the whole graph
(`use_sim_time:=true`) runs in simulated time.

The motion contract is the driver's own: `motion.MotionController` over
`sim_backend.SimulatedStageBackend`, served by `motion_ros.MotionInterface` (goal
times, `settled_at` included, are simulated time, the node's ROS time). What the
simulator adds: its clock, the physics tick, ground truth and fault injection
(`fault_abort_next_move`: the next move fails with controller error 1024, and the
parameter reads false again once that move ended; `fault_stuck_axis`).

The bench's errors come from an error budget (`error_budget`: `ideal`, `bench` or
a YAML file; `budget_seed`: which stage of that make; docs/error_budget.md). A bad
file or unknown key ends start-up (exit code 2) with the key named. Precedence:
the noise parameters (`repeatability`, `angular_repeatability`, `resolution`,
`angular_resolution`, `backlash`, `drift_x`, `drift_y`) default to the budget's
values (the parameter then reads the value in use); a value given explicitly
overrides the budget's term. The thermal history runs on the simulated clock from
power-on, the instant the node starts (`time_origin_s` of the model). Ground truth
for attributing residuals: `/xyt/sim/temperature` (sensor_msgs/Temperature, °C as
the message defines, `temperature_rate` Hz of simulated time) and
`/xyt/sim/ground_truth/errors` (diagnostic_msgs/DiagnosticArray, one status whose
values are every error term of `xyt_sim.truth.ErrorState.as_dict` in SI units, plus
`budget`, `budget_seed` and `power_on_time_s`, the simulated clock time of power-on;
reliable, transient local, `error_terms_rate` Hz of real time).
"""

from __future__ import annotations

import dataclasses
import math
import sys
import threading
import time

from builtin_interfaces.msg import Time as TimeMsg
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PointStamped
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.time import Time as RosTime
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState, Temperature
from xyt_common.node_runner import parameter_help, run_node
from xyt_common.rclpy_fixes import take_over_clock
from xyt_common.topics import JOINT_STATES_DEPTH, JOINT_STATES_TOPIC
from xyt_core.model.names import AXES, JOINT_NAMES
from xyt_sim.budget import ErrorBudget

from xyt_driver.motion import MotionController, Outcome, SimClock
from xyt_driver.motion_ros import MotionInterface, diagnostic_status, node_log
from xyt_driver.sim_backend import SimulatedStageBackend
from xyt_driver.sim_config import (
    ERROR_TERMS_TOPIC,
    PARAMETERS,
    RUNTIME,
    TEMPERATURE_TOPIC,
    budget_noise_defaults,
    load_error_budget,
    make_stage,
    validate,
)

ERROR_TERMS_QOS = QoSProfile(
    depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
)
"""Latched: a node started later (sim_camera) gets the newest state, power-on time included."""
ERROR_TERMS_STATUS = "sim_stage: error terms"

CANCEL_POLL = 0.02  # [s, wall] longest wait of a goal on someone else's /clock (rate unknown)
FAULT_CODE = 1024  # the controller error fault_abort_next_move injects


class SimStage(Node):
    """The simulated micropositioner node."""

    def __init__(self, **kwargs: object) -> None:
        super().__init__("sim_stage", **kwargs)
        self.budget = self._declare_budget()
        defaults = budget_noise_defaults(self.budget)
        for name, (default, text) in PARAMETERS.items():
            if name in ("error_budget", "budget_seed"):
                continue
            self.declare_parameter(
                name,
                defaults.get(name, default),
                ParameterDescriptor(description=text, read_only=name not in RUNTIME),
            )
        p = {name: self.get_parameter(name).value for name in PARAMETERS}
        validate(p)
        self.p = p
        self._lock = threading.RLock()
        self._log = node_log(self)
        self.stage = make_stage(p, self.budget)
        if p["publish_clock"]:
            # The node's clock is the simulated clock it publishes, set on each tick
            # (below): use_sim_time would also subscribe it to its own /clock, 200
            # executor callbacks a second that delay every goal and service answer.
            take_over_clock(self)
        self.add_on_set_parameters_callback(self._on_set_parameters)

        # simulated time: epoch-like start, advancing time_scale x real time
        self._wall0 = time.monotonic()
        self._sim0 = time.time()
        # power-on: the thermal history starts when the node does (on a clock of our
        # own: now; on someone else's /clock: at its first non-zero time, see _tick)
        self._origin_pending = not p["publish_clock"]
        if p["publish_clock"]:
            self.stage.time_origin_s = self._sim0
        self.joint_pub = self.create_publisher(JointState, JOINT_STATES_TOPIC, JOINT_STATES_DEPTH)
        self.truth_pub = self.create_publisher(PointStamped, "/xyt/sim/ground_truth/tool_tip", 10)
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.temperature_pub = self.create_publisher(Temperature, TEMPERATURE_TOPIC, 10)
        self.errors_pub = self.create_publisher(DiagnosticArray, ERROR_TERMS_TOPIC, ERROR_TERMS_QOS)
        self.clock_pub = (
            self.create_publisher(ClockMsg, "/clock", 10) if p["publish_clock"] else None
        )
        if self.clock_pub is not None:
            self.get_clock().set_ros_time_override(RosTime(nanoseconds=int(self.now_s() * 1e9)))
        self._last_js = -math.inf
        self._last_diag = -math.inf
        self._last_temperature = -math.inf
        self._last_errors = -math.inf  # wall clock (monotonic)
        self._js_count = 0
        self._js_rate = 0.0
        self._rate_window = (self.now_s(), 0)
        # The physics tick runs in a thread of its own, not on an executor timer: at
        # clock_rate (200 Hz) the executor's per-callback overhead would take most of
        # the process's GIL and delay every goal and service answer by tens of ms.
        # One thread also means /clock can never go backwards.
        self._halt = threading.Event()
        self._ticker = threading.Thread(target=self._tick_loop, name="sim_stage_tick", daemon=True)
        self._start_motion()
        self.get_logger().info(
            f"simulated stage up: gamma={p['true_gamma']:.5f} rad, "
            f"L={p['true_length'] * 1e6:.2f} um, "
            f"tau={p['true_tau']:.4f} rad; error budget {self.budget.name!r} "
            f"(seed {p['budget_seed']}); time_scale={p['time_scale']:g}"
            + (" (publishing /clock)" if p["publish_clock"] else "")
        )
        self._ticker.start()

    def _start_motion(self) -> None:
        """The driver's motion contract on the simulated clock (on someone else's /clock
        its rate is not known: a goal then re-checks every CANCEL_POLL s of wall time)."""
        p = self.p
        wait = math.inf if self.clock_pub is not None else CANCEL_POLL
        self.backend = SimulatedStageBackend(
            self.stage,
            SimClock(self.now_s, self._scale(), max_wall_wait=wait),
            lock=self._lock,
            referenced=[bool(p["start_referenced"])] * 3,
            reference_time=p["reference_time"],
        )
        self._arm_fault(bool(p["fault_abort_next_move"]))
        self.motion = MotionController(
            self.backend, default_timeout=p["default_timeout"], log=self._log
        )
        self.interface = MotionInterface(
            self, self.motion, ros_time=self._stamp, after_move=self._after_move
        )

    # -- parameters -------------------------------------------------------------
    def _declare_budget(self) -> ErrorBudget:
        """Declare error_budget and budget_seed and load the budget; ValueError naming the key."""
        for name in ("error_budget", "budget_seed"):
            default, text = PARAMETERS[name]
            self.declare_parameter(
                name, default, ParameterDescriptor(description=text, read_only=True)
            )
        return load_error_budget(
            self.get_parameter("error_budget").value, self.get_parameter("budget_seed").value
        )

    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        for param in params:
            if param.name not in RUNTIME:
                return SetParametersResult(
                    successful=False, reason=f"parameter '{param.name}' is read-only"
                )
            if param.name == "fault_stuck_axis" and param.value not in ("", *AXES):
                return SetParametersResult(
                    successful=False, reason="fault_stuck_axis must be '', 'x', 'y' or 'theta'"
                )
        with self._lock:
            for param in params:
                self.p[param.name] = param.value
                if param.name == "fault_abort_next_move":
                    self._arm_fault(bool(param.value))
                elif param.name == "fault_stuck_axis":
                    for axis in AXES:
                        self.stage.set_stuck(axis, axis == param.value)
                elif param.name == "warmup_now" and param.value:
                    # the warm-up starts now: the thermal model's time since power-on
                    # (t - origin + start_s) is 0 now, so a budget with a large negative
                    # start_s stays cold until this; sim_camera follows power_on_time_s
                    self.stage.time_origin_s = self.now_s() + self.budget.thermal.start_s
                    self._origin_pending = False
                elif param.name in ("drift_x", "drift_y"):
                    self.stage.noise = dataclasses.replace(
                        self.stage.noise,
                        drift_x_m_s=self.p["drift_x"],
                        drift_y_m_s=self.p["drift_y"],
                    )
        return SetParametersResult(successful=True)

    def _arm_fault(self, armed: bool) -> None:
        """fault_abort_next_move: arm (or disarm) a one-shot controller error."""
        if armed:
            self.backend.fail_next_move(FAULT_CODE)
        else:
            self.backend.clear_move_fault()

    def _after_move(self, _outcome: Outcome) -> None:
        """A move ended: fault_abort_next_move reads false again once its fault was used."""
        if self.p["fault_abort_next_move"] and not self.backend.move_fault_armed:
            self.set_parameters([Parameter("fault_abort_next_move", value=False)])

    # -- time -------------------------------------------------------------------
    def now_s(self) -> float:
        """Simulated time [s]: our own clock when publishing /clock, else the node's clock."""
        if self.clock_pub is not None:
            return self._sim0 + (time.monotonic() - self._wall0) * self.p["time_scale"]
        return self.get_clock().now().nanoseconds * 1e-9

    def _scale(self) -> float:
        """Simulated seconds per wall second."""
        return self.p["time_scale"] if self.clock_pub is not None else 1.0

    @staticmethod
    def _stamp(t: float) -> TimeMsg:
        sec = math.floor(t)
        return TimeMsg(sec=int(sec), nanosec=min(int(round((t - sec) * 1e9)), 999_999_999))

    # -- periodic ---------------------------------------------------------------
    def _tick_loop(self) -> None:
        """Call `_tick` every 1 / clock_rate s of wall time until `destroy_node`."""
        period = 1.0 / self.p["clock_rate"]
        due = time.monotonic()
        while not self._halt.is_set():
            try:
                self._tick()
            except Exception as exc:  # noqa: BLE001 - the context went away under us
                if self._halt.is_set() or not self.context.ok():
                    return
                self.get_logger().error(f"physics tick failed: {exc!r}")
            due += period
            late = time.monotonic() - due
            if late > period:  # fell behind (a loaded machine): skip, do not burst
                due += late
            self._halt.wait(max(0.0, due - time.monotonic()))

    def destroy_node(self) -> None:
        """Stop the physics tick, then destroy the node."""
        self._halt.set()
        if self._ticker.is_alive():
            self._ticker.join(timeout=2.0)
        super().destroy_node()

    def _tick(self) -> None:
        """Physics tick: /clock, joint states (at publish_rate), ground truth, diagnostics."""
        joint_state = None
        temperature = errors = None
        with self._lock:
            t = self.now_s()
            if self._origin_pending and t > 0.0:
                self.stage.time_origin_s, self._origin_pending = t, False
            tip = self.stage.tool_tip(t)
            if t - self._last_temperature >= 1.0 / self.p["temperature_rate"] - 1e-9:
                self._last_temperature = t
                temperature = self._temperature_msg(t)
            wall = time.monotonic()
            if wall - self._last_errors >= 1.0 / self.p["error_terms_rate"] - 1e-9:
                self._last_errors = wall
                errors = self._error_terms_msg(t)
            if t - self._last_js >= 1.0 / self.p["publish_rate"] - 1e-9:
                self._last_js = t
                joint_state = self._joint_state_msg(t)
        if self.clock_pub is not None:
            self.get_clock().set_ros_time_override(RosTime(nanoseconds=int(round(t * 1e9))))
            self.clock_pub.publish(ClockMsg(clock=self._stamp(t)))
        if joint_state is not None:
            self.joint_pub.publish(joint_state)
        truth = PointStamped()
        truth.header.stamp = self._stamp(t)
        truth.header.frame_id = "xyt_robot"
        truth.point.x, truth.point.y = float(tip[0]), float(tip[1])
        self.truth_pub.publish(truth)
        if temperature is not None:
            self.temperature_pub.publish(temperature)
        if errors is not None:
            self.errors_pub.publish(errors)
        if t - self._last_diag >= 1.0:
            self._last_diag = t
            self._publish_diagnostics(t)

    def _joint_state_msg(self, t: float) -> JointState:
        """The encoders at t (m, m, rad; and velocities). Call with self._lock held."""
        msg = JointState()
        msg.header.stamp = self._stamp(t)
        msg.name = list(JOINT_NAMES)
        msg.position = [float(v) for v in self.stage.joint_readings(t)]
        msg.velocity = [float(v) for v in self.stage.joint_velocities(t)]
        self._js_count += 1
        return msg

    def _temperature_msg(self, t: float) -> Temperature:
        """The bench temperature at t as a sensor reports it (°C, sensor_msgs/Temperature).

        Call with self._lock held."""
        msg = Temperature()
        msg.header.stamp = self._stamp(t)
        msg.header.frame_id = "xyt_robot"
        state = self.stage.error_state(t)
        msg.temperature = float(state.temperature_k - 273.15)
        msg.variance = 0.0  # the true temperature, no sensor noise
        return msg

    def _error_terms_msg(self, t: float) -> DiagnosticArray:
        """Every error term at t (SI; keys of ErrorState.as_dict). Call with self._lock held."""
        state = self.stage.error_state(t)
        status = DiagnosticStatus(
            level=DiagnosticStatus.OK,
            name=ERROR_TERMS_STATUS,
            hardware_id="sim_stage",
            message=f"error budget {self.budget.name} seed {self.p['budget_seed']}",
        )
        values = [
            KeyValue(key="budget", value=self.budget.name),
            KeyValue(key="budget_seed", value=str(int(self.p["budget_seed"]))),
            KeyValue(key="power_on_time_s", value=repr(float(self.stage.time_origin_s))),
        ]
        values += [KeyValue(key=k, value=repr(float(v))) for k, v in state.as_dict().items()]
        status.values = values
        arr = DiagnosticArray()
        arr.header.stamp = self._stamp(t)
        arr.status.append(status)
        return arr

    def _publish_diagnostics(self, t: float) -> None:
        """1 Hz (simulated): one status per joint and the joint state rate, as driver_node."""
        t0, n0 = self._rate_window
        if t > t0:
            self._js_rate = (self._js_count - n0) / (t - t0)
        self._rate_window = (t, self._js_count)
        arr = DiagnosticArray()
        arr.header.stamp = self._stamp(t)
        arr.status = [
            diagnostic_status(
                DiagnosticStatus.OK,
                f"sim_stage: {joint}",
                "simulated, connected",
                f"simulated-{axis}",
                connected="true",
                referenced=str(referenced).lower(),
                last_error="",
            )
            for axis, joint, referenced in zip(
                AXES, JOINT_NAMES, self.backend.referenced, strict=True
            )
        ]
        arr.status.append(
            diagnostic_status(
                DiagnosticStatus.OK,
                "sim_stage: joint_states",
                f"{self._js_rate:.1f} Hz",
                "sim_stage",
                publish_rate_hz=f"{self._js_rate:.2f}",
                target_rate_hz=f"{self.p['publish_rate']:.2f}",
            )
        )
        self.diag_pub.publish(arr)


def main(argv: list[str] | None = None) -> int:
    """Run the simulated stage (parameters: see PARAMETERS or config/sim.yaml)."""
    return run_node(
        "sim_stage",
        "Simulated XYTheta micropositioner with the driver's ROS interface. "
        + parameter_help(PARAMETERS),
        SimStage,
        argv,
        threads=4,
    )


if __name__ == "__main__":
    sys.exit(main())
