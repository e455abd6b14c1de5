"""The candidate poses an optimal design chooses from (no ROS import).

Self-calibration: Θ on a fine grid with the tool tip at the servo's target;
classical: image points on a grid times Θ levels, every pose reachable within the
joint limits and keeping the sphere inside the image (``FIELD_MARGIN_PX``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from xyt_core.design.result import DesignError
from xyt_core.model.kinematics import (
    CameraParameters,
    JointLimits,
    KinematicParameters,
    joints_for_image_point,
)
from xyt_core.model.paper import (
    IMAGE_CENTRE_PX,
    IMAGE_HEIGHT_PX,
    IMAGE_WIDTH_PX,
    SPHERE_DIAMETER_M,
)

__all__ = [
    "classical_candidates",
    "self_calibration_candidates",
]

#: Margin [px] kept between the sphere's edge and the image border (prior model error).
FIELD_MARGIN_PX = 10.0
_TWO_PI = 2.0 * math.pi


# --- candidates ---------------------------------------------------------------------------------


def _field_box(camera: CameraParameters, margin_px: float) -> tuple[float, float, float, float]:
    radius = SPHERE_DIAMETER_M / 2.0 / float(camera.scale)
    edge = radius + margin_px
    lo_u, hi_u = edge, IMAGE_WIDTH_PX - 1 - edge
    lo_v, hi_v = edge, IMAGE_HEIGHT_PX - 1 - edge
    if not (lo_u < hi_u and lo_v < hi_v):
        raise DesignError(
            f"the sphere ({2 * radius:.0f} px across at lambda = {float(camera.scale) * 1e6:.4f}"
            f" um/px) plus {margin_px} px margins does not fit the "
            f"{IMAGE_WIDTH_PX} x {IMAGE_HEIGHT_PX} px field",
            {},
            0,
        )
    return lo_u, hi_u, lo_v, hi_v


def self_calibration_candidates(
    prior: KinematicParameters,
    camera: CameraParameters,
    *,
    target_px: tuple[float, float] = IMAGE_CENTRE_PX,
    limits: JointLimits | None = None,
    step: float = math.radians(1.0),
    start: float = 0.0,
    margin_px: float = FIELD_MARGIN_PX,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Reachable self-calibration poses (x, y, Θ) [m, rad]: Θ on a grid over one turn.

    Θ = start + k·step in [start, start + 2π), the joints from the prior's inverse
    kinematics for the fixed image point; poses outside `limits` are dropped.
    DesignError if the target is outside the field or no pose is reachable.
    """
    if not (math.isfinite(step) and 0 < step <= math.pi):
        raise ValueError(f"step must be in (0, pi] rad, got {step}")
    lo_u, hi_u, lo_v, hi_v = _field_box(camera, margin_px)
    if not (lo_u <= target_px[0] <= hi_u and lo_v <= target_px[1] <= hi_v):
        raise DesignError(
            f"self-calibration target ({target_px[0]:.1f}, {target_px[1]:.1f}) px puts the "
            f"sphere outside the field: u must be in [{lo_u:.0f}, {hi_u:.0f}], v in "
            f"[{lo_v:.0f}, {hi_v:.0f}] px",
            {},
            0,
        )
    theta = start + step * np.arange(int(math.floor(_TWO_PI / step + 1e-9)))
    x, y = joints_for_image_point(np.asarray(target_px, float), theta, prior, camera)
    x, y = np.asarray(x), np.asarray(y)
    if limits is not None:
        ok = np.asarray(limits.contains(x, y, theta))
        x, y, theta = x[ok], y[ok], theta[ok]
    if theta.size == 0:
        raise DesignError("no self-calibration pose is reachable within the joint limits", {}, 0)
    return x, y, theta


def classical_candidates(
    prior: KinematicParameters,
    camera: CameraParameters,
    *,
    theta_levels: Sequence[float] | int = 3,
    limits: JointLimits | None = None,
    grid: tuple[int, int] = (33, 25),
    margin_px: float = FIELD_MARGIN_PX,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Reachable classical measurements (x, y, Θ): a grid of tool tip image points × Θ levels.

    The image points (grid[0] × grid[1], evenly over the field shrunk by the sphere's
    radius and `margin_px`) are turned into joints by the prior's inverse kinematics
    for each Θ level (an int K: K levels evenly over one turn); outside `limits`
    dropped.
    """
    if isinstance(theta_levels, (int, np.integer)):
        if theta_levels < 1:
            raise ValueError(f"theta_levels must be >= 1, got {theta_levels}")
        levels = _TWO_PI * np.arange(int(theta_levels)) / int(theta_levels)
    else:
        levels = np.asarray(theta_levels, dtype=float)
    if grid[0] < 2 or grid[1] < 2:
        raise ValueError(f"grid must be at least 2 x 2, got {grid}")
    lo_u, hi_u, lo_v, hi_v = _field_box(camera, margin_px)
    uu, vv = np.meshgrid(np.linspace(lo_u, hi_u, grid[0]), np.linspace(lo_v, hi_v, grid[1]))
    w = np.stack([uu.ravel(), vv.ravel()], axis=-1)
    xs, ys, ts = [], [], []
    for level in levels:
        x, y = joints_for_image_point(w, float(level), prior, camera)
        xs.append(x)
        ys.append(y)
        ts.append(np.full(w.shape[0], float(level)))
    x, y, theta = np.concatenate(xs), np.concatenate(ys), np.concatenate(ts)
    if limits is not None:
        ok = np.asarray(limits.contains(x, y, theta))
        x, y, theta = x[ok], y[ok], theta[ok]
    if theta.size == 0:
        raise DesignError("no classical measurement point is reachable within the limits", {}, 0)
    return x, y, theta
