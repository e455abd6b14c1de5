"""Pose accuracy AP and repeatability RP of ISO 9283 (paper §IV-B), for planar positions.

For one test point with commanded position x_c and n attained positions x_i:

* barycentre x̄ = (1/n) Σ x_i;
* accuracy AP = |x̄ − x_c|, with signed components APx = x̄ − x_c, APy = ȳ − y_c;
* l_i = |x_i − x̄|, l̄ = (1/n) Σ l_i, S_l = sqrt(Σ (l_i − l̄)² / (n − 1));
* repeatability RP = l̄ + 3 S_l.

Any unit (m in the robot frame, px in the image): results are in the unit of the
inputs. ISO 9283 uses 30 cycles per point; at least 2 are needed for S_l.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = [
    "Iso9283Point",
    "Iso9283Summary",
    "ValidationSummary",
    "iso9283_accuracy",
    "iso9283_point",
    "iso9283_repeatability",
    "iso9283_summary",
    "rp_max_standard_error",
]


@dataclass(frozen=True)
class Iso9283Point:
    """AP and RP at one test point (units of the inputs)."""

    commanded: np.ndarray  # (2,)
    attained: np.ndarray  # (n, 2)
    barycentre: np.ndarray  # (2,)
    ap: float
    ap_x: float
    ap_y: float
    rp: float
    l_mean: float
    s_l: float

    @property
    def cycles(self) -> int:
        """Number of attained positions n."""
        return int(self.attained.shape[0])


@dataclass(frozen=True)
class Iso9283Summary:
    """AP and RP over all test points: per point, largest and mean."""

    points: tuple[Iso9283Point, ...]
    ap_max: float
    rp_max: float
    ap_mean: float
    rp_mean: float


def _attained(attained: np.ndarray) -> np.ndarray:
    a = np.asarray(attained, dtype=float)
    if a.ndim != 2 or a.shape[1] != 2:
        raise ValueError(f"attained positions must have shape (n, 2), got {a.shape}")
    if a.shape[0] < 2:
        raise ValueError(f"ISO 9283 repeatability needs at least 2 cycles, got {a.shape[0]}")
    if not np.all(np.isfinite(a)):
        raise ValueError("attained positions contain non-finite values")
    return a


def iso9283_accuracy(
    commanded: Sequence[float] | np.ndarray, attained: np.ndarray
) -> tuple[float, float, float]:
    """(AP, APx, APy): distance and signed components from commanded to the barycentre."""
    c = np.asarray(commanded, dtype=float)
    if c.shape != (2,) or not np.all(np.isfinite(c)):
        raise ValueError(f"commanded position must be 2 finite numbers, got {commanded!r}")
    a = np.asarray(attained, dtype=float)
    if a.ndim != 2 or a.shape[1] != 2 or a.shape[0] < 1 or not np.all(np.isfinite(a)):
        raise ValueError(f"attained positions must be finite with shape (n, 2), got {a.shape}")
    d = a.mean(axis=0) - c
    return float(math.hypot(d[0], d[1])), float(d[0]), float(d[1])


def iso9283_repeatability(attained: np.ndarray) -> float:
    """RP = l̄ + 3 S_l of the attained positions about their barycentre."""
    return iso9283_point(np.asarray(attained, dtype=float).mean(axis=0), attained).rp


def iso9283_point(commanded: Sequence[float] | np.ndarray, attained: np.ndarray) -> Iso9283Point:
    """AP and RP at one test point from its commanded and attained positions."""
    a = _attained(attained)
    ap, ap_x, ap_y = iso9283_accuracy(commanded, a)
    bary = a.mean(axis=0)
    d = a - bary
    dist = np.sqrt((d * d).sum(axis=1))
    l_mean = float(dist.mean())
    s_l = float(np.sqrt(((dist - l_mean) ** 2).sum() / (dist.size - 1)))
    return Iso9283Point(
        commanded=np.asarray(commanded, dtype=float).copy(),
        attained=a.copy(),
        barycentre=bary,
        ap=ap,
        ap_x=ap_x,
        ap_y=ap_y,
        rp=l_mean + 3.0 * s_l,
        l_mean=l_mean,
        s_l=s_l,
    )


def iso9283_summary(
    commanded: np.ndarray | Sequence[Sequence[float]],
    attained: Sequence[np.ndarray] | np.ndarray,
) -> Iso9283Summary:
    """AP and RP at k test points: commanded (k, 2), attained k arrays (n_j, 2) or one (k, n, 2)."""
    c = np.asarray(commanded, dtype=float)
    if c.ndim != 2 or c.shape[1] != 2:
        raise ValueError(f"commanded positions must have shape (k, 2), got {c.shape}")
    if len(attained) != c.shape[0]:
        raise ValueError(f"{c.shape[0]} commanded points but {len(attained)} sets of attained ones")
    if c.shape[0] == 0:
        raise ValueError("no test points")
    points = tuple(iso9283_point(ci, ai) for ci, ai in zip(c, attained, strict=True))
    ap = np.array([p.ap for p in points])
    rp = np.array([p.rp for p in points])
    return Iso9283Summary(
        points=points,
        ap_max=float(ap.max()),
        rp_max=float(rp.max()),
        ap_mean=float(ap.mean()),
        rp_mean=float(rp.mean()),
    )


def rp_max_standard_error(
    attained: Sequence[np.ndarray] | np.ndarray, resamples: int = 1000, seed: int = 0
) -> float:
    """Standard error of the largest RP over the test points, by bootstrap over the cycles.

    RP is itself an estimate (30 cycles: about 7 % for the largest of five points), so
    two validations of the same stage differ by about 10 % by chance; this says how much
    a difference between two models' RP must exceed to mean anything. Each point's
    cycles are resampled with replacement `resamples` times (units of the inputs).
    """
    if resamples < 2:
        raise ValueError(f"resamples must be >= 2, got {resamples}")
    sets = [_attained(a) for a in attained]
    if not sets:
        raise ValueError("no test points")
    rng = np.random.default_rng(seed)
    out = np.empty(resamples)
    for r in range(resamples):
        out[r] = max(
            iso9283_repeatability(a[rng.integers(0, a.shape[0], a.shape[0])]) for a in sets
        )
    return float(out.std(ddof=1))


@dataclass(frozen=True)
class ValidationSummary:
    """ISO 9283 result of one model (paper IV-B): `iso9283.iso9283_summary` in the plan's frame.

    frame "robot": positions in m; "image": in px, converted to m with `scale`.
    """

    model: str  # "self" or "classical"
    frame: str  # "robot" or "image"
    iso: Iso9283Summary
    scale: float  # [m/px]
    dataset_path: str = ""
    #: predicted radial σ of the tool tip per test point [m] (``uncertainty.predict_tool_tip``)
    predicted_sigma_m: tuple[float, ...] = ()
    #: how the model was compensated ("" = the plain model), e.g. the extended terms used
    compensated: str = ""
    #: [px] σ of one centroid measurement per image axis (measured at rest or assumed; NaN
    #: unknown): the measured errors have it beyond the predicted σ of the tool tip
    centroid_sigma_px: float = math.nan

    def to_m(self, value: float) -> float:
        """A length in the frame's unit, in metres."""
        return float(value) if self.frame == "robot" else float(value) * self.scale

    @property
    def ap_max_m(self) -> float:
        return self.to_m(self.iso.ap_max)

    @property
    def rp_max_m(self) -> float:
        return self.to_m(self.iso.rp_max)
