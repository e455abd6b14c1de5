"""The rig: what a procedure needs from the stages and the camera (no ROS import).

`Rig` is the contract every rig keeps (move, measure, cancelled). The optional
capabilities are protocols of their own, checked with ``isinstance``:
`PipelinedRig` (frames taken ahead of their centroids), `ApproachingRig` (a fresh
approach from one side) and `BenchClock` (bench seconds and frames, for the bench
record). `calibration_node`'s RosRig implements them all with the driver's
MoveJoints action and the vision node's centroids; the tests implement them with a
synthetic plant. Also here: the samples, the `ProcedureError` family whose message is
the reason an action ends with, the `Recorder` and `UnidirectionalRig`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

__all__ = [
    "ApproachingRig",
    "BenchClock",
    "Cancelled",
    "CentroidSample",
    "Joints",
    "MoveFailed",
    "PendingSample",
    "PipelinedRig",
    "ProcedureError",
    "Recorder",
    "Rig",
    "SphereLost",
    "Unreachable",
    "VisionTimeout",
    "pipelined",
    "UnidirectionalRig",
]


class ProcedureError(RuntimeError):
    """A sequence cannot go on; the message is the reason reported to the user."""


class MoveFailed(ProcedureError):
    """The driver refused or aborted a move, or it did not finish in time."""


class VisionTimeout(ProcedureError):
    """No centroid from a frame taken after the stages settled arrived in time."""


class SphereLost(ProcedureError):
    """The sphere is not (fully) in the field of view."""


class Unreachable(ProcedureError):
    """A target needs joints outside the limits."""


class Cancelled(ProcedureError):
    """The goal was cancelled."""


@dataclass(frozen=True)
class Joints:
    """Joint readings (m, m, rad)."""

    x: float
    y: float
    theta: float


@dataclass(frozen=True)
class CentroidSample:
    """One centroid from the vision node (px), with its frame's stamp (s, node clock)."""

    found: bool
    u: float
    v: float
    stamp: float
    reason: str = ""


@dataclass(frozen=True)
class PendingSample:
    """The settled frames of a pose, taken but not yet measured (`Rig.capture`).

    stamps_ns: the frames' stamps [ns, node clock], all after the move settled; joints:
    the readings at the pose. `Rig.resolve` later matches their centroids by stamp.
    """

    stamps_ns: tuple[int, ...]
    joints: Joints


class Rig(Protocol):
    """What every procedure needs from the stages and the camera."""

    def move(self, x: float, y: float, theta: float) -> Joints:
        """Move to the joint targets and wait until settled (MoveFailed, Cancelled)."""
        ...

    def measure(self) -> tuple[CentroidSample, Joints]:
        """A centroid from a frame taken after the last move settled, and the joints then."""
        ...

    def cancelled(self) -> bool:
        """True once the goal has been cancelled."""
        ...


@runtime_checkable
class PipelinedRig(Rig, Protocol):
    """A rig that takes a pose's frames ahead of their centroids (no idle waits).

    ``capture()`` returns once the frame(s) measuring the pose have been *taken*
    (stamped after the move settled) and ``resolve(pending)`` waits for their
    centroids, matched by stamp; ``pipeline`` says whether to use them now. The
    procedures then move on to the next pose before the centroid arrives
    (`pipelined`). Rigs without them keep the sequential path.
    """

    pipeline: bool

    def capture(self) -> PendingSample:
        """The settled frames of the current pose, taken but not yet measured."""
        ...

    def resolve(self, pending: PendingSample) -> tuple[CentroidSample, Joints]:
        """The centroid of `pending`'s frames and the joints then."""
        ...


@runtime_checkable
class ApproachingRig(Rig, Protocol):
    """A rig that can approach a target afresh (a new positioning error at each approach)."""

    def approach(self, x: float, y: float, theta: float) -> Joints:
        """Move to (x, y, theta) from one side, even when already there."""
        ...


@runtime_checkable
class BenchClock(Protocol):
    """A rig that keeps its bench time and frames (for a run's `BenchRecord`)."""

    #: settled frames used so far
    frames_used: int
    #: the joint readings when the first move went out (None before it)
    start_joints: Joints | None

    def bench_span_s(self) -> float:
        """Bench seconds from the first move's goal to the last frame used."""
        ...


