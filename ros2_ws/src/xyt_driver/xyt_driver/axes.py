"""SI axis abstraction over the controller clients; what driver_node uses (no ROS).

`LinearAxis` wraps a PI `GcsDevice` (metres), `RotaryAxis` a SmarAct `McsChannel`
(radians). Both offer the same small API and turn every controller or link
failure into one exception family:

- `AxisError`: the controller reported an error (`code`, `meaning` from its table);
  also the base class of the three below, so `except AxisError` catches all;
- `AxisTimeout`: no reply, truncated reply or a reply too late (`meaning` says which);
- `AxisDisconnected`: the port is gone or could not be opened;
- `AxisProtocolError`: a reply that is not in the protocol's form (garbled).

The message always starts with the joint name and says what happened.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from contextlib import contextmanager

from xyt_driver.pi_gcs import REFERENCE_METHODS, GcsDevice, GcsError
from xyt_driver.smaract_mcs import (
    HOLD_FOREVER,
    MCS_STATUS,
    STATUS_HOLDING,
    STATUS_STOPPED,
    McsChannel,
    McsError,
)
from xyt_driver.transport import (
    LinkDisconnected,
    LinkGarbled,
    LinkSlow,
    LinkTimeout,
    LinkTruncated,
)


class AxisError(Exception):
    """An axis command failed; `code`/`meaning` are the controller's when it sent one."""

    def __init__(
        self,
        message: str,
        *,
        axis: str,
        code: int = 0,
        meaning: str = "",
        command: str | None = None,
    ) -> None:
        super().__init__(message)
        self.axis = axis
        self.code = code
        self.meaning = meaning
        self.command = command


class AxisTimeout(AxisError):
    """No (complete) reply in time."""


class AxisDisconnected(AxisError):
    """The controller's port is gone."""


class AxisProtocolError(AxisError):
    """The controller's reply could not be understood."""


@contextmanager
def _translated(axis: str) -> Iterator[None]:
    """Re-raise client and link exceptions as the AxisError family."""
    try:
        yield
    except (GcsError, McsError) as exc:
        raise AxisError(
            f"{axis}: {exc}", axis=axis, code=exc.code, meaning=exc.meaning, command=exc.command
        ) from exc
    except LinkDisconnected as exc:
        raise AxisDisconnected(
            f"{axis}: {exc}", axis=axis, meaning="disconnected", command=exc.command
        ) from exc
    except LinkTimeout as exc:
        meaning = (
            "truncated reply"
            if isinstance(exc, LinkTruncated)
            else "slow reply"
            if isinstance(exc, LinkSlow)
            else "no reply"
        )
        raise AxisTimeout(
            f"{axis}: {exc}", axis=axis, meaning=meaning, command=exc.command
        ) from exc
    except LinkGarbled as exc:
        raise AxisProtocolError(
            f"{axis}: {exc}", axis=axis, meaning="garbled reply", command=exc.command
        ) from exc


class LinearAxis:
    """An X or Y stage on a PI C-863; positions in metres."""

    kind = "linear"

    def __init__(
        self,
        device: GcsDevice,
        name: str,
        *,
        velocity: float | None = None,
        reference_method: str = "FRF",
    ) -> None:
        if reference_method.upper() not in REFERENCE_METHODS:
            raise ValueError(
                f"reference_method must be one of {REFERENCE_METHODS}, got {reference_method!r}"
            )
        self.device = device
        self.name = name
        self.velocity = velocity
        self.reference_method = reference_method.upper()
        self._identity: str | None = None

    def __repr__(self) -> str:
        return f"LinearAxis({self.name!r}, {self.device!r})"

    @property
    def port(self) -> str:
        return self.device.connection.url

    @property
    def connected(self) -> bool:
        return self.device.connection.is_open

    def connect(self) -> None:
        """Open the port if needed, identify, check the axis, servo on, set the velocity."""
        with _translated(self.name):
            self.device.connection.open()
            self._identity = self.device.identify()
            axes = self.device.axes()
            if self.device.axis not in axes:
                raise AxisError(
                    f"{self.name}: axis {self.device.axis!r} not on the controller at "
                    f"{self.port} (it has {axes})",
                    axis=self.name,
                    code=15,
                    meaning="invalid axis identifier",
                )
            self.device.set_servo(True)  # closes the loop where the stage is: no motion
            if self.velocity is not None:
                self.device.set_velocity(self.velocity)

    def close(self) -> None:
        """Close the port (shared by every device on a daisy chain)."""
        self.device.connection.close()

    def identity(self) -> str:
        """The controller's `*IDN?` line."""
        if self._identity is None:
            with _translated(self.name):
                self._identity = self.device.identify()
        return self._identity

    def move_to(self, position: float) -> None:
        """Start an absolute move to `position` [m]."""
        with _translated(self.name):
            self.device.move_absolute(position)

    def position(self) -> float:
        """Current position [m]."""
        with _translated(self.name):
            return self.device.position()

    def on_target(self) -> bool:
        """The controller's on-target flag."""
        with _translated(self.name):
            return self.device.on_target()

    def is_moving(self) -> bool:
        """True while the axis moves (including reference moves)."""
        with _translated(self.name):
            return self.device.is_moving()

    def stop(self) -> None:
        """Halt the axis now."""
        with _translated(self.name):
            self.device.halt()

    def reference(self) -> None:
        """Start the reference move (`RON 1` then FRF/FNL/FPL); poll `is_referenced()`."""
        with _translated(self.name):
            self.device.set_reference_mode(True)
            self.device.start_reference(self.reference_method)

    def is_referenced(self) -> bool:
        with _translated(self.name):
            return self.device.is_referenced()

    def limits(self) -> tuple[float, float]:
        """The controller's soft limits `TMN?`/`TMX?` [m]."""
        with _translated(self.name):
            return self.device.soft_limits()

    def set_velocity(self, velocity: float) -> None:
        """Closed-loop velocity [m/s]."""
        with _translated(self.name):
            self.device.set_velocity(velocity)
        self.velocity = velocity


