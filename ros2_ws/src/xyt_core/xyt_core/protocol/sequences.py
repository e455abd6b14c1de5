"""The planned data-collection paths, as data (no motion code, no ROS).

- `ScalePath`: the rectangle tracked five times for the scale factor (eq. 7);
- `self_calibration_poses`: the Theta list of the self-calibration (II-B);
- `classical_poses`: the five-square trajectory of the classical calibration (II-C);
- `ValidationPlan`: the ISO 9283 test (IV-B): five points of Table IV, 30 cycles,
  each point approached from the same direction;
- `RobotFrameProbe` / `locate_robot_frame`: where the self-calibrated model's
  robot frame is in the image, from the 0 deg / 180 deg rotation centre (IV-B-1).

Joint values are SI (m, rad); image coordinates are pixels.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np

from xyt_core.model.kinematics import ScaleFactor, image_rotation, scale_factor_per_axis
from xyt_core.model.paper import (
    CLASSICAL_CENTRE_M,
    CLASSICAL_MEASUREMENTS,
    CLASSICAL_SIDE_M,
    CLASSICAL_SQUARES,
    PAPER_CLASSICAL_POINTS_PX,
    PAPER_SELF_POINTS_M,
    SELF_CALIBRATION_POSES,
    SELF_CALIBRATION_STEP_RAD,
)
from xyt_core.protocol.synthetic import classical_trajectory, self_calibration_thetas

__all__ = [
    "JointPose",
    "RobotFrameLocation",
    "RobotFrameProbe",
    "ScalePath",
    "ValidationMove",
    "ValidationPlan",
    "locate_robot_frame",
    "origin_with_displacement",
    "probe_tool_vector",
    "classical_poses",
    "scale_from_path",
    "scale_increments",
    "self_calibration_poses",
]


@dataclass(frozen=True)
class JointPose:
    """One planned joint pose (m, m, rad) with its place in the sequence."""

    x: float
    y: float
    theta: float
    pose: int = 0  # pose / corner / test-point number
    cycle: int = 0  # repetition number


# -- scale factor (eq. 7) -----------------------------------------------------------------


@dataclass(frozen=True)
class ScalePath:
    """Rectangle of `width` x `height` (m) from corner (x0, y0), tracked `repetitions` times.

    Each cycle visits the four corners (x0,y0) -> (x0+w,y0) -> (x0+w,y0+h) -> (x0,y0+h);
    the path closes on the first corner of the next cycle, and the last cycle ends
    with an extra visit of (x0, y0) so every side is tracked `repetitions` times.
    """

    x0: float
    y0: float
    width: float = 300e-6
    height: float = 200e-6
    repetitions: int = 5
    theta: float = 0.0

    def __post_init__(self) -> None:
        if self.repetitions < 1:
            raise ValueError(f"repetitions must be >= 1, got {self.repetitions}")
        if self.width == 0 or self.height == 0:
            raise ValueError(f"rectangle sides must be non-zero, got {self.width} x {self.height}")

    @classmethod
    def centred(
        cls,
        x_centre: float,
        y_centre: float,
        width: float = 300e-6,
        height: float = 200e-6,
        repetitions: int = 5,
        theta: float = 0.0,
    ) -> ScalePath:
        """A rectangle centred on the joints (x_centre, y_centre)."""
        return cls(x_centre - width / 2, y_centre - height / 2, width, height, repetitions, theta)

    def corners(self) -> tuple[tuple[float, float], ...]:
        x0, y0, w, h = self.x0, self.y0, self.width, self.height
        return ((x0, y0), (x0 + w, y0), (x0 + w, y0 + h), (x0, y0 + h))

    def poses(self) -> list[JointPose]:
        """Every pose to visit, in order (4 x repetitions + 1)."""
        out = []
        corners = self.corners()
        for cycle in range(self.repetitions):
            for i, (x, y) in enumerate(corners):
                out.append(JointPose(x, y, self.theta, pose=i, cycle=cycle))
        x, y = corners[0]
        out.append(JointPose(x, y, self.theta, pose=0, cycle=self.repetitions))
        return out

    def __len__(self) -> int:
        return 4 * self.repetitions + 1


def scale_increments(
    joints: Sequence[Sequence[float]] | np.ndarray, pixels: Sequence[Sequence[float]] | np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Increments (dq [m], dw [px], both (n, 2)) between consecutive corners of a scale path.

    They are the input of eq. 7 (`kinematics.scale_factor_per_axis`).
    """
    q = np.asarray(joints, dtype=float)
    w = np.asarray(pixels, dtype=float)
    if q.ndim != 2 or w.ndim != 2 or q.shape[1] < 2 or w.shape[1] < 2 or len(q) != len(w):
        raise ValueError(f"need matching (n, 2) joint and pixel samples, got {q.shape}, {w.shape}")
    if len(q) < 2:
        raise ValueError(f"need at least 2 corners for an increment, got {len(q)}")
    return np.diff(q[:, :2], axis=0), np.diff(w[:, :2], axis=0)