@dataclass
class Recorder:
    """Records each sample: `sink(sample_dict)` (CSV row and Measurement) and a count."""

    sequence: str
    sink: Callable[[dict[str, Any]], None] = lambda _s: None
    count: int = 0

    def record(
        self,
        pose: int,
        cycle: int,
        joints: Joints,
        centroid: CentroidSample | None = None,
        servo_error: float = math.nan,
    ) -> dict[str, Any]:
        has = centroid is not None and centroid.found
        sample = {
            "sequence": self.sequence,
            "index": self.count,
            "pose": int(pose),
            "cycle": int(cycle),
            "x": joints.x,
            "y": joints.y,
            "theta": joints.theta,
            "has_centroid": has,
            "u": centroid.u if has else math.nan,
            "v": centroid.v if has else math.nan,
            "servo_error": servo_error,
            "stamp": centroid.stamp if centroid is not None else math.nan,
        }
        self.sink(sample)
        self.count += 1
        return sample


Progress = Callable[..., None]


def _no_progress(**_kw: Any) -> None:
    return None


def _check_cancel(rig: Rig) -> None:
    if rig.cancelled():
        raise Cancelled("cancelled")


def pipelined(rig: Rig) -> bool:
    """Whether `rig` captures frames ahead of their centroids now (`PipelinedRig`)."""
    return isinstance(rig, PipelinedRig) and bool(rig.pipeline)


def measure_found(rig: Rig, where: str, attempts: int = 3) -> tuple[CentroidSample, Joints]:
    """A centroid with the sphere found, trying up to `attempts` frames (SphereLost)."""
    centroid, joints = rig.measure()
    for _ in range(attempts - 1):
        if centroid.found:
            break
        centroid, joints = rig.measure()
    if not centroid.found:
        raise SphereLost(
            f"sphere not in the field of view {where} "
            f"(vision: {centroid.reason or 'not found'}; joints x={joints.x * 1e6:.1f} um, "
            f"y={joints.y * 1e6:.1f} um, theta={math.degrees(joints.theta):.2f} deg)"
        )
    return centroid, joints


class UnidirectionalRig:
    """A rig whose every move ends moving in +X and +Y (backlash always on the same side).

    When a target lies below the current X or Y target, the stages first go `margin`
    (m) beyond it on the negative side, then to the target: the encoders (motor side)
    then lag the platform by the same half backlash at every recorded pose, a constant
    offset instead of an error that depends on the last direction of motion.
    """

    def __init__(self, rig: Rig, margin: float = 5e-6, hold: float = 20e-9) -> None:
        self.rig = rig
        self.margin = margin
        self.hold = hold  # [m] a target this close to the last one is the last one
        self.last: tuple[float, float] | None = None
        self.extra_moves = 0

    def move(self, x: float, y: float, theta: float) -> Joints:
        # Re-commanding a joint reading (quantised, a few nm off the last target) must
        # not count as a move backwards: keep the last target.
        if self.last is not None:
            x = self.last[0] if abs(x - self.last[0]) < self.hold else x
            y = self.last[1] if abs(y - self.last[1]) < self.hold else y
        return self._go(x, y, theta, fresh=self.last is None)

    def approach(self, x: float, y: float, theta: float) -> Joints:
        """Move to (x, y) afresh: from `margin` below on both axes, even when already there.

        Every move leaves its own positioning error, which the encoders do not see;
        a fresh approach draws a new one.
        """
        return self._go(x, y, theta, fresh=True)

    def _go(self, x: float, y: float, theta: float, fresh: bool) -> Joints:
        """To (x, y), first `margin` below on each axis that would else end moving down
        (on both axes when `fresh`)."""
        if self.margin > 0:
            low_x = fresh or x < self.last[0]
            low_y = fresh or y < self.last[1]
            if low_x or low_y:
                self.rig.move(x - self.margin * low_x, y - self.margin * low_y, theta)
                self.extra_moves += 1
        joints = self.rig.move(x, y, theta)
        self.last = (x, y)
        return joints

    def measure(self) -> tuple[CentroidSample, Joints]:
        return self.rig.measure()

    @property
    def pipeline(self) -> bool:
        """Pipelining when the wrapped rig offers it."""
        return pipelined(self.rig)

    def capture(self) -> PendingSample:
        return self.rig.capture()

    def resolve(self, pending: PendingSample) -> tuple[CentroidSample, Joints]:
        return self.rig.resolve(pending)

    def cancelled(self) -> bool:
        return self.rig.cancelled()
