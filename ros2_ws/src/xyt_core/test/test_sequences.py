"""Planned paths: scale rectangle (eq. 7), self / classical poses, ISO 9283 plan, robot frame."""

import math

import numpy as np
import pytest
from xyt_core.model.kinematics import (
    CameraParameters,
    KinematicParameters,
    robot_to_image,
    tool_tip_position,
)
from xyt_core.model.paper import PAPER_CLASSICAL_POINTS_PX, PAPER_SELF_POINTS_M
from xyt_core.protocol.sequences import (
    RobotFrameProbe,
    ScalePath,
    ValidationPlan,
    classical_poses,
    locate_robot_frame,
    scale_from_path,
    scale_increments,
    self_calibration_poses,
)

TRUE = KinematicParameters(gamma=-0.0096, length=86.9e-6, tau=4.310)
CAMERA = CameraParameters(scale=0.9379e-6, zeta=-0.025, u0=841.093, v0=157.548)


def image_of(x, y, theta, params=TRUE, camera=CAMERA):
    return robot_to_image(tool_tip_position(x, y, theta, params), camera)


def test_scale_path_is_a_closed_rectangle_tracked_five_times():
    path = ScalePath.centred(300e-6, 200e-6, width=300e-6, height=200e-6, theta=0.2)
    poses = path.poses()
    assert len(poses) == len(path) == 21
    assert (poses[0].x, poses[0].y) == pytest.approx((150e-6, 100e-6))
    assert (poses[2].x, poses[2].y) == pytest.approx((450e-6, 300e-6))
    assert (poses[-1].x, poses[-1].y) == (poses[0].x, poses[0].y)
    assert {p.theta for p in poses} == {0.2}
    assert [p.cycle for p in poses[:5]] == [0, 0, 0, 0, 1]
    dq, dw = scale_increments([(p.x, p.y) for p in poses], np.zeros((21, 2)))
    assert dq.shape == (20, 2)
    # Every side is tracked five times: 10 along X, 10 along Y.
    assert np.sum(np.abs(dq[:, 0]) > 0) == 10 and np.sum(np.abs(dq[:, 1]) > 0) == 10
    assert np.abs(dq).sum() == pytest.approx(5 * 2 * (300e-6 + 200e-6))


def test_scale_from_path_recovers_lambda_despite_gamma_and_zeta():
    camera = CameraParameters(scale=0.9379e-6, zeta=0.3, u0=500.0, v0=400.0)
    params = KinematicParameters(gamma=0.02, length=86.9e-6, tau=1.0)
    path = ScalePath.centred(0.0, 0.0, theta=0.7)
    q = np.array([(p.x, p.y) for p in path.poses()])
    w = image_of(q[:, 0], q[:, 1], 0.7, params, camera)
    result = scale_from_path(q, w)
    assert result.scale == pytest.approx(0.9379e-6, rel=1e-12)
    assert result.scale_x == pytest.approx(0.9379e-6, rel=1e-12)
    assert result.scale_y == pytest.approx(0.9379e-6, rel=1e-12)
    assert result.n_x == result.n_y == 10


def test_scale_increments_refuse_mismatched_samples():
    with pytest.raises(ValueError, match="matching"):
        scale_increments(np.zeros((5, 2)), np.zeros((4, 2)))
    with pytest.raises(ValueError, match="at least 2"):
        scale_increments(np.zeros((1, 2)), np.zeros((1, 2)))
    with pytest.raises(ValueError, match="repetitions"):
        ScalePath(0.0, 0.0, repetitions=0)


def test_self_calibration_poses_are_72_steps_of_5_degrees():
    thetas = self_calibration_poses()
    assert thetas.size == 72
    assert np.degrees(np.diff(thetas)) == pytest.approx(np.full(71, 5.0))
    assert thetas[0] == 0.0
    assert self_calibration_poses(10, math.radians(10), 0.5)[-1] == pytest.approx(
        0.5 + math.radians(90)
    )


