"""The residual look-up table of the extended error model (no ROS import).

What the parametric terms leave, on a grid in joint or image space, interpolated;
kept only when it lowers the cross-validated residual.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.interpolate import RegularGridInterpolator

from xyt_core.identification.extended_basis import ExtendedModelError, _num, _opt

__all__ = [
    "ResidualLUT",
]


# --- residual look-up table -------------------------------------------------------------


@dataclass(frozen=True)
class ResidualLUT:
    """Mean residual (measured − model) [px] on a regular grid, bilinearly interpolated.

    space: "image" (axes u, v [px] of the model's image point) or "joint" (X, Y [m]);
    edges: the grid's node coordinates per axis; values: (n0, n1, 2). Outside the grid
    the nearest node's value is used.
    """

    space: str
    axis0: tuple[float, ...]
    axis1: tuple[float, ...]
    values: tuple[tuple[tuple[float, float], ...], ...]
    cv_rms_px: float = math.nan
    cv_rms_without_px: float = math.nan

    def __call__(self, a0: np.ndarray, a1: np.ndarray) -> np.ndarray:
        g0, g1 = np.asarray(self.axis0), np.asarray(self.axis1)
        vals = np.asarray(self.values, float)
        pts = np.stack(
            [np.clip(np.asarray(a0, float), g0[0], g0[-1]), np.clip(a1, g1[0], g1[-1])], -1
        )
        return np.stack(
            [RegularGridInterpolator((g0, g1), vals[..., i])(pts) for i in range(2)], -1
        )

    @staticmethod
    def build(
        space: str, a0: np.ndarray, a1: np.ndarray, residuals: np.ndarray, nodes: int = 6
    ) -> ResidualLUT:
        """Bin residuals (N, 2) on a nodes × nodes grid over the data; empty nodes: 0."""
        a0, a1 = np.asarray(a0, float), np.asarray(a1, float)
        g0 = np.linspace(a0.min(), a0.max() + 1e-12, nodes)
        g1 = np.linspace(a1.min(), a1.max() + 1e-12, nodes)
        i0 = np.clip(np.rint((a0 - g0[0]) / (g0[1] - g0[0])).astype(int), 0, nodes - 1)
        i1 = np.clip(np.rint((a1 - g1[0]) / (g1[1] - g1[0])).astype(int), 0, nodes - 1)
        total = np.zeros((nodes, nodes, 2))
        count = np.zeros((nodes, nodes))
        np.add.at(total, (i0, i1), residuals)
        np.add.at(count, (i0, i1), 1.0)
        mean = total / np.maximum(count, 1.0)[..., None]
        return ResidualLUT(
            space,
            tuple(map(float, g0)),
            tuple(map(float, g1)),
            tuple(tuple(tuple(map(float, c)) for c in row) for row in mean),
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "space": self.space,
            "axis0": list(self.axis0),
            "axis1": list(self.axis1),
            "values_px": [[list(c) for c in row] for row in self.values],
            "cv_rms_px": _num(self.cv_rms_px),
            "cv_rms_without_px": _num(self.cv_rms_without_px),
        }

    @staticmethod
    def from_dict(doc: Any) -> ResidualLUT:
        if not isinstance(doc, Mapping) or doc.get("space") not in ("image", "joint"):
            raise ExtendedModelError("lut: a mapping with space 'image' or 'joint' is needed")
        try:
            a0 = tuple(float(v) for v in doc["axis0"])
            a1 = tuple(float(v) for v in doc["axis1"])
            vals = np.asarray(doc["values_px"], float)
        except (KeyError, TypeError, ValueError):
            raise ExtendedModelError("lut: axis0, axis1 and values_px must be numbers") from None
        if (
            vals.shape != (len(a0), len(a1), 2)
            or len(a0) < 2
            or len(a1) < 2
            or not np.all(np.isfinite(vals))
            or not (np.all(np.diff(a0) > 0) and np.all(np.diff(a1) > 0))
        ):
            raise ExtendedModelError(
                "lut: values_px must be finite, axis0 x axis1 x 2, axes rising"
            )
        return ResidualLUT(
            str(doc["space"]),
            a0,
            a1,
            tuple(tuple(tuple(map(float, c)) for c in row) for row in vals),
            _opt(doc.get("cv_rms_px")),
            _opt(doc.get("cv_rms_without_px")),
        )
