"""An experiment design and why none was found (no ROS import).

`Design` holds the chosen poses with their predicted σ and bench time;
`DesignError` says that no reachable design meets the requested σ, with the best
achievable.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from xyt_core.model.parameters import PARAMETER_UNITS
from xyt_core.protocol.sequences import JointPose

__all__ = [
    "Design",
    "DesignError",
    "sigma_ratio",
]
#: a σ within this factor of its target meets it (rounding)
_MET = 1.0 + 1e-9


class DesignError(ValueError):
    """No reachable design meets the requested σ; `best_sigma` is the best achievable.

    `floor`: when the bench budget alone excludes the target, ``sigma_floor`` of the
    frames the budget holds (empty otherwise).
    """

    def __init__(
        self,
        message: str,
        best_sigma: Mapping[str, float],
        points: int,
        floor: Mapping[str, float] | None = None,
    ) -> None:
        super().__init__(message)
        self.best_sigma = dict(best_sigma)
        self.points = points
        self.floor = dict(floor or {})


# --- the design ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class Design:
    """Poses to measure, in visiting order, with their predicted covariance and bench time.

    x, y, theta: joint targets [m, rad]; u, v: the tool tip's planned image position
    [px] (self: the fixed point); covariance: predicted (names order), SI and px;
    bench_s: BenchTiming's seconds; frames: settled frames per measurement.
    """

    method: str
    label: str
    x: np.ndarray
    y: np.ndarray
    theta: np.ndarray
    u: np.ndarray
    v: np.ndarray
    names: tuple[str, ...]
    covariance: np.ndarray
    frames: int
    bench_s: float
    target_px: tuple[float, float] | None = None
    criterion: str = ""
    notes: tuple[str, ...] = field(default_factory=tuple)

    def __len__(self) -> int:
        return int(self.theta.size)

    @property
    def sigma(self) -> dict[str, float]:
        """Predicted standard deviation per parameter (rad, m, px)."""
        std = np.sqrt(np.clip(np.diag(self.covariance), 0.0, None))
        return {n: float(s) for n, s in zip(self.names, std, strict=True)}

    def poses(self) -> list[JointPose]:
        """The design as JointPose targets (pose: index of its Θ level; cycle: its place)."""
        levels = {t: k for k, t in enumerate(dict.fromkeys(np.round(self.theta, 12).tolist()))}
        out, along = [], {}
        for x, y, t in zip(self.x, self.y, self.theta, strict=True):
            k = levels[round(float(t), 12)]
            out.append(JointPose(float(x), float(y), float(t), k, along.get(k, 0)))
            along[k] = along.get(k, 0) + 1
        return out

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (without the pose list)."""
        return {
            "method": self.method,
            "label": self.label,
            "points": len(self),
            "frames_per_measurement": self.frames,
            "theta_levels": len(set(np.round(self.theta, 12).tolist())),
            "predicted_sigma": self.sigma,
            "units": {n: PARAMETER_UNITS[n] for n in self.names},
            "bench_s": self.bench_s,
            "criterion": self.criterion,
        }


def sigma_ratio(design: Design, reference: Design) -> dict[str, float]:
    """σ of `design` over σ of `reference` (e.g. the paper preset) per parameter; ≤ 1 is better."""
    if design.names != reference.names:
        raise ValueError(f"cannot compare {design.method} with {reference.method} designs")
    ref = reference.sigma
    return {n: s / ref[n] if ref[n] > 0 else math.inf for n, s in design.sigma.items()}


def _describe(name: str, value: float) -> str:
    if not math.isfinite(value):
        return "undetermined"
    if name in ("gamma", "tau", "zeta"):
        return f"{value:.3g} rad ({math.degrees(value) * 3600:.3g} arcsec)"
    if name == "length":
        return f"{value:.3g} m ({value * 1e9:.3g} nm)"
    return f"{value:.3g} px"


def _sigma_dict(names: tuple[str, ...], cov: np.ndarray) -> dict[str, float]:
    std = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    return {n: float(s) for n, s in zip(names, std, strict=True)}
