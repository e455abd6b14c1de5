"""Kinematic model: DH chain vs closed form, inverse kinematics, eq. 8, eq. 7."""

import math

import numpy as np
import pytest
from xyt_core.model.kinematics import (
    CameraParameters,
    JointLimits,
    KinematicParameters,
    UnreachableError,
    image_rotation,
    image_to_robot,
    joints_for_image_point,
    joints_for_tool_tip,
    robot_to_image,
    scale_factor,
    scale_factor_per_axis,
    tool_tip_joint_jacobian,
    tool_tip_parameter_jacobian,
    tool_tip_position,
    tool_tip_position_dh,
    tool_tip_transform_dh,
)
from xyt_core.model.paper import PAPER_CAMERA, PAPER_CLASSICAL_KINEMATICS, PAPER_SELF_CALIBRATION

RNG = np.random.default_rng(1234)


def random_params(n):
    return [
        KinematicParameters(
            RNG.uniform(-0.1, 0.1), RNG.uniform(0.0, 500e-6), RNG.uniform(-np.pi, 3 * np.pi)
        )
        for _ in range(n)
    ]


def test_paper_constants():
    assert PAPER_SELF_CALIBRATION == KinematicParameters(-0.0096, 86.9e-6, 4.310)
    assert PAPER_CLASSICAL_KINEMATICS == KinematicParameters(-0.006, 17.027e-6, 2.530)
    assert PAPER_CAMERA == CameraParameters(0.9379e-6, -0.025, 841.093, 157.548)


def test_dh_chain_equals_closed_form_on_random_joints_and_parameters():
    for params in random_params(50):
        x, y = RNG.uniform(-10e-3, 10e-3, size=2)
        theta = RNG.uniform(-2 * np.pi, 2 * np.pi)
        t = tool_tip_transform_dh(x, y, theta, params)
        np.testing.assert_allclose(
            t[:2, 3], tool_tip_position(x, y, theta, params), rtol=0, atol=1e-15
        )
        np.testing.assert_allclose(tool_tip_position_dh(x, y, theta, params), t[:2, 3])
        assert abs(t[2, 3]) < 1e-15  # planar: the tool tip stays in the robot x-y plane
        # the tool frame is a rotation about z by Θ − γ + τ
        phi = theta - params.gamma + params.tau
        np.testing.assert_allclose(
            t[:3, :3],
            [[math.cos(phi), -math.sin(phi), 0], [math.sin(phi), math.cos(phi), 0], [0, 0, 1]],
            atol=1e-12,
        )
        np.testing.assert_allclose(t[3], [0, 0, 0, 1])


def test_closed_form_by_hand():
    # γ = 0, τ = 0, Θ = π/2: x_R = X, y_R = Y + L
    p = tool_tip_position(1e-3, 2e-3, math.pi / 2, KinematicParameters(0.0, 1e-4, 0.0))
    np.testing.assert_allclose(p, [1e-3, 2.1e-3], atol=1e-18)
    # the Y axis is tilted by γ towards +x
    p = tool_tip_position(0.0, 1.0, 0.0, KinematicParameters(0.1, 0.0, 0.0))
    np.testing.assert_allclose(p, [math.sin(0.1), math.cos(0.1)])


def test_broadcast_over_joints_and_population():
    x = RNG.uniform(0, 1e-3, 7)
    y = RNG.uniform(0, 1e-3, 7)
    theta = RNG.uniform(0, 6, 7)
    pop = random_params(5)
    stacked = KinematicParameters(
        np.array([p.gamma for p in pop])[:, None],
        np.array([p.length for p in pop])[:, None],
        np.array([p.tau for p in pop])[:, None],
    )
    out = tool_tip_position(x, y, theta, stacked)
    assert out.shape == (5, 7, 2)
    for s, params in enumerate(pop):
        np.testing.assert_allclose(out[s], tool_tip_position(x, y, theta, params))
    assert tool_tip_position(0.0, 0.0, 0.0, pop[0]).shape == (2,)


def test_jacobians_match_finite_differences():
    params = PAPER_SELF_CALIBRATION
    x, y, theta = np.array([1e-4, 3e-4]), np.array([2e-4, -1e-4]), np.array([0.3, 4.0])
    jp = tool_tip_parameter_jacobian(x, y, theta, params)
    jq = tool_tip_joint_jacobian(x, y, theta, params)
    base = np.array([params.gamma, params.length, params.tau])
    steps = np.array([1e-7, 1e-10, 1e-7])
    for k in range(3):
        hi, lo = base.copy(), base.copy()
        hi[k] += steps[k]
        lo[k] -= steps[k]
        fd = (
            tool_tip_position(x, y, theta, KinematicParameters(*hi))
            - tool_tip_position(x, y, theta, KinematicParameters(*lo))
        ) / (2 * steps[k])
        np.testing.assert_allclose(jp[..., k], fd, rtol=1e-6, atol=1e-12)
    for k, h in enumerate((1e-9, 1e-9, 1e-7)):
        q = [x, y, theta]
        qp = [v + (h if i == k else 0) for i, v in enumerate(q)]
        qm = [v - (h if i == k else 0) for i, v in enumerate(q)]
        fd = (tool_tip_position(*qp, params) - tool_tip_position(*qm, params)) / (2 * h)
        np.testing.assert_allclose(jq[..., k], fd, rtol=1e-6, atol=1e-12)


