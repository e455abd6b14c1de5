"""URDF of the XYΘ stage with its (calibrated) geometry and camera frame; no ROS import.

The URDF restates the DH chain of `kinematics.tool_tip_transform_dh` (paper §II-A,
Table I, eq. 1) as joints, so robot_state_publisher, RViz or MoveIt compute the
same tool tip as `kinematics.tool_tip_position`:

* ``base_link`` is the robot frame R (x_R, y_R in the stage plane, z_R up);
* ``stage_x_joint`` (prismatic, along its z) has origin R_T_0 · Rot_z(π/2), so its
  axis is x_R; ``x_carriage`` is DH frame 1;
* ``stage_y_joint`` (prismatic, along its z) has origin Rot_x(π/2 − γ) Rot_z(π/2):
  its axis is (sin γ, cos γ, 0) in R, the Y axis tilted by γ from y_R;
  ``y_carriage`` is DH frame 2;
* ``stage_theta_joint`` (revolute about its z = z_R) has origin Rot_x(π/2):
  ``rotary_table`` is DH frame 3, i.e. Rot_z(Θ − γ) in R;
* ``tool_tip_joint`` (fixed) is 3_T_t = Rot_z(τ) Trans_x(L): ``tool_tip`` lies at
  (L cos τ, L sin τ, 0) on the table, so x_R = X + Y sin γ + L cos(Θ − γ + τ),
  y_R = Y cos γ + L sin(Θ − γ + τ);
* ``camera_optical_joint`` (fixed, from base_link) places ``camera_optical_frame``
  so that eq. 8 reads: a point p has pixel coordinates (u, v) = (x_C, y_C) / λ, its
  coordinates in camera_optical_frame divided by λ. The frame's origin is the
  robot-frame point seen at pixel (0, 0), its x and y axes are the image's u and v
  directions, z points away from the camera into the scene (ROS optical frame
  convention: x right, y down, z forward); its rotation is Rot_z(ζ) Rot_y(π),
  whose planar block is eq. 8's R. λ is the size of the ``image_field_of_view``
  box (image width × λ by height × λ) and is stated in a comment.

The shipped ``urdf/xyt_stage.urdf.xacro`` mirrors `stage_urdf` (its arguments are
`xacro_arguments`); ``urdf/xyt_stage.urdf`` is `stage_urdf()` with the nominal
values, and the tests check that all three agree.
"""

from __future__ import annotations

import math
import os
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from xyt_core.model.kinematics import CameraParameters, JointLimits, KinematicParameters
from xyt_core.model.names import JOINT_NAMES
from xyt_core.model.paper import IMAGE_SIZE, PAPER_CAMERA, PAPER_SELF_CALIBRATION
from xyt_core.records.data_roots import atomic_write

if TYPE_CHECKING:
    from xyt_core.records.calibration import Calibration

__all__ = [
    "DRIVER_LIMITS",
    "DRIVER_VELOCITIES",
    "JOINT_NAMES",
    "LINK_NAMES",
    "NOMINAL_CAMERA",
    "NOMINAL_KINEMATICS",
    "StageUrdf",
    "calibration_urdf",
    "limits_from_driver_config",
    "stage_urdf",
    "write_calibration_urdf",
    "write_urdf",
    "xacro_arguments",
]

#: Nominal geometry: the paper's self-calibration (Table II).
NOMINAL_KINEMATICS = PAPER_SELF_CALIBRATION
#: Nominal image frame: the paper's classical calibration (Table III) and λ of §III-A.
NOMINAL_CAMERA = PAPER_CAMERA
#: Soft limits of xyt_driver/config/driver.yaml: x, y [m], theta [rad].
DRIVER_LIMITS = JointLimits(-7.5e-3, 7.5e-3, -7.5e-3, 7.5e-3, -2 * math.pi, 2 * math.pi)
#: Velocities of xyt_driver/config/driver.yaml: x, y [m/s], theta [rad/s].
DRIVER_VELOCITIES = (1.0e-3, 1.0e-3, 0.7854)
LINK_NAMES = (
    "base_link",
    "x_carriage",
    "y_carriage",
    "rotary_table",
    "tool_tip",
    "camera_optical_frame",
)

_HALF_PI = math.pi / 2


@dataclass(frozen=True)
class StageUrdf:
    """A URDF document and what it was made of.

    notes: human-readable remarks (e.g. which values are nominal), also in the XML
    as comments; kinematics, camera: the values written (scalars, SI).
    """

    xml: str
    notes: tuple[str, ...]
    kinematics: KinematicParameters
    camera: CameraParameters


def _finite(name: str, value: Any) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"URDF: {name} must be a number, got {value!r}") from exc
    if not math.isfinite(v):
        raise ValueError(f"URDF: {name} must be finite, got {v}")
    return v


