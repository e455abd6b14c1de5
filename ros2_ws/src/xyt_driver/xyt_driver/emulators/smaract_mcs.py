"""Byte-level emulator of a SmarAct MCS (ASCII protocol) with rotary channels.

`McsEmulator` frames the byte stream (text before `:` ignored, one command per
LF line), parses strictly (`:E-1,1` syntax, `:E-1,2` unknown command, `:E-1,5/6`
parameter count, `:E<ch>,7` parameter out of range, …) and keeps per-channel
state: angle, target, status (`:GS` codes), hold time, closed-loop speed,
reference mark and physical-position-known flag.

Motion model: constant closed-loop speed (`:SCLS`; 0 = speed control off, then
`free_speed`), `settle_time` in status 4 (targeting), then holding (3) for the
hold time (60000 ms = for ever) and stopped (0). The reference mark is at 0°
of the physical scale; `:FRM` with auto-zero makes the mark the new zero.
Choices where the sources are silent are marked *unconfirmed*.
"""

from __future__ import annotations

import math
import re
import threading
import time
from dataclasses import dataclass

from xyt_driver.emulators.faults import FaultState
from xyt_driver.emulators.pty_server import Reply

UDEG_PER_REV = 360_000_000
HOLD_FOREVER = 60000
MAX_SPEED = 100_000_000  # [µ°/s] largest :SCLS value (*unconfirmed* for rotary sensors)
_INT32 = 2**31 - 1
_NAME = re.compile(r"([A-Z]+)(.*)")
_INT = re.compile(r"-?\d+")

STOPPED, HOLDING, TARGETING, FINDING_REF = 0, 3, 4, 7


@dataclass
class McsConfig:
    """Fixed properties of the emulated MCS (angles in µ°, speeds in µ°/s, times in s)."""

    channels: int = 1
    system_id: str = "3118000042"  # :GSI answers `:ID<system_id>` (format *unconfirmed*)
    interface_version: tuple[int, int, int] = (1, 3, 9)
    sensor_type: int = 2  # :GST code for the rotary sensor (*unconfirmed*)
    start_angle: float = -2_000_000.0  # physical angle at power-up (reported as 0)
    free_speed: float = 90_000_000.0  # speed when speed control is off
    settle_time: float = 0.01


class _Refused(Exception):
    def __init__(self, code: int, channel: int = -1) -> None:
        super().__init__(code)
        self.code = code
        self.channel = channel


class _Channel:
    def __init__(self, config: McsConfig) -> None:
        self.config = config
        self.position = 0.0  # reported [µ°]
        self.offset = -config.start_angle  # reported - physical
        self.known = False
        self.speed = 0
        self.motion: str | None = None  # "target" or "reference"
        self.goal = 0.0
        self.hold_ms = 0
        self.auto_zero = False
        self.arrived_at: float | None = None
        self.hold_until: float | None = None  # holding after a move (inf = for ever)
        self.last = time.monotonic()

    @property
    def status(self) -> int:
        if self.motion == "reference":
            return FINDING_REF
        if self.motion == "target":
            return TARGETING
        return HOLDING if self.hold_until is not None else STOPPED

    def update(self, now: float, stuck: bool) -> None:
        dt, self.last = now - self.last, now
        if self.hold_until is not None and now >= self.hold_until:
            self.hold_until = None
        if self.motion is None or stuck or dt <= 0:
            return
        speed = self.speed or self.config.free_speed
        if self.arrived_at is None:
            remaining = self.goal - self.position
            step = speed * dt
            if abs(remaining) > step:
                self.position += math.copysign(step, remaining)
                return
            self.position = self.goal
            self.arrived_at = now - (step - abs(remaining)) / speed
        if now - self.arrived_at >= self.config.settle_time:
            done_at = self.arrived_at + self.config.settle_time
            if self.motion == "reference":
                self.known = True
                if self.auto_zero:
                    self.offset -= self.position
                    self.position = 0.0
            self.motion, self.arrived_at = None, None
            if self.hold_ms == HOLD_FOREVER:
                self.hold_until = math.inf
            elif self.hold_ms > 0 and now < done_at + self.hold_ms / 1000:
                self.hold_until = done_at + self.hold_ms / 1000

    def start(self, kind: str, goal: float, hold_ms: int) -> None:
        self.motion, self.goal, self.hold_ms = kind, goal, hold_ms
        self.arrived_at, self.hold_until = None, None

    def stop(self) -> None:
        self.motion, self.arrived_at, self.hold_until = None, None, None

    def angle(self) -> tuple[int, int]:
        revolution, micro_degrees = divmod(round(self.position), UDEG_PER_REV)
        return micro_degrees, revolution


