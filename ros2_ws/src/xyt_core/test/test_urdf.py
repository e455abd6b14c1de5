"""URDF of the stage: checked with third-party libraries (yourdfpy, xacro) against kinematics."""

from __future__ import annotations

import math
import subprocess
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from xyt_core.model.kinematics import (
    CameraParameters,
    JointLimits,
    KinematicParameters,
    robot_to_image,
    tool_tip_position,
    tool_tip_transform_dh,
)
from xyt_core.model.names import JOINT_NAMES
from xyt_core.model.paper import IMAGE_SIZE, PAPER_CAMERA, PAPER_SELF_CALIBRATION
from xyt_core.model.urdf import (
    DRIVER_LIMITS,
    DRIVER_VELOCITIES,
    LINK_NAMES,
    NOMINAL_CAMERA,
    NOMINAL_KINEMATICS,
    calibration_urdf,
    stage_urdf,
    write_calibration_urdf,
    xacro_arguments,
)
from xyt_core.records.calibration import Calibration
from xyt_core.records.store import CalibrationStore

yourdfpy = pytest.importorskip("yourdfpy")
xacro = pytest.importorskip("xacro")

PACKAGE = Path(__file__).resolve().parents[1]
URDF_DIR = PACKAGE / "urdf"
NM = 1e-9


def _load(path: Path) -> yourdfpy.URDF:
    return yourdfpy.URDF.load(str(path), build_scene_graph=True, load_meshes=False)


def _random_joints(rng: np.random.Generator, n: int, limits: JointLimits) -> np.ndarray:
    return np.column_stack(
        [
            rng.uniform(limits.x_min, limits.x_max, n),
            rng.uniform(limits.y_min, limits.y_max, n),
            rng.uniform(limits.theta_min, limits.theta_max, n),
        ]
    )


def _fk_errors(robot: yourdfpy.URDF, joints: np.ndarray, params: KinematicParameters):
    """Largest |URDF − kinematics| of the tool tip position [m] and rotation over `joints`."""
    expected = tool_tip_position(joints[:, 0], joints[:, 1], joints[:, 2], params)
    pos = rot = 0.0
    for q, p in zip(joints, expected, strict=True):
        robot.update_cfg(q)
        t = robot.get_transform("tool_tip", "base_link")
        pos = max(pos, float(np.abs(t[:2, 3] - p).max()), abs(float(t[2, 3])))
        dh = tool_tip_transform_dh(*q, params)
        rot = max(rot, float(np.abs(t[:3, :3] - dh[:3, :3]).max()))
    return pos, rot


def _random_kinematics(rng: np.random.Generator) -> KinematicParameters:
    return KinematicParameters(
        gamma=float(rng.uniform(-0.05, 0.05)),
        length=float(rng.uniform(1e-6, 500e-6)),
        tau=float(rng.uniform(-math.pi, math.pi)),
    )


def _random_camera(rng: np.random.Generator) -> CameraParameters:
    return CameraParameters(
        scale=float(rng.uniform(0.3e-6, 3e-6)),
        zeta=float(rng.uniform(-math.pi, math.pi)),
        u0=float(rng.uniform(-500, 1500)),
        v0=float(rng.uniform(-500, 1200)),
    )


def _classical(kin: KinematicParameters, cam: CameraParameters) -> Calibration:
    return Calibration(
        method="classical",
        gamma=kin.gamma,
        length=kin.length,
        tau=kin.tau,
        scale=cam.scale,
        zeta=cam.zeta,
        u0=cam.u0,
        v0=cam.v0,
    )


# -- forward kinematics through yourdfpy ------------------------------------------------------


@pytest.mark.parametrize("seed", [None, 1, 2, 3], ids=["paper", "random1", "random2", "random3"])
def test_urdf_forward_kinematics_equals_tool_tip_position(tmp_path, seed):
    rng = np.random.default_rng(seed)
    kin = PAPER_SELF_CALIBRATION if seed is None else _random_kinematics(rng)
    path = tmp_path / "stage.urdf"
    write_calibration_urdf(path, _classical(kin, PAPER_CAMERA))
    robot = _load(path)
    assert robot.actuated_joint_names == list(JOINT_NAMES)
    joints = _random_joints(
        np.random.default_rng(100 if seed is None else seed), 1000, DRIVER_LIMITS
    )
    pos, rot = _fk_errors(robot, joints, kin)
    assert pos <= 1e-3 * NM  # 1 pm; measured ~1e-18 m
    assert rot <= 1e-12  # the whole DH frame of the tool, not just its position


def test_urdf_forward_kinematics_check_can_fail(tmp_path):
    """The comparison sees a wrong geometry: the tilt γ of the Y axis with the opposite sign."""
    kin = PAPER_SELF_CALIBRATION
    wrong = KinematicParameters(-kin.gamma, kin.length, kin.tau)
    path = tmp_path / "wrong.urdf"
    path.write_text(stage_urdf(wrong))
    joints = _random_joints(np.random.default_rng(5), 50, DRIVER_LIMITS)
    pos, _ = _fk_errors(_load(path), joints, kin)
    assert pos > 1e-6  # Y up to 7.5 mm tilted by 2 x 9.6 mrad: tens of µm


