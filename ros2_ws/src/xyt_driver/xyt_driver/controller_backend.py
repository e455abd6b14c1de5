"""The real controllers (`stage.Stage`: PI C-863 X, Y, SmarAct MCS Θ) as a motion backend.

No ROS. Readings are `Stage.sample()`s on the wall clock (`time.monotonic`). A
reading is shared by every caller within `poll_period` (the node's joint-state
poll and the motion supervision then cost one sampling of the ports, not two);
the first fault any reading met since the last move or reference began is
latched and reported with every reading, so a fault seen by one caller ends the
goal another supervises. AxisError becomes BackendError with the controller's code.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from collections.abc import Callable, Sequence

from xyt_driver.axes import AxisError
from xyt_driver.motion import BackendError, JointInfo, JointReading, WallClock
from xyt_driver.stage import Stage


class ControllerStageBackend:
    """`StageBackend` over a `Stage`; see the module docstring.

    `poll_period` [s] defaults to 1 / publish_rate; the distance-based move timeout is
    the travel time plus `move_timeout_margin` (both from the stage's DriverConfig).
    """

    def __init__(self, stage: Stage, *, poll_period: float | None = None) -> None:
        self.clock = WallClock()
        #: called once a move's, a reference's or a stop's commands went out (the node
        #: then samples at once, so that its joint states show the change without
        #: waiting for the next poll period)
        self.changed: Callable[[], None] | None = None
        self.poll_period = poll_period or 1.0 / stage.config["publish_rate"]
        self._sampling = threading.Lock()  # one sampling of the ports at a time
        self._cache: tuple[JointReading, bool] | None = None  # reading, with status
        self._fault: BackendError | None = None
        self.attach(stage)

    def attach(self, stage: Stage) -> None:
        """Work on `stage` from now on (a node re-creates it on each lifecycle configure)."""
        with self._sampling:
            self.stage = stage
            self._cache, self._fault = None, None

    # -- StageBackend ---------------------------------------------------------------------

    def joints(self) -> tuple[JointInfo, ...]:
        return tuple(
            JointInfo(
                name=j.name,
                limits=j.limits,
                tolerance=j.tolerance,
                referenced=j.referenced,
                connected=j.port.connected,
                reason="" if j.port.connected else j.port.reason,
                identity=j.identity,
                port=j.port.url,
            )
            for j in self.stage.joints
        )

    def read(self, since: float | None = None, status: bool = True) -> JointReading:
        oldest = time.monotonic() - self.poll_period
        if since is not None:
            oldest = max(oldest, since)
        with self._sampling:
            cache = self._cache
            if cache is None or cache[0].time < oldest or (status and not cache[1]):
                sample = self.stage.sample(with_status=status)
                if sample.faults and self._fault is None:
                    self._fault = _backend_error(sample.faults[0])
                times = [t for t in sample.times if t is not None]
                reading = JointReading(
                    time=sample.started,
                    positions=tuple(sample.positions),
                    on_target=tuple(sample.on_target),
                    velocities=tuple(sample.velocities),
                    stamp=sum(times) / len(times) if times else None,
                )
                self._cache = cache = (reading, status)
            fault = self._fault
        reading = cache[0]
        if fault is None:
            return reading
        return dataclasses.replace(reading, fault=fault)

    def start_move(self, targets: tuple[float, float, float]) -> None:
        """Command the three moves (one after the other: when each began is not known)."""
        self._restart()
        try:
            self.stage.move(targets)
        except AxisError as exc:
            raise _backend_error(exc) from exc
        finally:
            self._changed()

    def move_timeout(
        self, start: Sequence[float | None], targets: tuple[float, float, float]
    ) -> float:
        """The longest single-axis travel time plus `move_timeout_margin`."""
        begin = tuple(t if s is None else s for s, t in zip(start, targets, strict=True))
        return self.stage.travel_time(begin, targets) + self.stage.config["move_timeout_margin"]

    def stop(self) -> list[str]:
        try:
            return self.stage.stop_all()
        finally:
            self._changed()

    def start_reference(self, which: Sequence[bool]) -> None:
        self._restart()
        try:
            self.stage.start_reference(list(which))
        except AxisError as exc:
            raise _backend_error(exc) from exc

    def poll_referenced(self, which: Sequence[bool]) -> list[bool]:
        try:
            return self.stage.poll_referenced(list(which))
        except AxisError as exc:
            raise _backend_error(exc) from exc

    def _changed(self) -> None:
        if self.changed is not None:
            self.changed()

    def _restart(self) -> None:
        """A new motion: forget the last fault and every reading from before it."""
        with self._sampling:
            self._cache, self._fault = None, None


def _backend_error(exc: AxisError) -> BackendError:
    return BackendError(str(exc), exc.code)
