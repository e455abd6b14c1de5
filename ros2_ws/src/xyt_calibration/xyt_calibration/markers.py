"""Live markers of a calibration in the robot frame (``base_link``, metres), for RViz / Foxglove.

Everything here but `to_marker_array` is plain Python and numpy: the node keeps a
`MarkerState` (fed with joint readings, centroids, self-calibration poses and
validation results) and, only when someone subscribes, turns its `specs()` into a
``visualization_msgs/MarkerArray`` with `to_marker_array` (the one place that
imports the message types). The frame is the URDF's ``base_link``, the robot
frame R of the DH chain (paper §II-A); z = 0 is the stage plane.

What is drawn (namespaces):

* ``tool_tip/measured``: the tool tip seen by the camera, p = λ R (w − w0)
  (inverse of eq. 8) of the latest centroid through the active camera model;
* ``tool_tip/predicted``: forward kinematics (eq. 1) of the latest joint
  readings through the active calibration's γ, L, τ;
* ``self_calibration/collected``: the self-calibration circle as it is
  collected: the Θ rotation centre of each servoed pose, c_n = (X + Y sin γ,
  Y cos γ) (eq. 1 with L = 0). The servo holds the tool tip on a fixed image point,
  so these centres lie on a circle of radius L about that point (eq. 2);
* ``self_calibration/fitted``: after identification, the circle of radius L
  about the identified fixed point (its centre is ``self_calibration/centre``);
* ``validation/target``, ``validation/attained``, ``validation/accuracy``,
  ``validation/repeatability``, ``validation/label``: per ISO 9283 test point
  (paper §IV-B, Fig. 11), the commanded position, the attained ones, a circle of
  radius AP about the target (through the barycentre) and one of radius RP about
  the barycentre.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = [
    "FRAME_ID",
    "MarkerSpec",
    "MarkerState",
    "ValidationMarkerPoint",
    "circle",
    "rotation_centres",
    "self_calibration_specs",
    "to_marker_array",
    "tool_tip_specs",
    "validation_points_in_base",
    "validation_specs",
]

FRAME_ID = "base_link"
#: Marker sizes [m]: a tool-tip sphere, a circle point, a line width, a target cube, text.
TIP_DIAMETER = 4e-6
POINT_SIZE = 2e-6
LINE_WIDTH = 0.4e-6
TARGET_SIZE = 3e-6
TEXT_HEIGHT = 4e-6
CIRCLE_SEGMENTS = 72

Point = tuple[float, float, float]
Color = tuple[float, float, float, float]

MEASURED = (0.1, 0.8, 0.1, 1.0)  # green: what the camera sees
PREDICTED = (0.9, 0.5, 0.0, 1.0)  # orange: what the model says
COLLECTED = (0.2, 0.5, 1.0, 1.0)  # blue: data
FITTED = (1.0, 0.2, 0.8, 1.0)  # magenta: identified
TARGET = (1.0, 1.0, 1.0, 1.0)
ACCURACY = (1.0, 0.3, 0.3, 1.0)
REPEATABILITY = (0.3, 0.9, 0.9, 1.0)

KINDS = ("sphere", "cube", "points", "line_strip", "text")


@dataclass(frozen=True)
class MarkerSpec:
    """One marker as plain data: points in base_link [m] (the position for sphere,
    cube and text is points[0]), scale [m] as visualization_msgs/Marker reads it."""

    ns: str
    id: int
    kind: str
    points: tuple[Point, ...]
    scale: tuple[float, float, float]
    color: Color
    text: str = ""

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"marker kind must be one of {KINDS}, got {self.kind!r}")


@dataclass(frozen=True)
class ValidationMarkerPoint:
    """One ISO 9283 test point in base_link [m]: target, attained positions, AP, RP."""

    target: tuple[float, float]
    barycentre: tuple[float, float]
    attained: tuple[tuple[float, float], ...]
    ap: float
    rp: float


def _p3(p: Sequence[float]) -> Point:
    return (float(p[0]), float(p[1]), 0.0)


def _finite(p: Sequence[float] | None) -> bool:
    return p is not None and all(math.isfinite(float(v)) for v in p)


def circle(centre: Sequence[float], radius: float, segments: int = CIRCLE_SEGMENTS) -> np.ndarray:
    """Closed polygon of a circle, (segments + 1, 2): first point repeated last."""
    t = np.linspace(0.0, 2.0 * math.pi, segments + 1)
    pts = np.column_stack([np.cos(t), np.sin(t)]) * float(radius) + np.asarray(centre, float)
    pts[-1] = pts[0]
    return pts


def rotation_centres(x: Iterable[float], y: Iterable[float], gamma: float) -> np.ndarray:
    """Θ rotation centre in the robot frame, (X + Y sin γ, Y cos γ) [m] (eq. 1, L = 0); (N, 2)."""
    x = np.asarray(list(x), float)
    y = np.asarray(list(y), float)
    return np.column_stack([x + y * math.sin(gamma), y * math.cos(gamma)])


def tool_tip_specs(
    measured: Sequence[float] | None, predicted: Sequence[float] | None
) -> list[MarkerSpec]:
    """Spheres at the measured and predicted tool tip [m] (those that are known and finite)."""
    specs = []
    size = (TIP_DIAMETER,) * 3
    if _finite(measured):
        specs.append(MarkerSpec("tool_tip/measured", 0, "sphere", (_p3(measured),), size, MEASURED))
    if _finite(predicted):
        specs.append(
            MarkerSpec("tool_tip/predicted", 0, "sphere", (_p3(predicted),), size, PREDICTED)
        )
    return specs


def self_calibration_specs(
    centres: np.ndarray | Sequence[Sequence[float]],
    fitted: tuple[Sequence[float], float] | None = None,
) -> list[MarkerSpec]:
    """The collected rotation centres (points) and, once identified, the fitted circle
    (fixed point, L) with its centre."""
    pts = tuple(_p3(p) for p in np.asarray(centres, float).reshape(-1, 2) if _finite(p))
    specs = []
    if pts:
        specs.append(
            MarkerSpec(
                "self_calibration/collected",
                0,
                "points",
                pts,
                (POINT_SIZE, POINT_SIZE, 0.0),
                COLLECTED,
            )  # fmt: skip
        )
    if fitted is not None:
        centre, radius = fitted
        if _finite(centre) and math.isfinite(radius) and radius > 0:
            ring = tuple(_p3(p) for p in circle(centre, radius))
            specs.append(
                MarkerSpec(
                    "self_calibration/fitted", 0, "line_strip", ring, (LINE_WIDTH, 0.0, 0.0), FITTED
                )
            )
            specs.append(
                MarkerSpec(
                    "self_calibration/centre",
                    0,
                    "sphere",
                    (_p3(centre),),
                    (TIP_DIAMETER,) * 3,
                    FITTED,
                )  # fmt: skip
            )
    return specs


def validation_points_in_base(
    points: Iterable[Any],
    frame: str,
    camera: Any = None,
) -> list[ValidationMarkerPoint]:
    """ISO 9283 points (objects with commanded, barycentre, attained (n, 2), ap, rp, as
    `iso9283.Iso9283Point`) in base_link metres.

    frame "robot": already metres; "image": pixels, mapped by p = λ R (w − w0)
    (inverse of eq. 8, `camera` = kinematics.CameraParameters) and lengths × λ.
    """
    if frame not in ("robot", "image"):
        raise ValueError(f"validation frame must be 'robot' or 'image', got {frame!r}")
    if frame == "image":
        from xyt_core.model.kinematics import image_to_robot

        if camera is None:
            raise ValueError("image-frame validation points need the camera model")

        def to_base(w: Any) -> np.ndarray:
            return image_to_robot(np.asarray(w, float), camera)

        length = float(camera.scale)
    else:

        def to_base(w: Any) -> np.ndarray:
            return np.asarray(w, float)

        length = 1.0
    out = []
    for p in points:
        target = to_base(p.commanded)
        bary = to_base(p.barycentre)
        attained = to_base(np.asarray(p.attained, float).reshape(-1, 2))
        out.append(
            ValidationMarkerPoint(
                target=(float(target[0]), float(target[1])),
                barycentre=(float(bary[0]), float(bary[1])),
                attained=tuple((float(a[0]), float(a[1])) for a in attained),
                ap=float(p.ap) * length,
                rp=float(p.rp) * length,
            )
        )
    return out


def validation_specs(points: Sequence[ValidationMarkerPoint]) -> list[MarkerSpec]:
    """Per test point Pk (id k − 1): target cube, attained points, AP and RP circles, label."""
    specs = []
    for i, p in enumerate(points):
        specs.append(
            MarkerSpec("validation/target", i, "cube", (_p3(p.target),), (TARGET_SIZE,) * 3, TARGET)
        )
        if p.attained:
            specs.append(
                MarkerSpec(
                    "validation/attained",
                    i,
                    "points",
                    tuple(_p3(a) for a in p.attained),
                    (POINT_SIZE / 2, POINT_SIZE / 2, 0.0),
                    COLLECTED,
                )  # fmt: skip
            )
        for ns, centre, radius, color in (
            ("validation/accuracy", p.target, p.ap, ACCURACY),
            ("validation/repeatability", p.barycentre, p.rp, REPEATABILITY),
        ):
            if math.isfinite(radius) and radius > 0:
                ring = tuple(_p3(q) for q in circle(centre, radius))
                specs.append(MarkerSpec(ns, i, "line_strip", ring, (LINE_WIDTH, 0.0, 0.0), color))
        label = f"P{i + 1}: AP {p.ap * 1e6:.2f} um, RP {p.rp * 1e6:.2f} um"
        at = (p.target[0], p.target[1] + 2 * TEXT_HEIGHT)
        specs.append(
            MarkerSpec(
                "validation/label", i, "text", (_p3(at),), (0.0, 0.0, TEXT_HEIGHT), TARGET, label
            )
        )
    return specs


class MarkerState:
    """What the markers show, updated from the node's threads (all methods thread-safe)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._measured: tuple[float, float] | None = None
        self._predicted: tuple[float, float] | None = None
        self._self_x: list[float] = []
        self._self_y: list[float] = []
        self._gamma = 0.0
        self._fitted: tuple[tuple[float, float], float] | None = None
        self._validation: list[ValidationMarkerPoint] = []

    def set_tool_tip(
        self, measured: Sequence[float] | None, predicted: Sequence[float] | None
    ) -> None:
        """Latest measured and predicted tool tip [m] (None: unknown)."""
        with self._lock:
            self._measured = (float(measured[0]), float(measured[1])) if _finite(measured) else None
            self._predicted = (
                (float(predicted[0]), float(predicted[1])) if _finite(predicted) else None
            )

    def start_self_calibration(self, gamma: float = 0.0) -> None:
        """A new self-calibration: forget the last circle; γ [rad] to place its points."""
        with self._lock:
            self._self_x, self._self_y = [], []
            self._gamma = float(gamma) if math.isfinite(gamma) else 0.0
            self._fitted = None

    def add_self_pose(self, x: float, y: float) -> None:
        """One servoed pose's joints X, Y [m]."""
        with self._lock:
            self._self_x.append(float(x))
            self._self_y.append(float(y))

    def set_fitted(self, fixed_point: Sequence[float], length: float, gamma: float) -> None:
        """The identified circle: fixed point [m], L [m]; the points are redrawn with γ."""
        with self._lock:
            self._gamma = float(gamma)
            self._fitted = ((float(fixed_point[0]), float(fixed_point[1])), float(length))

    def set_validation(self, points: Sequence[ValidationMarkerPoint]) -> None:
        with self._lock:
            self._validation = list(points)

    def specs(self) -> list[MarkerSpec]:
        """Every marker of the current state."""
        with self._lock:
            measured, predicted = self._measured, self._predicted
            xs, ys, gamma = list(self._self_x), list(self._self_y), self._gamma
            fitted, validation = self._fitted, list(self._validation)
        specs = tool_tip_specs(measured, predicted)
        specs += self_calibration_specs(rotation_centres(xs, ys, gamma), fitted)
        specs += validation_specs(validation)
        return specs