def _check_inputs(
    kinematics: KinematicParameters,
    camera: CameraParameters,
    limits: JointLimits,
    velocities: Sequence[float],
    image_size: Sequence[int],
) -> dict[str, float]:
    values = {
        "gamma": _finite("gamma", kinematics.gamma),
        "length": _finite("length (L)", kinematics.length),
        "tau": _finite("tau", kinematics.tau),
        "scale": _finite("scale (lambda)", camera.scale),
        "zeta": _finite("zeta", camera.zeta),
        "u0": _finite("u0", camera.u0),
        "v0": _finite("v0", camera.v0),
    }
    if values["scale"] <= 0.0:
        raise ValueError(f"URDF: scale (lambda) must be > 0 m/px, got {values['scale']}")
    for joint in ("x", "y", "theta"):
        for side in ("min", "max"):
            key = f"{joint}_{side}"
            values[key] = _finite(f"joint limit {key}", getattr(limits, key))
    if len(velocities) != 3:
        raise ValueError(f"URDF: velocities must be (x, y, theta), got {velocities!r}")
    for joint, v in zip(("x", "y", "theta"), velocities, strict=True):
        values[f"{joint}_velocity"] = _finite(f"{joint} velocity", v)
        if values[f"{joint}_velocity"] <= 0.0:
            raise ValueError(f"URDF: {joint} velocity must be > 0, got {v}")
    if len(image_size) != 2 or any(int(n) != n or n <= 0 for n in image_size):
        raise ValueError(f"URDF: image_size must be two positive integers, got {image_size!r}")
    values["image_width"], values["image_height"] = float(image_size[0]), float(image_size[1])
    return values


def _nominal(
    kinematics: KinematicParameters | None, camera: CameraParameters | None
) -> tuple[KinematicParameters, CameraParameters]:
    return (
        NOMINAL_KINEMATICS if kinematics is None else kinematics,
        NOMINAL_CAMERA if camera is None else camera,
    )


def xacro_arguments(
    kinematics: KinematicParameters | None = None,
    camera: CameraParameters | None = None,
    limits: JointLimits = DRIVER_LIMITS,
    *,
    velocities: Sequence[float] = DRIVER_VELOCITIES,
    image_size: Sequence[int] = IMAGE_SIZE,
) -> dict[str, str]:
    """The arguments of urdf/xyt_stage.urdf.xacro that give the URDF of `stage_urdf`."""
    values = _check_inputs(*_nominal(kinematics, camera), limits, velocities, image_size)
    return {k: repr(v) for k, v in values.items()}


def _num(*values: float) -> str:
    return " ".join(repr(float(v)) for v in values)


def _comment(parent: ET.Element, text: str) -> None:
    # "--" may not appear in an XML comment.
    parent.append(ET.Comment(" " + text.replace("--", "- -") + " "))


def _origin(parent: ET.Element, xyz: tuple[float, ...], rpy: tuple[float, ...]) -> None:
    ET.SubElement(parent, "origin", xyz=_num(*xyz), rpy=_num(*rpy))


def _link(
    robot: ET.Element,
    name: str,
    visual: tuple[str, dict[str, str], tuple[float, ...], str],
    visual_name: str | None = None,
) -> None:
    link = ET.SubElement(robot, "link", name=name)
    shape, attrs, xyz, material = visual
    v = ET.SubElement(link, "visual", name=visual_name or f"{name}_visual")
    _origin(v, xyz, (0.0, 0.0, 0.0))
    ET.SubElement(ET.SubElement(v, "geometry"), shape, **attrs)
    ET.SubElement(v, "material", name=material)


def _joint(
    robot: ET.Element,
    name: str,
    kind: str,
    parent: str,
    child: str,
    xyz: tuple[float, ...],
    rpy: tuple[float, ...],
    limit: tuple[float, float, float] | None = None,
) -> None:
    joint = ET.SubElement(robot, "joint", name=name, type=kind)
    _origin(joint, xyz, rpy)
    ET.SubElement(joint, "parent", link=parent)
    ET.SubElement(joint, "child", link=child)
    if limit is not None:
        ET.SubElement(joint, "axis", xyz="0 0 1")
        lower, upper, velocity = limit
        # effort is not modelled (0); URDF requires the attribute.
        ET.SubElement(
            joint,
            "limit",
            lower=_num(lower),
            upper=_num(upper),
            effort="0",
            velocity=_num(velocity),
        )


_MATERIALS = {
    "xyt_base": "0.3 0.3 0.3 1",
    "xyt_x": "0.55 0.6 0.7 1",
    "xyt_y": "0.7 0.7 0.75 1",
    "xyt_table": "0.8 0.6 0.3 1",
    "xyt_tool": "0.9 0.1 0.1 1",
    "xyt_image": "0.2 0.6 1.0 0.3",
}