def test_urdf_joints_have_the_driver_limits_and_axes(tmp_path):
    gamma = 0.02
    path = tmp_path / "stage.urdf"
    path.write_text(stage_urdf(KinematicParameters(gamma, 1e-4, 1.0)))
    robot = _load(path)
    assert set(robot.link_map) == set(LINK_NAMES)
    for name, joint, (lo, hi), velocity in zip(
        JOINT_NAMES,
        ("x", "y", "theta"),
        [(DRIVER_LIMITS.x_min, DRIVER_LIMITS.x_max), (DRIVER_LIMITS.y_min, DRIVER_LIMITS.y_max),
         (DRIVER_LIMITS.theta_min, DRIVER_LIMITS.theta_max)],
        DRIVER_VELOCITIES,
        strict=True,
    ):  # fmt: skip
        j = robot.joint_map[name]
        assert j.type == ("revolute" if joint == "theta" else "prismatic")
        assert (j.limit.lower, j.limit.upper, j.limit.velocity) == (lo, hi, velocity)
    # Joint axes in the robot frame: X along x_R, Y tilted by gamma, Theta about z_R.
    robot.update_cfg([0.0, 0.0, 0.0])
    axis_x = robot.get_transform("x_carriage", "base_link")[:3, 2]
    axis_y = robot.get_transform("y_carriage", "base_link")[:3, 2]
    axis_t = robot.get_transform("rotary_table", "base_link")[:3, 2]
    np.testing.assert_allclose(axis_x, [1, 0, 0], atol=1e-15)
    np.testing.assert_allclose(axis_y, [math.sin(gamma), math.cos(gamma), 0], atol=1e-15)
    np.testing.assert_allclose(axis_t, [0, 0, 1], atol=1e-15)


def _canonical(xml_text: str) -> tuple:
    """Tags, attributes and children of a URDF; numbers as floats; comments and layout ignored."""

    def value(text: str):
        try:
            return tuple(float(t) for t in text.split())
        except ValueError:
            return text

    def walk(e: ET.Element) -> tuple:
        attrs = tuple(sorted((k, value(v)) for k, v in e.attrib.items()))
        return (e.tag, attrs, tuple(walk(c) for c in e))

    return walk(ET.fromstring(xml_text.encode()))


def _expand_xacro(mappings: dict[str, str] | None = None) -> str:
    doc = xacro.process_file(str(URDF_DIR / "xyt_stage.urdf.xacro"), mappings=mappings or {})
    return doc.toprettyxml(indent="  ")


def test_shipped_urdf_is_the_nominal_one():
    shipped = (URDF_DIR / "xyt_stage.urdf").read_text(encoding="utf-8")
    assert shipped == stage_urdf()
    assert stage_urdf() == stage_urdf(NOMINAL_KINEMATICS, NOMINAL_CAMERA, DRIVER_LIMITS)


def test_xacro_expands_to_the_shipped_urdf():
    shipped = (URDF_DIR / "xyt_stage.urdf").read_text(encoding="utf-8")
    assert _canonical(_expand_xacro()) == _canonical(shipped)
    assert _canonical(_expand_xacro(xacro_arguments())) == _canonical(shipped)


@pytest.mark.parametrize("seed", [7, 8])
def test_xacro_with_arguments_equals_stage_urdf(seed):
    rng = np.random.default_rng(seed)
    kin, cam = _random_kinematics(rng), _random_camera(rng)
    limits = JointLimits(-1e-3, 2e-3, -3e-3, 4e-3, -1.0, 2.0)
    kwargs = dict(velocities=(2e-3, 3e-3, 0.5), image_size=(640, 480))
    expected = stage_urdf(kin, cam, limits, **kwargs)
    expanded = _expand_xacro(xacro_arguments(kin, cam, limits, **kwargs))
    assert _canonical(expanded) == _canonical(expected)
    # and the comparison notices a difference
    other = stage_urdf(KinematicParameters(kin.gamma, kin.length * 1.001, kin.tau), cam, limits,
                       **kwargs)  # fmt: skip
    assert _canonical(expanded) != _canonical(other)


# -- the camera frame (eq. 8) -----------------------------------------------------------------