class RotaryAxis:
    """The Θ stage on a SmarAct MCS channel; angles in radians."""

    kind = "rotary"

    def __init__(
        self,
        channel: McsChannel,
        name: str,
        *,
        velocity: float | None = None,
        limits: tuple[float, float] = (-math.inf, math.inf),
        reference_direction: int = 0,
        auto_zero: bool = True,
        sensor_mode: int = 1,
    ) -> None:
        lower, upper = limits
        if not lower < upper:
            raise ValueError(f"limits must satisfy lower < upper, got {limits!r}")
        self.channel = channel
        self.name = name
        self.velocity = velocity
        self._limits = (float(lower), float(upper))
        self.reference_direction = reference_direction
        self.auto_zero = auto_zero
        self.sensor_mode = sensor_mode
        self._identity: str | None = None

    def __repr__(self) -> str:
        return f"RotaryAxis({self.name!r}, {self.channel!r})"

    @property
    def port(self) -> str:
        return self.channel.connection.url

    @property
    def connected(self) -> bool:
        return self.channel.connection.is_open

    def connect(self) -> None:
        """Open the port (synchronous mode), sensors on, check the channel, set the speed."""
        conn = self.channel.connection
        with _translated(self.name):
            conn.open()
            if conn.sensor_mode() != self.sensor_mode:
                conn.set_sensor_mode(self.sensor_mode)
            count = conn.channel_count()
            if self.channel.channel >= count:
                raise AxisError(
                    f"{self.name}: channel {self.channel.channel} not on the controller at "
                    f"{self.port} (it has {count})",
                    axis=self.name,
                    code=7,
                    meaning="invalid parameter",
                )
            self._identity = self._read_identity()
            if self.velocity is not None:
                self.channel.set_speed(self.velocity)

    def close(self) -> None:
        self.channel.connection.close()

    def identity(self) -> str:
        """`:GSI` answer, channel and sensor type."""
        if self._identity is None:
            with _translated(self.name):
                self._identity = self._read_identity()
        return self._identity

    def _read_identity(self) -> str:
        system = self.channel.connection.system_id()
        return f"{system} channel {self.channel.channel} sensor type {self.channel.sensor_type()}"

    def move_to(self, position: float) -> None:
        """Start an absolute move to `position` [rad] (holding the target afterwards)."""
        lower, upper = self._limits
        if not lower <= position <= upper:
            raise AxisError(
                f"{self.name}: target {position!r} rad outside the limits [{lower}, {upper}] rad",
                axis=self.name,
                meaning="outside configured limits",
            )
        with _translated(self.name):
            self.channel.move_absolute(position, HOLD_FOREVER)

    def position(self) -> float:
        with _translated(self.name):
            return self.channel.angle()

    def on_target(self) -> bool:
        """True once the channel stopped or holds its target (`:GS` 0 or 3)."""
        with _translated(self.name):
            return self.channel.status() in (STATUS_STOPPED, STATUS_HOLDING)

    def is_moving(self) -> bool:
        with _translated(self.name):
            return self.channel.status() not in (STATUS_STOPPED, STATUS_HOLDING)

    def status_text(self) -> str:
        """The `:GS` status as words."""
        with _translated(self.name):
            code = self.channel.status()
        return MCS_STATUS.get(code, f"status {code}")

    def stop(self) -> None:
        with _translated(self.name):
            self.channel.stop()

    def reference(self) -> None:
        """Start the reference-mark search (`:FRM`); poll `is_referenced()`."""
        with _translated(self.name):
            self.channel.find_reference(self.reference_direction, HOLD_FOREVER, self.auto_zero)

    def is_referenced(self) -> bool:
        with _translated(self.name):
            return self.channel.physical_position_known()

    def limits(self) -> tuple[float, float]:
        """The configured range [rad] (the MCS reports none over this protocol)."""
        return self._limits

    def set_velocity(self, velocity: float) -> None:
        """Closed-loop speed [rad/s]."""
        with _translated(self.name):
            self.channel.set_speed(velocity)
        self.velocity = velocity


Axis = LinearAxis | RotaryAxis