def stage_urdf(
    kinematics: KinematicParameters | None = None,
    camera: CameraParameters | None = None,
    limits: JointLimits = DRIVER_LIMITS,
    *,
    velocities: Sequence[float] = DRIVER_VELOCITIES,
    image_size: Sequence[int] = IMAGE_SIZE,
    comments: Sequence[str] = (),
) -> str:
    """The URDF (XML text) of the stage: DH chain of eq. 1 and the image frame of eq. 8.

    None takes the nominal values (`NOMINAL_KINEMATICS`, `NOMINAL_CAMERA`). Limits
    must be finite (URDF cannot state an unbounded prismatic joint); `comments` are
    added as XML comments at the top. See the module docstring for the frames.
    """
    p = _check_inputs(*_nominal(kinematics, camera), limits, velocities, image_size)
    gamma, length, tau = p["gamma"], p["length"], p["tau"]
    scale, zeta, u0, v0 = p["scale"], p["zeta"], p["u0"], p["v0"]
    robot = ET.Element("robot", name="xyt_stage")
    _comment(
        robot,
        "XYTheta micropositioner (xyt); SI units (m, rad). Generated by "
        "xyt_core.model.urdf.stage_urdf; the frames are documented there and in docs/urdf.md.",
    )
    _comment(
        robot,
        f"gamma = {gamma!r} rad, L = {length!r} m, tau = {tau!r} rad; "
        f"lambda = {scale!r} m/px, zeta = {zeta!r} rad, u0 = {u0!r} px, v0 = {v0!r} px",
    )
    _comment(
        robot,
        "pixel (u, v) of a point = its (x, y) in camera_optical_frame / lambda (eq. 8); "
        "image_field_of_view is the image, width x lambda by height x lambda",
    )
    for text in comments:
        _comment(robot, text)
    for name, rgba in _MATERIALS.items():
        ET.SubElement(ET.SubElement(robot, "material", name=name), "color", rgba=rgba)

    # Visuals sit below the tool plane z_R = 0; sizes are in each link's own axes
    # (x_carriage: x = z_R, z = x_R; y_carriage: y = -z_R, z = the Y axis).
    _link(robot, "base_link", ("box", {"size": "0.08 0.08 0.01"}, (0.0, 0.0, -0.035), "xyt_base"))
    _link(robot, "x_carriage", ("box", {"size": "0.01 0.06 0.06"}, (-0.025, 0.0, 0.0), "xyt_x"))
    _link(robot, "y_carriage", ("box", {"size": "0.06 0.01 0.06"}, (0.0, 0.015, 0.0), "xyt_y"))
    _link(
        robot,
        "rotary_table",
        ("cylinder", {"radius": "0.018", "length": "0.01"}, (0.0, 0.0, -0.0051), "xyt_table"),
    )
    _link(robot, "tool_tip", ("sphere", {"radius": "5e-06"}, (0.0, 0.0, 0.0), "xyt_tool"))
    width, height = p["image_width"], p["image_height"]
    _link(
        robot,
        "camera_optical_frame",
        (
            "box",
            {"size": _num(width * scale, height * scale, 1e-07)},
            (width * scale / 2, height * scale / 2, 0.0),
            "xyt_image",
        ),
        "image_field_of_view",
    )

    # origin of stage_x_joint: R_T_0 Rot_z(pi/2) = Rot_y(pi/2) Rot_z(pi) = rpy (pi, -pi/2, 0)
    _joint(
        robot,
        "stage_x_joint",
        "prismatic",
        "base_link",
        "x_carriage",
        (0.0, 0.0, 0.0),
        (math.pi, -_HALF_PI, 0.0),
        (p["x_min"], p["x_max"], p["x_velocity"]),
    )
    # Rot_x(pi/2 - gamma) Rot_z(pi/2) = rpy (0, gamma - pi/2, pi/2)
    _joint(
        robot,
        "stage_y_joint",
        "prismatic",
        "x_carriage",
        "y_carriage",
        (0.0, 0.0, 0.0),
        (0.0, gamma - _HALF_PI, _HALF_PI),
        (p["y_min"], p["y_max"], p["y_velocity"]),
    )
    # Rot_x(pi/2)
    _joint(
        robot,
        "stage_theta_joint",
        "revolute",
        "y_carriage",
        "rotary_table",
        (0.0, 0.0, 0.0),
        (_HALF_PI, 0.0, 0.0),
        (p["theta_min"], p["theta_max"], p["theta_velocity"]),
    )
    # 3_T_t = Rot_z(tau) Trans_x(L)
    _joint(
        robot,
        "tool_tip_joint",
        "fixed",
        "rotary_table",
        "tool_tip",
        (length * math.cos(tau), length * math.sin(tau), 0.0),
        (0.0, 0.0, tau),
    )
    # Rot_z(zeta) Rot_y(pi) = rpy (0, pi, zeta); origin = the point seen at pixel (0, 0)
    _joint(
        robot,
        "camera_optical_joint",
        "fixed",
        "base_link",
        "camera_optical_frame",
        (
            scale * (math.cos(zeta) * u0 + math.sin(zeta) * v0),
            scale * (math.sin(zeta) * u0 - math.cos(zeta) * v0),
            0.0,
        ),
        (0.0, math.pi, zeta),
    )
    ET.indent(robot, space="  ")
    return '<?xml version="1.0"?>\n' + ET.tostring(robot, "unicode") + "\n"