@pytest.mark.parametrize("seed", [None, 11, 12])
def test_camera_frame_and_lambda_give_robot_to_image(tmp_path, seed):
    rng = np.random.default_rng(seed)
    cam = PAPER_CAMERA if seed is None else _random_camera(rng)
    path = tmp_path / "stage.urdf"
    path.write_text(stage_urdf(None, cam))
    robot = _load(path)
    # lambda as stated by the URDF: the image field-of-view box is width x lambda wide.
    box = robot.link_map["camera_optical_frame"].visuals[0].geometry.box.size
    scale = float(box[0]) / IMAGE_SIZE[0]
    assert scale == pytest.approx(cam.scale, rel=1e-14)
    assert float(box[1]) / IMAGE_SIZE[1] == pytest.approx(cam.scale, rel=1e-14)
    camera_in_base = robot.get_transform("camera_optical_frame", "base_link")
    np.testing.assert_allclose(camera_in_base[:3, 2], [0, 0, -1], atol=1e-15)  # into the scene
    points = rng.uniform(-2e-3, 2e-3, (200, 2))
    homogeneous = np.column_stack([points, np.zeros(len(points)), np.ones(len(points))])
    in_camera = (np.linalg.inv(camera_in_base) @ homogeneous.T).T
    pixels = in_camera[:, :2] / scale
    np.testing.assert_allclose(pixels, robot_to_image(points, cam), rtol=0, atol=1e-9)
    np.testing.assert_allclose(in_camera[:, 2], 0.0, atol=1e-18)


# -- calibrations ------------------------------------------------------------------------------


def test_scale_only_calibration_gives_nominal_geometry_and_says_so(tmp_path):
    cal = Calibration(method="none", scale=0.95e-6)
    result = calibration_urdf(cal)
    assert result.kinematics == NOMINAL_KINEMATICS
    assert result.camera.scale == 0.95e-6  # the calibrated lambda is kept
    assert (result.camera.zeta, result.camera.u0) == (NOMINAL_CAMERA.zeta, NOMINAL_CAMERA.u0)
    no_kinematics = [n for n in result.notes if "no kinematics" in n]
    assert len(no_kinematics) == 1 and "nominal geometry" in no_kinematics[0]
    assert f"<!-- {no_kinematics[0]} -->" in result.xml
    path = tmp_path / "scale.urdf"
    path.write_text(result.xml)
    joints = _random_joints(np.random.default_rng(3), 20, DRIVER_LIMITS)
    assert _fk_errors(_load(path), joints, NOMINAL_KINEMATICS)[0] <= 1e-3 * NM


def test_self_calibration_keeps_its_geometry_with_a_nominal_image_frame():
    kin = KinematicParameters(-0.011, 91.0e-6, 4.2)
    cal = Calibration(method="self", gamma=kin.gamma, length=kin.length, tau=kin.tau, scale=1e-6)
    result = calibration_urdf(cal)
    assert result.kinematics == kin
    assert result.camera == CameraParameters(1e-6, PAPER_CAMERA.zeta, PAPER_CAMERA.u0,
                                             PAPER_CAMERA.v0)  # fmt: skip
    assert any("image frame" in n for n in result.notes)
    assert not any("no kinematics" in n for n in result.notes)
    assert result.xml == stage_urdf(kin, result.camera, comments=result.notes)


def test_no_calibration_is_nominal_with_a_note():
    result = calibration_urdf(None)
    assert (result.kinematics, result.camera) == (NOMINAL_KINEMATICS, NOMINAL_CAMERA)
    assert result.notes and "nominal" in result.notes[0]


def test_store_writes_the_urdf_beside_the_active_yaml(tmp_path):
    store = CalibrationStore(tmp_path)
    cal = _classical(_random_kinematics(np.random.default_rng(4)), PAPER_CAMERA)
    limits = JointLimits(-5e-3, 5e-3, -6e-3, 6e-3, -math.pi, math.pi)
    store.save(cal, limits)
    assert store.urdf_path.parent == store.active_path.parent
    assert store.urdf_path.read_text() == calibration_urdf(cal, limits).xml
    assert _load(store.urdf_path).joint_map["stage_y_joint"].limit.upper == 6e-3


@pytest.mark.parametrize(
    "kin, cam, limits, message",
    [
        (KinematicParameters(math.nan, 1e-4, 0.0), None, DRIVER_LIMITS, "gamma must be finite"),
        (None, CameraParameters(-1e-6, 0, 0, 0), DRIVER_LIMITS, "lambda"),
        (None, None, JointLimits(), "joint limit x_min must be finite"),
    ],
)
def test_bad_input_is_refused_with_its_name(kin, cam, limits, message):
    with pytest.raises(ValueError, match=message):
        stage_urdf(kin, cam, limits)


# -- self_calib export-urdf -------------------------------------------------------------------


@pytest.mark.ros
def test_urdfdom_parses_the_shipped_urdf():
    """urdfdom is the parser of robot_state_publisher (Debian: liburdfdom-tools)."""
    import shutil

    check_urdf = shutil.which("check_urdf")
    if check_urdf is None:
        pytest.skip("check_urdf (liburdfdom-tools) is not installed")
    done = subprocess.run(
        [check_urdf, str(URDF_DIR / "xyt_stage.urdf")], capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert "Successfully Parsed XML" in done.stdout and "root Link: base_link" in done.stdout