def scale_from_path(
    joints: Sequence[Sequence[float]] | np.ndarray, pixels: Sequence[Sequence[float]] | np.ndarray
) -> ScaleFactor:
    """lambda (eq. 7), overall and per axis, from the corners measured along a scale path."""
    return scale_factor_per_axis(*scale_increments(joints, pixels))


# -- self-calibration (II-B) and classical calibration (II-C) ------------------------------


def self_calibration_poses(
    poses: int = SELF_CALIBRATION_POSES,
    step: float = SELF_CALIBRATION_STEP_RAD,
    start: float = 0.0,
) -> np.ndarray:
    """Theta_n of the self-calibration [rad]: start + n * step (default 72 x 5 deg)."""
    return self_calibration_thetas(poses, step, start)


def classical_poses(
    measurements: int = CLASSICAL_MEASUREMENTS,
    squares: int = CLASSICAL_SQUARES,
    side: float = CLASSICAL_SIDE_M,
    centre: tuple[float, float] = CLASSICAL_CENTRE_M,
    monotone: bool = True,
) -> list[JointPose]:
    """The classical calibration trajectory: five concentric squares, Theta varied per square.

    `pose` is the square number; `cycle` the measurement's place along its square.
    With `monotone` (default) each square's points are visited side by side in the
    +X / +Y direction (bottom and top left to right, right and left bottom to top):
    the same measurements as `synthetic.classical_trajectory`, in an order where
    every move but two per square ends moving +X / +Y, so a unidirectional approach
    (backlash on one side) costs no extra move.
    """
    x, y, theta = classical_trajectory(measurements, squares, side, centre)
    groups: list[list[int]] = [[0]] if len(x) else []
    for n in range(1, len(x)):
        if theta[n] != theta[n - 1]:
            groups.append([])
        groups[-1].append(n)
    out: list[JointPose] = []
    for square, members in enumerate(groups):
        order = _monotone_tour(x[members], y[members]) if monotone else range(len(members))
        for along, k in enumerate(order):
            n = members[k]
            out.append(JointPose(float(x[n]), float(y[n]), float(theta[n]), square, along))
    return out


def _monotone_tour(x: np.ndarray, y: np.ndarray) -> list[int]:
    """Indices of a square's perimeter points: bottom, right, top, left; each +X or +Y."""
    tol = 1e-9 * max(float(np.ptp(x)), float(np.ptp(y)), 1e-12)
    x_max, y_min, y_max = x.max(), y.min(), y.max()
    sides: list[list[int]] = [[], [], [], []]
    for i in range(len(x)):
        if abs(y[i] - y_min) <= tol:
            sides[0].append(i)
        elif abs(x[i] - x_max) <= tol:
            sides[1].append(i)
        elif abs(y[i] - y_max) <= tol:
            sides[2].append(i)
        else:
            sides[3].append(i)
    keys = (x, y, x, y)
    return [i for s, key in zip(sides, keys, strict=True) for i in sorted(s, key=lambda i: key[i])]


# -- ISO 9283 validation ------------------------------------------------------------------


@dataclass(frozen=True)
class ValidationMove:
    """One move of the validation: to the approach pose, or to the test point (measure)."""

    cycle: int
    point: int
    approach: bool  # True: the approach pose before the point; False: the point itself