def calibration_urdf(
    calibration: Calibration | None,
    limits: JointLimits = DRIVER_LIMITS,
    **kwargs: Any,
) -> StageUrdf:
    """The URDF of a stored calibration; nominal values where it has none (said in notes).

    γ, L, τ are taken together when `calibration.has_kinematics`, else nominal (e.g. a
    scale-only calibration); λ when finite; ζ, u0, v0 together when all finite.
    Keyword arguments go to `stage_urdf` (velocities, image_size).
    """
    notes: list[str] = []
    kin, cam = NOMINAL_KINEMATICS, NOMINAL_CAMERA
    if calibration is None:
        notes.append("no calibration: nominal geometry and image frame (the paper's values)")
    else:
        source = f"{calibration.method} calibration identified at {calibration.identified_at}"
        notes.append(f"from the {source}")
        if calibration.has_kinematics:
            kin = KinematicParameters(
                float(calibration.gamma), float(calibration.length), float(calibration.tau)
            )
        else:
            notes.append(
                "the calibration has no kinematics (gamma, L, tau): nominal geometry "
                "(the paper's self-calibration, Table II)"
            )
        scale = float(calibration.scale)
        if not (math.isfinite(scale) and scale > 0.0):
            scale = float(NOMINAL_CAMERA.scale)
            notes.append("the calibration has no scale factor lambda: nominal lambda (paper)")
        if all(math.isfinite(float(v)) for v in (calibration.zeta, calibration.u0, calibration.v0)):
            cam = CameraParameters(
                scale, float(calibration.zeta), float(calibration.u0), float(calibration.v0)
            )
        else:
            cam = CameraParameters(
                scale,
                float(NOMINAL_CAMERA.zeta),
                float(NOMINAL_CAMERA.u0),
                float(NOMINAL_CAMERA.v0),
            )
            notes.append(
                "the calibration does not locate the image frame (zeta, u0, v0): nominal "
                "camera_optical_frame (the paper's Table III)"
            )
    xml = stage_urdf(kin, cam, limits, comments=notes, **kwargs)
    return StageUrdf(xml=xml, notes=tuple(notes), kinematics=kin, camera=cam)


def write_urdf(path: str | os.PathLike[str], text: str) -> Path:
    """Write URDF text to `path` atomically (temporary file, fsync, rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, text.encode("utf-8"))
    return path


def write_calibration_urdf(
    path: str | os.PathLike[str],
    calibration: Calibration | None,
    limits: JointLimits = DRIVER_LIMITS,
    **kwargs: Any,
) -> StageUrdf:
    """Write `calibration_urdf(calibration, limits)` to `path`; returns it (with its notes)."""
    result = calibration_urdf(calibration, limits, **kwargs)
    write_urdf(path, result.xml)
    return result


def limits_from_driver_config(
    path: str | os.PathLike[str], node: str = "driver_node"
) -> JointLimits:
    """The soft limits x_min..theta_max of a driver parameter file (ROS params YAML)."""
    from xyt_core.records.yaml_files import YamlFileError, load_yaml

    path = Path(path)
    try:
        doc = load_yaml(path.read_text(encoding="utf-8"), path)
    except OSError as exc:
        raise ValueError(f"{path}: cannot read the driver parameters: {exc.strerror}") from None
    except (UnicodeDecodeError, YamlFileError) as exc:
        why = "not UTF-8" if isinstance(exc, UnicodeDecodeError) else exc
        raise ValueError(f"cannot read the driver parameters: {why}") from None
    try:
        params = doc[node]["ros__parameters"]
    except (KeyError, TypeError) as exc:
        raise ValueError(f"{path}: no {node}.ros__parameters") from exc
    values = []
    for key in ("x_min", "x_max", "y_min", "y_max", "theta_min", "theta_max"):
        value = params.get(key)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(
                f"{path}: {node}.ros__parameters.{key} must be a number, got {value!r}"
            )
        values.append(float(value))
    return JointLimits(*values)
