"""The three stage axes as one unit for driver_node (no ROS).

`Stage` builds the axes from a `DriverConfig` (X and Y share one GcsConnection
when daisy-chained), opens and re-opens the ports, samples positions, commands
moves, stops and reference moves, and keeps per-joint and per-port state for
diagnostics. Every call is bounded by the clients' timeouts; state fields are
guarded by a lock so the node may call from several executor threads.

Connection policy: a port is *lost* when it reports a disconnect or fails
`unresponsive_after` replies in a row; it is then closed and re-opened every
`reconnect_period` by `connect_due()`. Connecting identifies the controller,
closes its servo loop and sets the velocity: nothing that moves a stage; a
move still running from before a loss (its goal was aborted) is halted.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from xyt_core.model.names import JOINT_NAMES

from xyt_driver.axes import (
    Axis,
    AxisDisconnected,
    AxisError,
    AxisProtocolError,
    AxisTimeout,
    LinearAxis,
    RotaryAxis,
)
from xyt_driver.driver_config import JOINTS, DriverConfig
from xyt_driver.pi_gcs import GcsConnection, GcsDevice
from xyt_driver.smaract_mcs import McsChannel, McsConnection

Log = Callable[[str, str], None]  # (level, message); level: info, warn, error


@dataclass
class Port:
    """One serial port and what is known about its link."""

    url: str
    close: Callable[[], None]
    joints: list[Joint] = field(default_factory=list)
    connected: bool = False
    reason: str = "not connected yet"
    next_attempt: float = 0.0
    failures: int = 0  # consecutive failed replies
    reconnects: int = 0
    ever_connected: bool = False


@dataclass
class Joint:
    """One joint: its axis, configuration and last known state."""

    key: str  # x, y or theta
    name: str  # stage_x_joint, …
    axis: Axis
    where: str  # "address 1", "channel 0", … (for people)
    configured_limits: tuple[float, float]
    tolerance: float
    velocity: float
    port: Port | None = None
    limits: tuple[float, float] = (0.0, 0.0)  # configured ∩ controller's
    referenced: bool = False
    identity: str = ""
    last_error: str = ""
    last_error_code: int = 0
    last_error_time: float | None = None  # monotonic
    errors: int = 0

    def __post_init__(self) -> None:
        self.limits = self.configured_limits


@dataclass
class Sample:
    """One reading of every reachable joint (None where it could not be read)."""

    started: float  # monotonic time the cycle began
    positions: list[float | None]
    velocities: list[float | None]
    on_target: list[bool | None]
    times: list[float | None]  # monotonic time of each reading
    faults: list[AxisError]

    def complete(self) -> bool:
        return all(p is not None for p in self.positions)


class Stage:
    """X, Y (PI C-863) and Θ (SmarAct MCS) behind one API; see the module docstring."""

    def __init__(self, config: DriverConfig, log: Log | None = None) -> None:
        self.config = config
        self._log = log or (lambda _level, _msg: None)
        self._lock = threading.RLock()
        c = config
        timeout, resync = c["command_timeout"], c.resync_timeout()
        ports: dict[str, Port] = {}
        gcs: dict[str, GcsConnection] = {}
        self.joints: list[Joint] = []
        for key, name in zip(JOINTS[:2], JOINT_NAMES[:2], strict=True):
            url = c[f"{key}_port"]
            if url not in gcs:
                gcs[url] = GcsConnection(
                    url,
                    baudrate=c[f"{key}_baudrate"],
                    timeout=timeout,
                    resync_timeout=resync,
                    name=f"PI C-863 {key.upper()}" if c.address(key) is None else "PI C-863 chain",
                )
                ports[url] = Port(url, gcs[url].close)
            axis = LinearAxis(
                GcsDevice(gcs[url], c.address(key), c[f"{key}_axis"]),
                name,
                velocity=c[f"{key}_velocity"],
                reference_method=c[f"{key}_reference_method"],
            )
            where = f"address {c.address(key)}" if c.address(key) else "direct"
            self.joints.append(self._joint(key, name, axis, f"{where}, axis {c[f'{key}_axis']}"))
        mcs = McsConnection(
            c["theta_port"],
            baudrate=c["theta_baudrate"],
            timeout=timeout,
            resync_timeout=resync,
            name="SmarAct MCS",
        )
        ports[c["theta_port"]] = Port(c["theta_port"], mcs.close)
        rotary = RotaryAxis(
            McsChannel(mcs, c["theta_channel"]),
            JOINT_NAMES[2],
            velocity=c["theta_velocity"],
            limits=(c["theta_min"], c["theta_max"]),
            reference_direction=c["theta_reference_direction"],
        )
        self.joints.append(
            self._joint("theta", JOINT_NAMES[2], rotary, f"channel {c['theta_channel']}")
        )
        for joint in self.joints:
            joint.port = ports[joint.axis.port]
            joint.port.joints.append(joint)
        self.ports = list(ports.values())
        self._last: tuple[list[float | None], list[float | None]] | None = None

    def _joint(self, key: str, name: str, axis: Axis, where: str) -> Joint:
        c = self.config
        return Joint(
            key=key,
            name=name,
            axis=axis,
            where=where,
            configured_limits=(c[f"{key}_min"], c[f"{key}_max"]),
            tolerance=c[f"{key}_tolerance"],
            velocity=c[f"{key}_velocity"],
        )

    # -- connection -------------------------------------------------------------

    def connect_due(self, now: float | None = None) -> None:
        """Try to (re)open every lost port whose retry time has come."""
        now = time.monotonic() if now is None else now
        for port in self.ports:
            if not port.connected and now >= port.next_attempt:
                self._connect(port)

    def _connect(self, port: Port) -> None:
        try:
            for joint in port.joints:
                joint.axis.connect()
                lower, upper = joint.axis.limits()
                lo, hi = joint.configured_limits
                referenced = joint.axis.is_referenced()
                leftover = port.ever_connected and joint.axis.is_moving()
                if leftover:  # a move from before the loss, its goal long aborted: halt it
                    joint.axis.stop()
                    self._log("warn", f"{joint.name}: halted a motion left from before the loss")
                with self._lock:
                    joint.identity = joint.axis.identity()
                    joint.limits = (max(lo, lower), min(hi, upper))
                    joint.referenced = referenced
        except AxisError as exc:
            port.close()
            with self._lock:
                port.next_attempt = time.monotonic() + self.config["reconnect_period"]
                changed = port.reason != str(exc)
                port.reason = str(exc)
                for joint in port.joints:
                    self._record(joint, exc)
            if changed:
                self._log("warn", f"cannot connect to {port.url}: {exc}")
            return
        with self._lock:
            port.connected, port.failures = True, 0
            port.reason = "connected"
            if port.ever_connected:
                port.reconnects += 1
            port.ever_connected = True
        what = "reconnected" if port.reconnects else "connected"
        for joint in port.joints:
            self._log(
                "info", f"{joint.name} {what} on {port.url} ({joint.where}): {joint.identity}"
            )

    def _lost(self, port: Port, exc: AxisError) -> None:
        port.close()
        with self._lock:
            if not port.connected:
                return
            port.connected = False
            port.reason = str(exc)
            port.next_attempt = time.monotonic() + self.config["reconnect_period"]
        self._log("error", f"lost {port.url}: {exc}")

    def _record(self, joint: Joint, exc: AxisError) -> None:
        with self._lock:
            joint.last_error, joint.last_error_code = str(exc), exc.code
            joint.last_error_time = time.monotonic()
            joint.errors += 1

    def _failed(self, joint: Joint, exc: AxisError) -> None:
        """Book an error; a disconnect or too many failed replies in a row loses the port."""
        self._record(joint, exc)
        port = joint.port
        if isinstance(exc, AxisDisconnected):
            self._lost(port, exc)
            return
        if not isinstance(exc, (AxisTimeout, AxisProtocolError)):
            return  # the controller answered (or we refused locally): the link is fine
        with self._lock:
            port.failures += 1
            failures = port.failures
        if failures >= self.config["unresponsive_after"]:
            self._lost(
                port,
                AxisDisconnected(
                    f"{port.url} not responding ({failures} failed replies in a row; last: {exc})",
                    axis=joint.name,
                    meaning="not responding",
                ),
            )

    def _call(self, joint: Joint, action: Callable[[], object]) -> object:
        """Run one axis call, booking any AxisError before re-raising it."""
        try:
            value = action()
        except AxisError as exc:
            self._failed(joint, exc)
            raise
        with self._lock:
            joint.port.failures = 0
        return value

    # -- reading ----------------------------------------------------------------

    def sample(self, with_status: bool = False) -> Sample:
        """Read every connected joint's position (and on-target flag if asked)."""
        started = time.monotonic()
        n = len(self.joints)
        positions: list[float | None] = [None] * n
        on_target: list[bool | None] = [None] * n
        times: list[float | None] = [None] * n
        faults: list[AxisError] = []
        for i, joint in enumerate(self.joints):
            if not joint.port.connected:
                continue
            try:
                t0 = time.monotonic()
                positions[i] = self._call(joint, joint.axis.position)
                times[i] = (t0 + time.monotonic()) / 2
                if with_status:
                    on_target[i] = self._call(joint, joint.axis.on_target)
            except AxisError as exc:
                positions[i] = times[i] = on_target[i] = None
                faults.append(exc)
        velocities: list[float | None] = [None] * n
        if self._last is not None:
            last_positions, last_times = self._last
            for i in range(n):
                if None not in (positions[i], last_positions[i], times[i], last_times[i]):
                    dt = times[i] - last_times[i]
                    velocities[i] = (positions[i] - last_positions[i]) / dt if dt > 0 else 0.0
        self._last = (positions, times)
        return Sample(started, positions, velocities, on_target, times, faults)

    def disconnected(self) -> list[Joint]:
        """Joints whose port is currently lost."""
        return [j for j in self.joints if not j.port.connected]

    def arrived(self, sample: Sample, targets: tuple[float, ...]) -> bool:
        """All joints on target (controller flag) and within tolerance of `targets`."""
        return all(
            sample.on_target[i] and abs(sample.positions[i] - targets[i]) <= j.tolerance
            for i, j in enumerate(self.joints)
        )

    def travel_time(self, start: tuple[float, ...], targets: tuple[float, ...]) -> float:
        """Longest single-axis travel time at the configured velocities [s]."""
        return max(
            abs(t - s) / j.velocity for s, t, j in zip(start, targets, self.joints, strict=True)
        )

    # -- commanding -------------------------------------------------------------

    def move(self, targets: tuple[float, ...]) -> None:
        """Start the moves of all three joints (AxisError on the first refusal)."""
        for joint, target in zip(self.joints, targets, strict=True):
            self._call(joint, lambda j=joint, t=target: j.axis.move_to(t))

    def stop_all(self) -> list[str]:
        """Stop every connected joint now; return what could not be stopped."""
        problems = []
        for joint in self.joints:
            if not joint.port.connected:
                problems.append(f"{joint.name}: not connected ({joint.port.reason})")
                continue
            try:
                self._call(joint, joint.axis.stop)
            except AxisError as exc:
                problems.append(str(exc))
        return problems

    def start_reference(self, which: list[bool]) -> None:
        """Start the reference moves of the selected joints."""
        for joint, wanted in zip(self.joints, which, strict=True):
            if wanted:
                with self._lock:
                    joint.referenced = False
                self._call(joint, joint.axis.reference)

    def poll_referenced(self, which: list[bool]) -> list[bool]:
        """Ask the selected joints whether their reference move is done; all flags."""
        for joint, wanted in zip(self.joints, which, strict=True):
            if wanted and not joint.referenced:
                done = self._call(joint, joint.axis.is_referenced)
                moving = done and self._call(joint, joint.axis.is_moving)
                with self._lock:
                    joint.referenced = bool(done and not moving)
        return [j.referenced for j in self.joints]

    def close(self) -> None:
        """Close every port."""
        for port in self.ports:
            port.close()
            port.connected = False