# name -> (number of parameters, first parameter is a channel)
_SIGNATURES: dict[str, tuple[int, bool]] = {
    "GSI": (0, False),
    "GIV": (0, False),
    "GNC": (0, False),
    "GCM": (0, False),
    "SCM": (1, False),
    "GSE": (0, False),
    "SSE": (1, False),
    "GST": (1, True),
    "GS": (1, True),
    "GA": (1, True),
    "GP": (1, True),
    "MAA": (4, True),
    "MAR": (4, True),
    "MPA": (3, True),
    "MPR": (3, True),
    "S": (1, True),
    "FRM": (4, True),
    "GPPK": (1, True),
    "SCLS": (2, True),
    "GCLS": (1, True),
}
_MOVEMENT = ("MAA", "MAR", "MPA", "MPR", "S", "FRM")


class McsEmulator:
    """The MCS byte stream of one port."""

    def __init__(self, config: McsConfig | None = None, faults: FaultState | None = None):
        self.config = config or McsConfig()
        self.faults = faults or FaultState()
        self.channels = [_Channel(self.config) for _ in range(self.config.channels)]
        self.sensor_mode = 1
        self.communication_mode = 0
        self._buf = bytearray()
        self._lock = threading.RLock()

    def reset(self) -> None:
        self._buf.clear()

    def feed(self, data: bytes) -> list[Reply]:
        replies: list[Reply] = []
        self._buf.extend(data)
        while (end := self._buf.find(b"\n")) >= 0:
            line = bytes(self._buf[:end])
            del self._buf[: end + 1]
            start = line.find(b":")
            if start < 0:
                continue  # text outside a command is ignored
            reply = self.execute(line[start + 1 :].decode("latin-1"))
            if reply is not None:
                replies.append(((reply + "\n").encode("latin-1"), self.faults))
        if len(self._buf) > 4096:  # garbage without LF: drop it
            self._buf.clear()
        return replies

    def update(self) -> None:
        """Advance every channel's motion to now."""
        with self._lock:
            now = time.monotonic()
            for channel in self.channels:
                channel.update(now, self.faults.stuck)

    def execute(self, text: str) -> str | None:
        """Run one command (the text after `:`); return the reply line or None."""
        with self._lock:
            self.update()
            try:
                name, params = self._parse(text)
                injected = self.faults.take_error(name, name.startswith("G"))
                channel = params[0] if _SIGNATURES[name][1] else -1
                if injected:
                    return f":E{channel},{injected}"
                reply = getattr(self, f"_cmd_{name}")(*params)
            except _Refused as refused:
                return f":E{refused.channel},{refused.code}"
            if reply is None:
                if name in _MOVEMENT and self.communication_mode == 1:
                    return None  # asynchronous mode: movements are not acknowledged
                return f":E{channel},0"
            return reply

    def _parse(self, text: str) -> tuple[str, list[int]]:
        match = _NAME.fullmatch(text)
        if match is None:
            raise _Refused(1)
        name, rest = match.groups()
        if name not in _SIGNATURES:
            raise _Refused(2)
        tokens = rest.split(",") if rest else []
        if any(not t for t in tokens):
            raise _Refused(1)
        if any(not _INT.fullmatch(t) for t in tokens):
            raise _Refused(4)
        params = [int(t) for t in tokens]
        if any(abs(p) > _INT32 for p in params):
            raise _Refused(3)
        count, has_channel = _SIGNATURES[name]
        if len(params) < count:
            raise _Refused(5)
        if len(params) > count:
            raise _Refused(6)
        if has_channel and not 0 <= params[0] < len(self.channels):
            raise _Refused(7)  # invalid channel index: system-level (*unconfirmed*)
        return name, params

    # -- helpers ----------------------------------------------------------------

    @staticmethod
    def _check(condition: bool, ch: int, code: int = 7) -> None:
        if not condition:
            raise _Refused(code, ch)

    def _sensor_on(self, ch: int) -> None:
        self._check(self.sensor_mode != 0, ch, 140)

    def _hold(self, ch: int, hold: int) -> int:
        self._check(0 <= hold <= HOLD_FOREVER, ch)
        return hold

    # -- commands ---------------------------------------------------------------

    def _cmd_GSI(self) -> str:
        return f":ID{self.config.system_id}"

    def _cmd_GIV(self) -> str:
        return ":IV{},{},{}".format(*self.config.interface_version)

    def _cmd_GNC(self) -> str:
        return f":N{len(self.channels)}"

    def _cmd_GCM(self) -> str:
        return f":CM{self.communication_mode}"

    def _cmd_SCM(self, mode: int) -> None:
        self._check(mode in (0, 1), -1)
        self.communication_mode = mode

    def _cmd_GSE(self) -> str:
        return f":SE{self.sensor_mode}"

    def _cmd_SSE(self, mode: int) -> None:
        self._check(mode in (0, 1, 2), -1)
        self.sensor_mode = mode

    def _cmd_GST(self, ch: int) -> str:
        return f":ST{ch},{self.config.sensor_type}"

    def _cmd_GS(self, ch: int) -> str:
        return f":S{ch},{self.channels[ch].status}"

    def _cmd_GA(self, ch: int) -> str:
        self._sensor_on(ch)
        micro_degrees, revolution = self.channels[ch].angle()
        return f":A{ch},{micro_degrees},{revolution}"

    def _cmd_GP(self, ch: int) -> str:
        raise _Refused(143, ch)  # rotary sensor: no linear position

    def _cmd_MAA(self, ch: int, micro_degrees: int, revolution: int, hold: int) -> None:
        self._check(0 <= micro_degrees < UDEG_PER_REV, ch)
        self._check(-32768 <= revolution <= 32767, ch)
        hold = self._hold(ch, hold)
        self._sensor_on(ch)
        self.channels[ch].start("target", revolution * UDEG_PER_REV + micro_degrees, hold)

    def _cmd_MAR(self, ch: int, micro_degrees: int, revolution: int, hold: int) -> None:
        self._check(-UDEG_PER_REV < micro_degrees < UDEG_PER_REV, ch)
        self._check(-32768 <= revolution <= 32767, ch)
        hold = self._hold(ch, hold)
        self._sensor_on(ch)
        channel = self.channels[ch]
        channel.start("target", channel.position + revolution * UDEG_PER_REV + micro_degrees, hold)

    def _cmd_MPA(self, ch: int, position: int, hold: int) -> None:
        raise _Refused(143, ch)

    _cmd_MPR = _cmd_MPA

    def _cmd_S(self, ch: int) -> None:
        self.channels[ch].stop()

    def _cmd_FRM(self, ch: int, direction: int, hold: int, auto_zero: int) -> None:
        self._check(direction in (0, 1, 2, 3), ch)
        self._check(auto_zero in (0, 1), ch)
        hold = self._hold(ch, hold)
        self._sensor_on(ch)
        channel = self.channels[ch]
        physical = channel.position - channel.offset
        turns = physical / UDEG_PER_REV
        mark = (math.ceil(turns) if direction in (0, 2) else math.floor(turns)) * UDEG_PER_REV
        channel.auto_zero = bool(auto_zero)
        channel.start("reference", mark + channel.offset, hold)

    def _cmd_GPPK(self, ch: int) -> str:
        return f":PPK{ch},{int(self.channels[ch].known)}"

    def _cmd_SCLS(self, ch: int, speed: int) -> None:
        self._check(0 <= speed <= MAX_SPEED, ch)
        self.channels[ch].speed = speed

    def _cmd_GCLS(self, ch: int) -> str:
        return f":CLS{ch},{self.channels[ch].speed}"