def test_classical_poses_are_five_squares_with_theta_varied():
    poses = classical_poses()
    assert len(poses) == 1081
    squares = sorted({p.pose for p in poses})
    assert squares == [0, 1, 2, 3, 4]
    thetas = [next(p.theta for p in poses if p.pose == k) for k in squares]
    assert len(set(thetas)) == 5
    first = [p for p in poses if p.pose == 0]
    assert [p.cycle for p in first] == list(range(len(first)))
    xs = np.array([p.x for p in first])
    assert xs.max() - xs.min() == pytest.approx(300e-6)
    # The same measurements as the science core's trajectory, in a +X / +Y order.
    plain = classical_poses(monotone=False)
    assert sorted((p.x, p.y, p.theta) for p in poses) == sorted((p.x, p.y, p.theta) for p in plain)
    for k in squares:
        q = np.array([(p.x, p.y) for p in poses if p.pose == k])
        d = np.diff(q, axis=0)
        backwards = np.sum((d[:, 0] < -1e-12) | (d[:, 1] < -1e-12))
        assert backwards == 2  # top side start, left side start


def test_paper_validation_plans_follow_table_iv():
    self_plan = ValidationPlan.paper("self")
    assert self_plan.frame == "robot"
    assert self_plan.points[0] == pytest.approx((200e-6, 150e-6))
    assert self_plan.points == PAPER_SELF_POINTS_M
    classical = ValidationPlan.paper("classical", cycles=3)
    assert classical.frame == "image"
    assert classical.points[3] == (660.0, 230.0)
    assert classical.points == PAPER_CLASSICAL_POINTS_PX
    moves = list(classical.moves())
    assert len(moves) == 2 * 3 * 5 and classical.measurements == 15
    assert [(m.point, m.approach) for m in moves[:4]] == [
        (0, True),
        (0, False),
        (1, True),
        (1, False),
    ]
    assert moves[-1].cycle == 2 and moves[-1].point == 4 and not moves[-1].approach
    # Every point approached from the same side: a fixed joint offset.
    assert self_plan.approach_joints(1e-4, 2e-4) == pytest.approx((0.7e-4, 1.7e-4))
    with pytest.raises(ValueError, match="frame"):
        ValidationPlan("world", ((0.0, 0.0),))
    with pytest.raises(ValueError, match="model"):
        ValidationPlan.paper("both")


@pytest.mark.parametrize("dx", [200e-6, -150e-6])
def test_robot_frame_located_from_the_rotation_centre(dx):
    probe = RobotFrameProbe(x=250e-6, y=180e-6, dx=dx)
    w = np.array([image_of(p.x, p.y, p.theta) for p in probe.poses()])
    found = locate_robot_frame(probe, w, gamma=TRUE.gamma, scale=CAMERA.scale)
    assert found.zeta == pytest.approx(CAMERA.zeta, abs=1e-12)
    assert found.u0 == pytest.approx(CAMERA.u0, abs=1e-9)
    assert found.v0 == pytest.approx(CAMERA.v0, abs=1e-9)
    # The rotation centre is the image of the robot-frame point (X + Y sin g, Y cos g).
    centre = robot_to_image(
        np.array([probe.x + probe.y * math.sin(TRUE.gamma), probe.y * math.cos(TRUE.gamma)]),
        CAMERA,
    )
    assert (found.centre_u, found.centre_v) == pytest.approx(tuple(centre), abs=1e-9)
    # Without a given scale, lambda comes from the X move.
    free = locate_robot_frame(probe, w, gamma=TRUE.gamma)
    assert free.scale == pytest.approx(CAMERA.scale, rel=1e-12)


def test_robot_frame_needs_four_images_and_an_x_move():
    probe = RobotFrameProbe(x=0.0, y=0.0)
    with pytest.raises(ValueError, match="4 finite"):
        locate_robot_frame(probe, np.zeros((3, 2)), gamma=0.0)
    with pytest.raises(ValueError, match="did not move"):
        locate_robot_frame(probe, np.ones((4, 2)), gamma=0.0)
