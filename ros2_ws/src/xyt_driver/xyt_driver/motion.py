"""The motion contract of driver_node and sim_stage, once, over any stage backend (no ROS).

`MotionController` owns what both nodes promise on `/xyt/move_joints`,
`/xyt/reference` and `/xyt/stop` (docs/conventions.md): one goal at a time (move
or reference; another is refused), refusals named before any motion
(`"refused: <reason>"`, with the error code where the result has one), move
supervision (follow the joints until every one is on target within its
tolerance, feedback, timeout), cancel and stop (the stop commands leave from the
calling thread at once; the goal then ends), and settle detection (when the
joints settled, in the outcome). A node maps an `Outcome` to its action result.

`StageBackend` is what a backend offers: the real controllers
(`controller_backend.ControllerStageBackend`) or the simulated stage
(`sim_backend.SimulatedStageBackend`). SI units (m, m, rad, s); every call returns
at once or within the controllers' timeouts. `Clock` is the backend's time base:
the wall clock for the controllers, simulated time for the simulator; the
controller only waits on events through it (never a bare sleep).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from enum import Enum
from typing import Protocol

from xyt_core.model.kinematics import JointLimits, UnreachableError

Log = Callable[[str, str], None]  # (level, message); level: info, warn, error

CODE_NOT_REFERENCED = 5
CODE_OUT_OF_LIMITS = 7
CODE_STOPPED = 10  # /xyt/stop, deactivation, shut-down
STOP_REASON = "stopped by /xyt/stop"


# -- time ---------------------------------------------------------------------------


class Clock(Protocol):
    """A backend's time base [s]."""

    def now(self) -> float:
        """Current time [s] (monotonic)."""
        ...

    def wait(self, event: threading.Event, until: float) -> bool:
        """Block until `event` is set or `now() >= until` (may return earlier); event set?"""
        ...


class WallClock:
    """`time.monotonic` (the controllers' time base)."""

    def now(self) -> float:
        return time.monotonic()

    def wait(self, event: threading.Event, until: float) -> bool:
        return event.wait(max(0.0, until - time.monotonic()))


class SimClock:
    """Simulated time `now()` that runs `scale` times faster than the wall clock.

    `max_wall_wait` bounds one wait [s, wall] when the rate is not known exactly
    (simulated time driven by someone else's /clock): the caller then re-checks.
    """

    def __init__(
        self, now: Callable[[], float], scale: float = 1.0, max_wall_wait: float = math.inf
    ) -> None:
        if not (math.isfinite(scale) and scale > 0):
            raise ValueError(f"scale must be > 0, got {scale}")
        self._now, self.scale, self.max_wall_wait = now, scale, max_wall_wait

    @classmethod
    def running(cls, scale: float = 1.0, start: float = 0.0) -> SimClock:
        """A clock of its own: `start` now, advancing `scale` simulated s per wall s."""
        wall0 = time.monotonic()
        return cls(lambda: start + (time.monotonic() - wall0) * scale, scale)

    def now(self) -> float:
        return self._now()

    def wait(self, event: threading.Event, until: float) -> bool:
        wall = max(0.0, until - self._now()) / self.scale
        return event.wait(min(wall, self.max_wall_wait))


# -- what a backend offers --------------------------------------------------------------


class BackendError(Exception):
    """A backend command or reading failed; `code` is the controller's error code (or 0)."""

    def __init__(self, message: str, code: int = 0) -> None:
        super().__init__(message)
        self.code = code


@dataclass(frozen=True)
class JointInfo:
    """One joint as the backend knows it now (SI units)."""

    name: str
    limits: tuple[float, float]  # soft limits in force
    tolerance: float  # on-target tolerance
    referenced: bool
    connected: bool = True
    reason: str = ""  # why it is not connected
    identity: str = ""
    port: str = ""


@dataclass(frozen=True)
class JointReading:
    """One reading of the three joints (None where a joint could not be read)."""

    time: float  # clock time the reading began
    positions: tuple[float | None, ...]  # m, m, rad
    on_target: tuple[bool | None, ...]  # the controller's flag (None: not asked)
    velocities: tuple[float | None, ...] = (None, None, None)
    fault: BackendError | None = None  # first fault since the last move or reference began
    settled_at: float | None = None  # when the motion settles, where the backend knows it
    stamp: float | None = None  # when the joints were read (for stamps; None: `time`)

    def complete(self) -> bool:
        """Every joint position was read."""
        return all(p is not None for p in self.positions)