@dataclass(frozen=True)
class ValidationPlan:
    """ISO 9283 pose test: `points` (frame units) visited `cycles` times, P1..Pn each cycle.

    Before each point the stages go to an approach pose offset by the fixed joint
    vector `approach_offset` (m) from the point's joints, so every point is
    approached from the same direction (backlash and hysteresis act the same way
    each time). `frame` is "robot" (points in m) or "image" (points in px).
    """

    frame: str
    points: tuple[tuple[float, float], ...]
    cycles: int = 30
    theta: float = 0.0
    approach_offset: tuple[float, float] = (-30e-6, -30e-6)

    def __post_init__(self) -> None:
        if self.frame not in ("robot", "image"):
            raise ValueError(f"frame must be 'robot' or 'image', got {self.frame!r}")
        if not self.points:
            raise ValueError("a validation plan needs at least one test point")
        if self.cycles < 1:
            raise ValueError(f"cycles must be >= 1, got {self.cycles}")
        if any(len(p) != 2 or not all(math.isfinite(c) for c in p) for p in self.points):
            raise ValueError(f"test points must be finite (a, b) pairs, got {self.points}")

    @classmethod
    def paper(cls, model: str, cycles: int = 30, theta: float = 0.0) -> ValidationPlan:
        """Table IV: robot frame (m) for the self model, image frame (px) for the classical."""
        if model == "self":
            return cls("robot", PAPER_SELF_POINTS_M, cycles, theta)
        if model == "classical":
            return cls("image", PAPER_CLASSICAL_POINTS_PX, cycles, theta)
        raise ValueError(f"model must be 'self' or 'classical', got {model!r}")

    def approach_joints(self, x: float, y: float) -> tuple[float, float]:
        """The approach pose for a point whose joints are (x, y)."""
        return x + self.approach_offset[0], y + self.approach_offset[1]

    def moves(self) -> Iterator[ValidationMove]:
        """Every move in order: approach P1, P1, approach P2, P2, ... for each cycle."""
        for cycle in range(self.cycles):
            for point in range(len(self.points)):
                yield ValidationMove(cycle, point, True)
                yield ValidationMove(cycle, point, False)

    @property
    def measurements(self) -> int:
        return self.cycles * len(self.points)


# -- robot frame in the image for the self-calibrated model (IV-B-1) -----------------------


@dataclass(frozen=True)
class RobotFrameProbe:
    """Poses that locate the robot frame in the image (paper IV-B-1).

    The tool tip is imaged at Theta = 0 and Theta = pi with the same X, Y joints:
    their mean is the rotation centre (the tool tip turns about it on a circle of
    radius L, so opposite poses are symmetric about it). A third image after a
    move of `dx` along X gives the direction of the robot x axis ("the positive
    motion orientation of the lower X stage").
    """

    x: float
    y: float
    dx: float = 200e-6
    theta0: float = 0.0

    def poses(self) -> list[JointPose]:
        return [
            JointPose(self.x, self.y, self.theta0, pose=0),
            JointPose(self.x, self.y, self.theta0 + math.pi, pose=1),
            JointPose(self.x + self.dx, self.y, self.theta0 + math.pi, pose=2),
            JointPose(self.x + self.dx, self.y, self.theta0, pose=3),
        ]


@dataclass(frozen=True)
class RobotFrameLocation:
    """The robot frame in the image: eq. 8 parameters for the self-calibrated model."""

    zeta: float  # [rad]
    u0: float  # [px] image of the robot frame origin (rotation centre at X = Y = 0)
    v0: float  # [px]
    centre_u: float  # [px] rotation centre measured at the probe joints
    centre_v: float  # [px]
    scale: float  # [m/px] lambda used (given, or from the X move when not given)
    pixels: tuple[tuple[float, float], ...] = ()  # [px] the probe poses' images, in order


