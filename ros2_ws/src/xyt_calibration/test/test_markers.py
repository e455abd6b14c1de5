"""The marker module (plain data, no graph): geometry against known truth, and the message."""

from __future__ import annotations

import math

import numpy as np
import pytest
from xyt_calibration.markers import (
    MarkerSpec,
    MarkerState,
    ValidationMarkerPoint,
    circle,
    rotation_centres,
    self_calibration_specs,
    to_marker_array,
    tool_tip_specs,
    validation_points_in_base,
    validation_specs,
)
from xyt_core.model.iso9283 import iso9283_summary
from xyt_core.model.kinematics import (
    image_to_robot,
    joints_for_tool_tip,
    robot_to_image,
    tool_tip_position,
)
from xyt_core.model.paper import PAPER_CAMERA, PAPER_SELF_CALIBRATION


def _by_ns(specs):
    return {(s.ns, s.id): s for s in specs}


def test_circle_is_closed_and_has_the_radius():
    ring = circle((1e-4, -2e-4), 50e-6, segments=36)
    assert ring.shape == (37, 2)
    assert np.array_equal(ring[0], ring[-1])
    r = np.hypot(ring[:, 0] - 1e-4, ring[:, 1] + 2e-4)
    assert r == pytest.approx(50e-6, rel=1e-12)


def test_rotation_centres_lie_at_L_from_the_servoed_tool_tip():
    """Servoing the tool tip to a fixed point puts the Θ rotation centre on a circle of
    radius L about it (eq. 1): the self-calibration circle."""
    params = PAPER_SELF_CALIBRATION
    fixed = np.array([310e-6, 220e-6])
    thetas = np.radians(np.arange(0, 360, 30.0))
    x, y = joints_for_tool_tip(fixed, thetas, params)
    centres = rotation_centres(x, y, params.gamma)
    d = np.hypot(*(centres - fixed).T)
    assert d == pytest.approx(params.length, abs=1e-15)
    # with L = 0 the chain's tool tip is the rotation centre
    zero = type(params)(params.gamma, 0.0, params.tau)
    assert centres == pytest.approx(tool_tip_position(x, y, thetas, zero), abs=1e-18)


def test_tool_tip_specs_skip_unknown_values():
    specs = _by_ns(tool_tip_specs((1e-6, 2e-6), None))
    assert set(specs) == {("tool_tip/measured", 0)}
    assert specs["tool_tip/measured", 0].points == ((1e-6, 2e-6, 0.0),)
    assert tool_tip_specs((math.nan, 0.0), (math.inf, 0.0)) == []
    assert len(tool_tip_specs((0.0, 0.0), (1e-6, 0.0))) == 2


def test_self_calibration_specs_collected_then_fitted():
    centres = np.array([[1e-6, 2e-6], [3e-6, math.nan], [5e-6, 6e-6]])
    only = _by_ns(self_calibration_specs(centres))
    assert set(only) == {("self_calibration/collected", 0)}
    assert only["self_calibration/collected", 0].points == ((1e-6, 2e-6, 0.0), (5e-6, 6e-6, 0.0))
    fitted = _by_ns(self_calibration_specs(centres, ((10e-6, 20e-6), 40e-6)))
    ring = np.array(fitted["self_calibration/fitted", 0].points)
    assert np.hypot(ring[:, 0] - 10e-6, ring[:, 1] - 20e-6) == pytest.approx(40e-6, rel=1e-12)
    assert fitted["self_calibration/centre", 0].points == ((10e-6, 20e-6, 0.0),)
    # a radius that is no radius draws no circle
    assert ("self_calibration/fitted", 0) not in _by_ns(
        self_calibration_specs(centres, ((0.0, 0.0), math.nan))
    )


def _iso_points(frame_points, rng, spread):
    attained = [p + rng.normal(0.0, spread, (5, 2)) for p in frame_points]
    return iso9283_summary(np.array(frame_points), attained).points