class StageBackend(Protocol):
    """The three stages behind one API; SI units; nothing blocks beyond a command timeout."""

    clock: Clock
    poll_period: float  # [s, clock] longest the supervision waits between two readings

    def joints(self) -> tuple[JointInfo, ...]:
        """Names, limits, tolerances, referenced and connected state of the joints."""
        ...

    def read(self, since: float | None = None, status: bool = True) -> JointReading:
        """A reading begun at or after `since` and at most `poll_period` old (with the
        on-target flags if `status`); may share one with another caller."""
        ...

    def start_move(self, targets: tuple[float, float, float]) -> float | None:
        """Start a move of all three joints to `targets` (BackendError if refused); the
        clock time the motion began where the backend knows it exactly, else None."""
        ...

    def move_timeout(
        self, start: Sequence[float | None], targets: tuple[float, float, float]
    ) -> float:
        """Timeout [s] of a move from `start` when neither the goal nor the node sets one."""
        ...

    def stop(self) -> list[str]:
        """Stop every joint now (also a reference move); what could not be stopped."""
        ...

    def start_reference(self, which: Sequence[bool]) -> None:
        """Start the reference moves of the selected joints (BackendError if refused)."""
        ...

    def poll_referenced(self, which: Sequence[bool]) -> list[bool]:
        """Whether each joint is referenced now (asking the selected ones)."""
        ...


# -- outcomes -----------------------------------------------------------------------------


class Status(Enum):
    """How a goal ended."""

    SUCCEEDED = "succeeded"
    ABORTED = "aborted"
    CANCELED = "canceled"


@dataclass(frozen=True)
class Outcome:
    """How a move or reference goal ended; what a node puts in the action result."""

    status: Status
    message: str  # "on target", "refused: …", "timeout: …", "canceled: …", …
    error_code: int = 0
    joints: tuple[float | None, ...] = (None, None, None)  # final positions (None: not read)
    referenced: tuple[bool, ...] = ()  # reference goals: every joint's flag at the end
    started_at: float | None = None  # clock time the motion commands had gone out
    settled_at: float | None = None  # succeeded moves: clock time the joints settled on target
    refused: bool = False  # ended before any motion was commanded
    stop_took: float | None = None  # [s, wall] cancel: request → stop commands acknowledged


@dataclass(frozen=True)
class MoveFeedback:
    """Progress of a move."""

    positions: tuple[float, ...]  # m, m, rad
    remaining: float  # largest remaining distance / starting distance, in [0, 1]


@dataclass
class _Goal:
    kind: str  # "move" or "reference"
    token: object
    sent_at: float = math.inf  # clock time the motion commands went out
    wake: threading.Event = field(default_factory=threading.Event)
    cancel: threading.Event = field(default_factory=threading.Event)
    halt_reason: str | None = None
    stopped_at: float = -math.inf  # clock time a cancel stopped the stages
    stop_took: float | None = None


# -- the controller -----------------------------------------------------------------------