def test_inverse_kinematics_round_trip():
    for params in random_params(20):
        p = RNG.uniform(-1e-3, 1e-3, size=2)
        theta = RNG.uniform(0, 2 * np.pi)
        x, y = joints_for_tool_tip(p, theta, params)
        assert isinstance(x, float) and isinstance(y, float)
        np.testing.assert_allclose(tool_tip_position(x, y, theta, params), p, atol=1e-15)
    # arrays
    pts = RNG.uniform(0, 1e-3, size=(10, 2))
    th = np.linspace(0, 6, 10)
    x, y = joints_for_tool_tip(pts, th, PAPER_SELF_CALIBRATION)
    np.testing.assert_allclose(tool_tip_position(x, y, th, PAPER_SELF_CALIBRATION), pts, atol=1e-15)


def test_inverse_kinematics_limits_name_the_joint():
    limits = JointLimits(0.0, 1e-3, 0.0, 1e-3, -math.pi, math.pi)
    params = KinematicParameters(0.0, 0.0, 0.0)
    assert joints_for_tool_tip((5e-4, 5e-4), 0.0, params, limits) == pytest.approx((5e-4, 5e-4))
    with pytest.raises(UnreachableError, match=r"X joint 1200\.000 um .* above its upper limit"):
        joints_for_tool_tip((1.2e-3, 5e-4), 0.0, params, limits)
    with pytest.raises(UnreachableError, match=r"Y joint -1\.000 um .*below its lower limit"):
        joints_for_tool_tip((5e-4, -1e-6), 0.0, params, limits)
    with pytest.raises(UnreachableError, match=r"Theta joint 200\.0000 deg .*180\.0000 deg"):
        joints_for_tool_tip((5e-4, 5e-4), math.radians(200), params, limits)
    assert issubclass(UnreachableError, ValueError)


def test_joint_limits_contains_and_validation():
    limits = JointLimits(x_min=0.0, x_max=1.0)
    assert limits.contains(0.5, -100.0, 1e9)
    assert not limits.contains(1.5, 0.0, 0.0)
    np.testing.assert_array_equal(limits.contains(np.array([0.5, 2.0]), 0.0, 0.0), [True, False])
    with pytest.raises(ValueError, match="x_min"):
        JointLimits(x_min=1.0, x_max=0.0)


def test_image_transform_round_trip_and_reflection():
    for zeta in (-0.025, 0.0, 1.0, math.pi - 0.1):
        cam = CameraParameters(0.9379e-6, zeta, 841.093, 157.548)
        p = RNG.uniform(-1e-3, 1e-3, size=(20, 2))
        np.testing.assert_allclose(image_to_robot(robot_to_image(p, cam), cam), p, atol=1e-16)
        r = image_rotation(zeta)
        np.testing.assert_allclose(r @ r, np.eye(2), atol=1e-15)  # reflection: R⁻¹ = R
        assert np.linalg.det(r) == pytest.approx(-1.0)
        np.testing.assert_allclose(robot_to_image(p, cam), p @ r.T / cam.scale + [cam.u0, cam.v0])


def test_eq8_by_hand():
    cam = CameraParameters(1e-6, 0.0, 100.0, 50.0)
    # ζ = 0: u = −x/λ + u0, v = y/λ + v0 (the image x axis is mirrored)
    np.testing.assert_allclose(robot_to_image(np.array([1e-5, 2e-5]), cam), [90.0, 70.0])
    np.testing.assert_allclose(robot_to_image(np.zeros(2), PAPER_CAMERA), [841.093, 157.548])


def test_joints_for_image_point():
    w = np.array([512.0, 384.0])
    x, y = joints_for_image_point(w, 1.0, PAPER_SELF_CALIBRATION, PAPER_CAMERA)
    back = robot_to_image(tool_tip_position(x, y, 1.0, PAPER_SELF_CALIBRATION), PAPER_CAMERA)
    np.testing.assert_allclose(back, w, atol=1e-9)


def test_scale_factor_eq7():
    lam = 0.9379e-6
    cam = CameraParameters(lam, -0.025, 0, 0)
    # a rectangular path repeated 5 times: +X, +Y, −X, −Y
    sides = np.array([[200e-6, 0], [0, 150e-6], [-200e-6, 0], [0, -150e-6]] * 5)
    gamma = -0.0096
    robot = np.column_stack(
        [sides[:, 0] + sides[:, 1] * math.sin(gamma), sides[:, 1] * math.cos(gamma)]
    )
    pixels = robot_to_image(robot, cam)  # offsets cancel in increments
    assert scale_factor(sides, pixels) == pytest.approx(lam, rel=1e-12)
    sf = scale_factor_per_axis(sides, pixels)
    assert sf.scale == pytest.approx(lam, rel=1e-12)
    assert sf.scale_x == pytest.approx(lam, rel=1e-12)
    assert sf.scale_y == pytest.approx(lam, rel=1e-12)
    assert (sf.n_x, sf.n_y) == (10, 10)
    assert sf.scale_std == pytest.approx(0.0, abs=1e-18)
    # per-axis values differ when the axes' pixel sizes differ (noisy y increments)
    noisy = pixels.copy()
    noisy[1::2] *= 1.01
    sf = scale_factor_per_axis(sides, noisy)
    assert sf.scale_y == pytest.approx(lam / 1.01, rel=1e-12)
    assert sf.scale_x == pytest.approx(lam, rel=1e-12)
    assert sf.scale_std > 0


def test_scale_factor_bad_input():
    with pytest.raises(ValueError, match="non-zero image motion"):
        scale_factor(np.ones(3), np.zeros(3))
    with pytest.raises(ValueError, match="3 joint increments but 2"):
        scale_factor(np.ones(3), np.ones(2))
    with pytest.raises(ValueError, match="increment 1 has no image motion"):
        scale_factor_per_axis(np.ones((2, 2)), np.array([[1.0, 0.0], [0.0, 0.0]]))
