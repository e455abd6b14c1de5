"""The simulated stage (`sim_model.SimulatedStage`) as a motion backend (no ROS).

Readings are the model's encoder readings at the clock's (simulated) time, on
target once every axis settled, and carry the model's exact settle time. A
reference move takes `reference_time` per selected axis, one after the other,
and moves nothing. Fault injection: `fail_next_move` (the next move is refused
with a controller error, once), `inject_fault` (readings report a controller
fault from now on, as a controller failing mid-move would, until the next move
or reference); a stuck axis is the model's own (`SimulatedStage.set_stuck`).
"""

from __future__ import annotations

import math
import threading
from collections.abc import Sequence

from xyt_core.model.names import AXES, JOINT_NAMES

from xyt_driver.motion import BackendError, Clock, JointInfo, JointReading
from xyt_driver.sim_model import SimulatedStage

MIN_TOLERANCE = 1e-12  # [m or rad] on target within this when the encoders are exact


class SimulatedStageBackend:
    """`StageBackend` over a `SimulatedStage`; see the module docstring.

    `lock` guards the model (share it with whoever else reads the model, such as
    the node's physics tick); `referenced`: the axes' flags at start.
    """

    def __init__(
        self,
        stage: SimulatedStage,
        clock: Clock,
        *,
        lock: threading.RLock | None = None,
        referenced: Sequence[bool] = (True, True, True),
        reference_time: float = 2.0,
        poll_period: float = 0.05,
    ) -> None:
        if not (math.isfinite(reference_time) and reference_time > 0):
            raise ValueError(f"reference_time must be > 0, got {reference_time}")
        self.stage = stage
        self.clock = clock
        self.poll_period = poll_period
        self.reference_time = reference_time
        self.lock = lock if lock is not None else threading.RLock()
        self.referenced = [bool(r) for r in referenced]
        self._reference: tuple[float, list[int]] | None = None  # start, axes in order
        self._fault: BackendError | None = None
        self._move_fault: BackendError | None = None

    # -- fault injection ----------------------------------------------------------------

    def fail_next_move(self, code: int = 1024) -> None:
        """The next move is refused with controller error `code` (once)."""
        self._move_fault = BackendError(
            f"simulated controller error {code}: motion error (fault injection)", code
        )

    def clear_move_fault(self) -> None:
        """Disarm a `fail_next_move` not yet used."""
        self._move_fault = None

    @property
    def move_fault_armed(self) -> bool:
        return self._move_fault is not None

    def inject_fault(self, message: str, code: int = 0) -> None:
        """Readings report this fault until the next move or reference begins."""
        self._fault = BackendError(message, code)

    # -- StageBackend ---------------------------------------------------------------------

    def joints(self) -> tuple[JointInfo, ...]:
        lim, noise = self.stage.limits, self.stage.noise
        limits = ((lim.x_min, lim.x_max), (lim.y_min, lim.y_max), (lim.theta_min, lim.theta_max))
        resolution = (noise.resolution_m, noise.resolution_m, noise.resolution_rad)
        return tuple(
            JointInfo(
                name=name,
                limits=limits[i],
                tolerance=max(resolution[i], MIN_TOLERANCE),
                referenced=self.referenced[i],
                identity=f"simulated {axis} axis (xyt_driver sim_stage)",
                port="sim",
            )
            for i, (axis, name) in enumerate(zip(AXES, JOINT_NAMES, strict=True))
        )

    def read(self, since: float | None = None, status: bool = True) -> JointReading:
        with self.lock:
            t = self.clock.now()
            settled = self.stage.settled_at()
            return JointReading(
                time=t,
                positions=tuple(float(v) for v in self.stage.joint_readings(t)),
                on_target=self.stage.axes_on_target(t),
                velocities=tuple(float(v) for v in self.stage.joint_velocities(t)),
                fault=self._fault,
                settled_at=settled if math.isfinite(settled) else None,
            )

    def start_move(self, targets: tuple[float, float, float]) -> float:
        with self.lock:
            fault, self._move_fault = self._move_fault, None
            if fault is not None:
                raise fault
            self._fault = None
            t = self.clock.now()
            try:
                self.stage.move_to(targets, t)
            except ValueError as exc:  # also UnreachableError
                raise BackendError(f"simulated stage refused the move: {exc}") from exc
            return t

    def move_timeout(
        self, start: Sequence[float | None], targets: tuple[float, float, float]
    ) -> float:
        """Twice the travel and settling time, plus 2 s."""
        s = self.stage
        velocities = (s.velocity_m_s, s.velocity_m_s, s.velocity_rad_s)
        travel = max(
            abs(t - (p if p is not None else t)) / v
            for p, t, v in zip(start, targets, velocities, strict=True)
        )
        return 2.0 * (travel + s.settle_s) + 2.0

    def stop(self) -> list[str]:
        with self.lock:
            self.stage.stop(self.clock.now())
            self._reference = None  # axes not yet done stay unreferenced
        return []

    def start_reference(self, which: Sequence[bool]) -> None:
        with self.lock:
            self._fault = None
            order = [i for i, w in enumerate(which) if w]
            for i in order:
                self.referenced[i] = False
            self._reference = (self.clock.now(), order)

    def poll_referenced(self, which: Sequence[bool]) -> list[bool]:
        with self.lock:
            if self._reference is not None:
                start, order = self._reference
                now = self.clock.now()
                for k, i in enumerate(order):
                    if now >= start + (k + 1) * self.reference_time:
                        self.referenced[i] = True
                if all(self.referenced[i] for i in order):
                    self._reference = None
            return list(self.referenced)