class MotionController:
    """Goal arbitration, move and reference supervision, cancel, stop; see the module docstring.

    `move` and `reference` block their caller (an action's execute callback) until
    the goal ends; `cancel`, `stop`, `halt` and `disable` may be called from any
    other thread and stop the stages before they return. `default_timeout` [s] is
    the move timeout when a goal gives none (0: the backend's, from the distance).
    """

    def __init__(
        self,
        backend: StageBackend,
        *,
        default_timeout: float = 0.0,
        reference_timeout: float = 60.0,
        feedback_period: float = 0.05,
        reference_poll: float = 0.05,
        enabled: bool = True,
        disabled_reason: Callable[[], str] = lambda: "motion is disabled",
        log: Log | None = None,
    ) -> None:
        for name, value in (
            ("default_timeout", default_timeout),
            ("reference_timeout", reference_timeout),
            ("feedback_period", feedback_period),
            ("reference_poll", reference_poll),
        ):
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {value}")
        self.backend = backend
        self.clock = backend.clock
        self.default_timeout = default_timeout
        self.reference_timeout = reference_timeout
        self.feedback_period = feedback_period
        self.reference_poll = reference_poll
        self._enabled = enabled
        self._disabled_reason = disabled_reason
        self._log = log or (lambda _level, _message: None)
        self._lock = threading.Lock()
        self._goal: _Goal | None = None
        self._last: JointReading | None = None

    # -- state ------------------------------------------------------------------------

    @property
    def busy(self) -> str:
        """The kind of the running goal ("move", "reference"), '' when idle."""
        goal = self._goal
        return goal.kind if goal is not None else ""

    @property
    def enabled(self) -> bool:
        return self._enabled

    def enable(self) -> None:
        """Accept goals from now on."""
        with self._lock:
            self._enabled = True

    def disable(self, reason: str, stop_stages: bool = True) -> list[str]:
        """Refuse goals from now on; end a running one with `reason` (code 10), stop the stages."""
        with self._lock:  # no goal claims the stages after this (see _claim)
            self._enabled = False
        return self.halt(reason, stop_stages)

    def halt(self, reason: str, stop_stages: bool = True) -> list[str]:
        """Stop the stages and end a running goal with `reason`; what could not be stopped."""
        problems = self.backend.stop() if stop_stages else []
        goal = self._goal
        if goal is not None:
            goal.halt_reason = reason
            goal.wake.set()
        if problems:
            self._log("error", f"{reason}: stop incomplete: {'; '.join(problems)}")
        return problems

    def stop(self) -> tuple[bool, str]:
        """`/xyt/stop`: stop the stages, abort a running goal; (success, message)."""
        problems = self.halt(STOP_REASON)
        return not problems, "all axes stopped" if not problems else "; ".join(problems)

    def cancel(self, token: object = None) -> bool:
        """Cancel the running goal started with `token`: stop the stages now, then end it."""
        goal = self._goal
        if goal is None or goal.token is not token or goal.cancel.is_set():
            return False
        start = time.monotonic()
        problems = self.backend.stop()
        goal.stop_took = time.monotonic() - start
        goal.stopped_at = self.clock.now()
        if problems:
            self._log("error", f"cancel: stop incomplete: {'; '.join(problems)}")
        goal.cancel.set()
        goal.wake.set()
        return True

    # -- moves --------------------------------------------------------------------------

    def move(
        self,
        targets: Sequence[float],
        timeout: float = 0.0,
        *,
        token: object = None,
        feedback: Callable[[MoveFeedback], None] | None = None,
        cancel_requested: Callable[[], bool] | None = None,
    ) -> Outcome:
        """Move the joints to `targets` (m, m, rad) and follow them until the goal ends.

        `timeout` [s]: 0 takes the default. `token` names the goal for `cancel`;
        `cancel_requested` is also asked on each cycle (a goal handle's flag).
        """
        targets = tuple(float(v) for v in targets)
        reason, code, start = self._move_refusal(targets, float(timeout))
        if reason:
            return self._refused(reason, code)
        goal, busy = self._claim("move", token)
        if goal is None:
            return self._refused(busy)
        try:
            try:
                began = self.backend.start_move(targets)
            except BackendError as exc:
                return self._aborted(goal, self._stop_after(exc), exc.code)
            goal.sent_at = self.clock.now() if began is None else began
            timeout = (
                timeout
                or self.default_timeout
                or self.backend.move_timeout(start.positions, targets)
            )
            return self._follow(goal, start, targets, timeout, feedback, cancel_requested)
        finally:
            self._release(goal)

    def _move_refusal(
        self, targets: tuple[float, ...], timeout: float
    ) -> tuple[str, int, JointReading | None]:
        """Why a move cannot start ('' if it can), its error code, and the joints now."""
        if not self._enabled:
            return self._disabled_reason(), 0, None
        if len(targets) != 3:
            return f"need 3 joint targets, got {len(targets)}", 0, None
        if not all(math.isfinite(v) for v in (*targets, timeout)):
            return f"non-finite goal {targets}, timeout {timeout}", 0, None
        if timeout < 0:
            return f"negative timeout {timeout} s", 0, None
        joints = self.backend.joints()
        down = _unavailable(joints, [True] * 3)
        if down:
            return down, 0, None
        unreferenced = [j.name for j in joints if not j.referenced]
        if unreferenced:
            names = ", ".join(unreferenced)
            return f"axes not referenced: {names} (use /xyt/reference)", CODE_NOT_REFERENCED, None
        (x_lo, x_hi), (y_lo, y_hi), (t_lo, t_hi) = (j.limits for j in joints)
        try:
            JointLimits(x_lo, x_hi, y_lo, y_hi, t_lo, t_hi).check(*targets)
        except UnreachableError as exc:
            return str(exc), CODE_OUT_OF_LIMITS, None
        reading = self._read(status=False)  # positions only: the move starts sooner
        if not reading.complete():
            return "joint positions not known yet", 0, None
        return "", 0, reading

    def _follow(
        self,
        goal: _Goal,
        start: JointReading,
        targets: tuple[float, ...],
        timeout: float,
        feedback: Callable[[MoveFeedback], None] | None,
        cancel_requested: Callable[[], bool] | None,
    ) -> Outcome:
        joints = self.backend.joints()
        deadline = goal.sent_at + timeout
        distances = [abs(t - s) for s, t in zip(start.positions, targets, strict=True)]
        next_feedback = -math.inf
        while True:
            if goal.cancel.is_set() or (cancel_requested is not None and cancel_requested()):
                return self._canceled(goal)
            if goal.halt_reason is not None:  # stop again: the move may have begun after it
                return self._aborted(goal, self._stop_after(goal.halt_reason), CODE_STOPPED)
            reading = self._read(since=goal.sent_at)
            if reading.fault is not None:
                fault = reading.fault
                return self._aborted(goal, self._stop_after(fault), fault.code)
            now = self.clock.now()
            fresh = reading.time >= goal.sent_at and reading.complete()
            if fresh and _arrived(reading, targets, joints):
                settled = reading.settled_at if reading.settled_at is not None else reading.time
                self._log("info", f"on target {targets}")
                return Outcome(
                    Status.SUCCEEDED,
                    "on target",
                    joints=reading.positions,
                    started_at=goal.sent_at,
                    settled_at=min(settled, reading.time),
                )
            if now > deadline:
                late = [
                    f"{j.name} at {p!r}, target {t!r}"
                    for j, p, t, on in zip(
                        joints, reading.positions, targets, reading.on_target, strict=True
                    )
                    if p is None or not on or abs(p - t) > j.tolerance
                ]
                message = f"timeout: not on target after {timeout:.2f} s: {'; '.join(late)}"
                return self._aborted(goal, self._stop_after(message))
            if fresh and feedback is not None and now >= next_feedback:
                next_feedback = now + self.feedback_period
                remaining = max(
                    (abs(t - p) / d if d > 0 else 0.0)
                    for p, t, d in zip(reading.positions, targets, distances, strict=True)
                )
                feedback(MoveFeedback(tuple(reading.positions), min(1.0, remaining)))
            wake_at = min(deadline, now + self.backend.poll_period)
            for t in (next_feedback if feedback is not None else math.inf, reading.settled_at):
                if t is not None and now < t < wake_at:
                    wake_at = t
            self.clock.wait(goal.wake, wake_at)
            goal.wake.clear()

    # -- reference ------------------------------------------------------------------------

    def reference(
        self,
        which: Sequence[bool],
        *,
        token: object = None,
        feedback: Callable[[str], None] | None = None,
        cancel_requested: Callable[[], bool] | None = None,
    ) -> Outcome:
        """Reference the selected joints (x, y, theta) and follow them until the goal ends."""
        which = [bool(w) for w in which]
        joints = self.backend.joints()
        if not self._enabled:
            return self._refused(self._disabled_reason())
        if len(which) != len(joints):
            return self._refused(f"need {len(joints)} axis flags, got {len(which)}")
        if not any(which):
            return self._refused("no axis selected")
        down = _unavailable(joints, which)
        if down:
            return self._refused(down)
        goal, busy = self._claim("reference", token)
        if goal is None:
            return self._refused(busy)
        names = ", ".join(j.name for j, w in zip(joints, which, strict=True) if w)
        try:
            try:
                self.backend.start_reference(which)
            except BackendError as exc:
                return self._aborted(goal, self._stop_after(exc))
            goal.sent_at = self.clock.now()
            if feedback is not None:
                feedback(f"referencing {names}")
            deadline = goal.sent_at + self.reference_timeout
            while True:
                if goal.cancel.is_set() or (cancel_requested is not None and cancel_requested()):
                    return self._canceled(goal)
                if goal.halt_reason is not None:
                    return self._aborted(goal, self._stop_after(goal.halt_reason), CODE_STOPPED)
                fault = self._read().fault
                try:
                    if fault is not None:
                        raise fault
                    done = self.backend.poll_referenced(which)
                except BackendError as exc:
                    return self._aborted(goal, self._stop_after(exc))
                if all(d for d, w in zip(done, which, strict=True) if w):
                    self._log("info", f"referenced: {names}")
                    return self._outcome(goal, Status.SUCCEEDED, f"referenced: {names}")
                now = self.clock.now()
                if now > deadline:
                    limit = self.reference_timeout
                    message = f"timeout: {names} not referenced after {limit:.0f} s"
                    return self._aborted(goal, self._stop_after(message))
                self.clock.wait(goal.wake, min(deadline, now + self.reference_poll))
                goal.wake.clear()
        finally:
            self._release(goal)

    # -- helpers ------------------------------------------------------------------------

    def _read(self, since: float | None = None, status: bool = True) -> JointReading:
        reading = self.backend.read(since, status=status)
        self._last = reading
        return reading

    def _claim(self, kind: str, token: object) -> tuple[_Goal | None, str]:
        with self._lock:
            if not self._enabled:  # disabled since the goal was checked
                return None, self._disabled_reason()
            if self._goal is not None:
                running = "move" if self._goal.kind == "move" else "reference move"
                return None, f"busy: another {running} is running"
            self._goal = _Goal(kind, token)
            return self._goal, ""

    def _release(self, goal: _Goal) -> None:
        with self._lock:
            if self._goal is goal:
                self._goal = None

    def _refused(self, reason: str, code: int = 0) -> Outcome:
        self._log("warn", f"goal refused: {reason}")
        last = self._last
        return Outcome(
            Status.ABORTED,
            f"refused: {reason}",
            code,
            joints=last.positions if last is not None else (None, None, None),
            referenced=tuple(j.referenced for j in self.backend.joints()),
            refused=True,
        )

    def _stop_after(self, what: BackendError | str) -> str:
        problems = self.backend.stop()
        tail = "stages stopped" if not problems else f"stop incomplete: {'; '.join(problems)}"
        return f"{what} ({tail})"

    def _outcome(self, goal: _Goal, status: Status, message: str, code: int = 0) -> Outcome:
        """The goal's outcome with the joints read after it ended."""
        reading = self._read(since=self.clock.now(), status=False)
        return Outcome(
            status,
            message,
            code,
            joints=reading.positions,
            referenced=tuple(j.referenced for j in self.backend.joints()),
            started_at=goal.sent_at if math.isfinite(goal.sent_at) else None,
            stop_took=goal.stop_took,
        )

    def _aborted(self, goal: _Goal, message: str, code: int = 0) -> Outcome:
        self._log("error", f"goal aborted: {message}")
        return self._outcome(goal, Status.ABORTED, message, code)

    def _canceled(self, goal: _Goal) -> Outcome:
        if goal.stop_took is None or goal.stopped_at < goal.sent_at:
            # cancelled through cancel_requested only, or before the commands went out
            start = time.monotonic()
            problems = self.backend.stop()
            goal.stop_took = (goal.stop_took or 0.0) + time.monotonic() - start
            if problems:
                self._log("error", f"cancel: stop incomplete: {'; '.join(problems)}")
        took = goal.stop_took * 1e3
        return self._outcome(
            goal, Status.CANCELED, f"canceled: stages stopped {took:.0f} ms after the request"
        )


def _unavailable(joints: Sequence[JointInfo], wanted: Sequence[bool]) -> str:
    down = [j for j, w in zip(joints, wanted, strict=True) if w and not j.connected]
    return ", ".join(f"{j.name} disconnected ({j.reason})" for j in down)


def _arrived(reading: JointReading, targets: Sequence[float], joints: Sequence[JointInfo]) -> bool:
    """Every joint on target (the controller's flag) and within its tolerance."""
    return all(
        on and p is not None and abs(p - t) <= j.tolerance
        for p, t, on, j in zip(reading.positions, targets, reading.on_target, joints, strict=True)
    )