def test_validation_points_in_the_image_are_mapped_to_metres():
    rng = np.random.default_rng(7)
    camera = PAPER_CAMERA
    robot = [np.array([200e-6, 150e-6]), np.array([-100e-6, 50e-6])]
    pixels = [robot_to_image(p, camera) for p in robot]
    iso_px = _iso_points(pixels, rng, 0.4)
    base = validation_points_in_base(iso_px, "image", camera)
    for p_px, p_m, target in zip(iso_px, base, robot, strict=True):
        assert p_m.target == pytest.approx(tuple(target), abs=1e-12)
        assert p_m.barycentre == pytest.approx(
            tuple(image_to_robot(p_px.barycentre, camera)), abs=1e-15
        )
        # lengths scale by lambda (R is orthogonal): AP is still |barycentre - target|
        assert p_m.ap == pytest.approx(p_px.ap * camera.scale, rel=1e-12)
        assert p_m.ap == pytest.approx(math.dist(p_m.barycentre, p_m.target), rel=1e-9)
        assert p_m.rp == pytest.approx(p_px.rp * camera.scale, rel=1e-12)
        assert len(p_m.attained) == 5
    iso_m = _iso_points(robot, rng, 0.1e-6)
    same = validation_points_in_base(iso_m, "robot")
    assert same[0].ap == pytest.approx(iso_m[0].ap) and same[0].target == tuple(robot[0])
    with pytest.raises(ValueError, match="frame"):
        validation_points_in_base(iso_m, "camera")
    with pytest.raises(ValueError, match="camera model"):
        validation_points_in_base(iso_px, "image")


def test_validation_specs_draw_accuracy_and_repeatability_circles():
    point = ValidationMarkerPoint(
        target=(0.0, 0.0), barycentre=(3e-6, 4e-6), attained=((3e-6, 4e-6),), ap=5e-6, rp=1e-6
    )
    specs = _by_ns(validation_specs([point, point]))
    assert {ns for ns, _ in specs} == {
        "validation/target",
        "validation/attained",
        "validation/accuracy",
        "validation/repeatability",
        "validation/label",
    }
    assert ("validation/target", 1) in specs
    ap = np.array(specs["validation/accuracy", 0].points)[:, :2]
    assert np.hypot(*ap.T) == pytest.approx(5e-6)  # about the target, through the barycentre
    rp = np.array(specs["validation/repeatability", 0].points)[:, :2]
    assert np.hypot(*(rp - (3e-6, 4e-6)).T) == pytest.approx(1e-6)
    assert specs["validation/label", 0].text == "P1: AP 5.00 um, RP 1.00 um"


def test_state_collects_a_self_calibration_and_forgets_it_on_the_next():
    state = MarkerState()
    state.set_tool_tip((1e-6, 0.0), (1.1e-6, 0.0))
    state.start_self_calibration(gamma=0.0)
    state.add_self_pose(100e-6, 200e-6)
    state.add_self_pose(110e-6, 190e-6)
    specs = _by_ns(state.specs())
    assert specs["self_calibration/collected", 0].points == (
        (100e-6, 200e-6, 0.0),
        (110e-6, 190e-6, 0.0),
    )
    assert ("tool_tip/predicted", 0) in specs
    gamma = 0.01
    state.set_fitted((0.0, 0.0), 250e-6, gamma)  # points redrawn with the identified gamma
    pts = np.array(_by_ns(state.specs())["self_calibration/collected", 0].points)[:, :2]
    assert pts == pytest.approx(rotation_centres([100e-6, 110e-6], [200e-6, 190e-6], gamma))
    state.start_self_calibration()
    names = {ns for ns, _ in _by_ns(state.specs())}
    assert not any(ns.startswith("self_calibration/") for ns in names)


def test_marker_spec_refuses_an_unknown_kind():
    with pytest.raises(ValueError, match="kind"):
        MarkerSpec("x", 0, "arrow", ((0.0, 0.0, 0.0),), (1.0, 1.0, 1.0), (1, 1, 1, 1))


def test_marker_array_message():
    pytest.importorskip("visualization_msgs", reason="needs the ROS message packages")
    from builtin_interfaces.msg import Time
    from visualization_msgs.msg import Marker

    specs = tool_tip_specs((1e-6, 2e-6), None) + self_calibration_specs(
        np.array([[1e-6, 2e-6], [3e-6, 4e-6]]), ((2e-6, 3e-6), 1e-6)
    )
    msg = to_marker_array(specs, Time(sec=12, nanosec=5))
    assert msg.markers[0].action == Marker.DELETEALL
    markers = {m.ns: m for m in msg.markers[1:]}
    assert all(m.header.frame_id == "base_link" and m.header.stamp.sec == 12 for m in msg.markers)
    tip = markers["tool_tip/measured"]
    assert tip.type == Marker.SPHERE and (tip.pose.position.x, tip.pose.position.y) == (1e-6, 2e-6)
    collected = markers["self_calibration/collected"]
    assert collected.type == Marker.POINTS
    assert [(p.x, p.y) for p in collected.points] == [(1e-6, 2e-6), (3e-6, 4e-6)]
    assert markers["self_calibration/fitted"].type == Marker.LINE_STRIP
    assert all(m.action == Marker.ADD and m.pose.orientation.w == 1.0 for m in msg.markers[1:])
