"""Bench-time model of a calibration sequence: settled moves and camera frames (what an
optimal design minimises).

Each measurement is its own settled move (the axes move together at their
velocities, then settle), with ``procedures.UnidirectionalRig``'s pre-move when an
axis would end moving down, and a number of camera frames. Defaults are the
simulator's and the driver's (``sim.yaml``, ``driver.yaml``, ``sim_camera.yaml``);
``xyt_driver.sim_model.SimulatedStage`` spends the same seconds. SI units, no ROS.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

__all__ = ["BenchTiming", "LatencyLog", "MOVE_OVERHEAD_S"]

#: [s] per-move latency beyond this model on the simulated graph (calibration_node's
#: ``move_overhead`` default): measured none, the model's full frame period per
#: measurement already over-covers the round trips and the wait for a frame by 42 ms
#: a move (benchmarks/pose_latency.py; docs/development.md, "Where a pose's time goes")
MOVE_OVERHEAD_S = 0.0


@dataclass(frozen=True)
class BenchTiming:
    """Bench-time model of a sequence of settled measurements (SI units).

    velocity_m_s / velocity_rad_s: closed-loop axis velocities (driver.yaml, sim.yaml);
    settle_s: settling after each move (sim.yaml); frame_period_s: 1 / 7.5 Hz
    (sim_camera.yaml), the cost of one settled frame; move_overhead_s: per commanded
    move, the latency BenchTiming does not otherwise see (goal and result round trip,
    waiting for the next frame after settling; calibration_node's ``move_overhead``,
    `MOVE_OVERHEAD_S` measured; 0 = the issue's floor accounting);
    approach_margin_m: UnidirectionalRig's pre-move below a target that an axis
    would reach moving down (calibration_node's approach_margin; 0 = off).
    """

    velocity_m_s: float = 1.0e-3
    velocity_rad_s: float = math.radians(45.0)
    settle_s: float = 0.05
    frame_period_s: float = 1.0 / 7.5
    move_overhead_s: float = 0.0
    approach_margin_m: float = 5e-6
    hold_m: float = 20e-9  # UnidirectionalRig: a target this close to the last is the last

    def __post_init__(self) -> None:
        for name in ("velocity_m_s", "velocity_rad_s", "frame_period_s"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise ValueError(f"BenchTiming.{name} must be > 0, got {getattr(self, name)}")
        for name in ("settle_s", "move_overhead_s", "approach_margin_m", "hold_m"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise ValueError(f"BenchTiming.{name} must be >= 0, got {getattr(self, name)}")

    def move_s(self, a: Sequence[float], b: Sequence[float]) -> float:
        """One settled move from joints a to b (x, y, theta): slowest axis + settle + overhead."""
        linear = max(abs(b[0] - a[0]), abs(b[1] - a[1])) / self.velocity_m_s
        rotary = abs(b[2] - a[2]) / self.velocity_rad_s
        return max(linear, rotary) + self.settle_s + self.move_overhead_s

    def sequence_s(
        self,
        x: np.ndarray,
        y: np.ndarray,
        theta: np.ndarray,
        frames: float = 1.0,
        start: Sequence[float] | None = None,
    ) -> float:
        """Bench seconds to measure the poses in order, `frames` settled frames each.

        From `start` (default: the first pose's joints, reached afresh); a pose whose
        X or Y target is below the last one (or equal to it: a repeated pose is
        approached afresh) first goes `approach_margin_m` below on that axis.
        """
        x, y, theta = (np.asarray(a, dtype=float) for a in (x, y, theta))
        if x.size == 0:
            return 0.0
        last = np.array(start if start is not None else (x[0], y[0], theta[0]), dtype=float)
        fresh = start is None
        total = 0.0
        m = self.approach_margin_m
        for q in np.stack([x, y, theta], axis=-1):
            same = abs(q[0] - last[0]) < self.hold_m and abs(q[1] - last[1]) < self.hold_m
            low_x = fresh or same or q[0] < last[0] - self.hold_m
            low_y = fresh or same or q[1] < last[1] - self.hold_m
            if m > 0 and (low_x or low_y):
                pre = np.array([q[0] - m * low_x, q[1] - m * low_y, q[2]])
                total += self.move_s(last, pre)
                last = pre
            total += self.move_s(last, q) + frames * self.frame_period_s
            last = q
            fresh = False
        return total


@dataclass
class LatencyLog:
    """Where a sequence's seconds go, per named span [s] (RosRig fills it).

    `add(name, seconds)` keeps a finite span; `summary()` gives name -> (mean, max, count).
    """

    spans: dict[str, list[float]] = field(default_factory=dict)

    def add(self, name: str, seconds: float) -> None:
        """Record one span [s] (non-finite ones are ignored)."""
        if math.isfinite(seconds):
            self.spans.setdefault(name, []).append(float(seconds))

    def summary(self) -> dict[str, tuple[float, float, int]]:
        """name -> (mean [s], max [s], count), in the order the names first came."""
        return {n: (float(np.mean(v)), float(np.max(v)), len(v)) for n, v in self.spans.items()}

    def text(self) -> str:
        """One line: each span's mean and max in ms."""
        return "; ".join(
            f"{n} {m * 1e3:.0f} ms (max {x * 1e3:.0f}, n={c})"
            for n, (m, x, c) in self.summary().items()
        )