def locate_robot_frame(
    probe: RobotFrameProbe,
    pixels: Sequence[Sequence[float]] | np.ndarray,
    gamma: float,
    scale: float | None = None,
    zeta: float | None = None,
) -> RobotFrameLocation:
    """zeta, u0, v0 of eq. 8 from the images of `probe.poses()` (px, one row per pose).

    The rotation centre at the probe joints is the mean of the 0 / pi images of each
    X position; the X move between the two centres gives the image direction of the
    robot x axis, so zeta = atan2(-dv, -du) (R's first column is (-cos, -sin)), and
    its length gives lambda when `scale` is None. A `zeta` measured along a longer X
    path (the scale rectangle) may be given instead. The robot frame origin is where
    the rotation centre is at X = Y = 0: w0 = w_c - (1/lambda) R (X + Y sin(gamma),
    Y cos(gamma)).
    """
    w = np.asarray(pixels, dtype=float)
    if w.shape != (4, 2) or not np.all(np.isfinite(w)):
        raise ValueError(f"need 4 finite (u, v) images of the probe poses, got {w.shape}")
    centre_a = (w[0] + w[1]) / 2
    centre_b = (w[2] + w[3]) / 2
    d = centre_b - centre_a
    if np.linalg.norm(d) < 1e-9:
        raise ValueError("the X move did not move the rotation centre in the image")
    if zeta is None:
        zeta = math.atan2(-d[1], -d[0]) if probe.dx > 0 else math.atan2(d[1], d[0])
    lam = scale if scale is not None else abs(probe.dx) / float(np.linalg.norm(d))
    rotation = image_rotation(zeta)
    p_centre = np.array([probe.x + probe.y * math.sin(gamma), probe.y * math.cos(gamma)])
    w0 = centre_a - rotation @ p_centre / lam
    return RobotFrameLocation(
        zeta, float(w0[0]), float(w0[1]), float(centre_a[0]), float(centre_a[1]), lam,
        tuple((float(a), float(b)) for a, b in w),
    )  # fmt: skip


def origin_with_displacement(
    location: RobotFrameLocation, displacement: np.ndarray
) -> tuple[float, float]:
    """The frame origin (u0, v0) [px] of eq. 8 for a model whose tip is eq. 1's plus
    `displacement` (4, 2) [m] at the probe poses (``probe_tool_vector``'s).

    `locate_robot_frame` takes the mean of the Θ0 / Θ0 + π images at X for eq. 1's rotation
    centre; a displacement that is the same at both (the second run-out harmonic, the axes'
    errors at the probe joints) moves that mean, so the model's centre is eq. 1's plus the
    pair's mean displacement Δ̄: w0 = w_c − (1/λ) R (p_c + Δ̄) = w0_eq1 − (1/λ) R Δ̄.
    """
    d = np.asarray(displacement, float)
    if d.shape != (4, 2) or not np.all(np.isfinite(d)):
        raise ValueError(f"displacement must be 4 finite (x, y) rows, got shape {d.shape}")
    w0 = (
        np.array([location.u0, location.v0])
        - image_rotation(location.zeta) @ d[:2].mean(axis=0) / location.scale
    )
    return float(w0[0]), float(w0[1])


def probe_tool_vector(
    location: RobotFrameLocation, displacement: np.ndarray | None = None
) -> np.ndarray:
    """The tool vector t = p(Θ0) − rotation centre [m, robot frame] now, from a located
    frame's probe images (``RobotFrameProbe.poses``: Θ0 and Θ0 + π at two X positions).

    Eq. 1 gives p(Θ0 + π) − p(Θ0) = −2 t, so t = −(λ R (w_π − w_0) − (Δ_π − Δ_0)) / 2 per X
    position, averaged; `displacement` (4, 2) [m]: a model's tip displacement beyond eq. 1
    at the probe poses (an extended model's robot-frame terms; None = eq. 1 exactly). Then
    L = |t| and τ = atan2(t) − Θ0 + γ: a re-anchor of L and τ with no extra pose.
    """
    if len(location.pixels) != 4:
        raise ValueError("the location holds no probe images (need the 4 probe poses)")
    w = np.asarray(location.pixels, float)
    d = np.zeros((4, 2)) if displacement is None else np.asarray(displacement, float)
    if d.shape != (4, 2) or not np.all(np.isfinite(d)):
        raise ValueError(f"displacement must be 4 finite (x, y) rows, got shape {d.shape}")
    rot = image_rotation(location.zeta)  # R = R^-1
    pairs = ((0, 1), (3, 2))  # (Θ0, Θ0 + π) at X and at X + dx
    t = [-(location.scale * rot @ (w[b] - w[a]) - (d[b] - d[a])) / 2.0 for a, b in pairs]
    return np.mean(t, axis=0)