_TYPES = {
    "sphere": "SPHERE",
    "cube": "CUBE",
    "points": "POINTS",
    "line_strip": "LINE_STRIP",
    "text": "TEXT_VIEW_FACING",
}


def to_marker_array(specs: Sequence[MarkerSpec], stamp: Any, frame_id: str = FRAME_ID) -> Any:
    """visualization_msgs/MarkerArray of `specs`: a DELETEALL first (markers no longer in
    the state disappear), then one ADD per spec, stamped `stamp` in `frame_id`."""
    from geometry_msgs.msg import Point as PointMsg
    from std_msgs.msg import ColorRGBA
    from visualization_msgs.msg import Marker, MarkerArray

    clear = Marker(action=Marker.DELETEALL)
    clear.header.frame_id = frame_id
    clear.header.stamp = stamp
    out = MarkerArray(markers=[clear])
    for spec in specs:
        m = Marker()
        m.header.frame_id = frame_id
        m.header.stamp = stamp
        m.ns, m.id = spec.ns, int(spec.id)
        m.type = getattr(Marker, _TYPES[spec.kind])
        m.action = Marker.ADD
        m.pose.orientation.w = 1.0
        m.scale.x, m.scale.y, m.scale.z = (float(v) for v in spec.scale)
        m.color = ColorRGBA(
            r=float(spec.color[0]), g=float(spec.color[1]), b=float(spec.color[2]),
            a=float(spec.color[3]),
        )  # fmt: skip
        m.frame_locked = True
        if spec.kind in ("points", "line_strip"):
            m.points = [PointMsg(x=p[0], y=p[1], z=p[2]) for p in spec.points]
        else:
            m.pose.position.x, m.pose.position.y, m.pose.position.z = spec.points[0]
            m.text = spec.text
        out.markers.append(m)
    return out
