"""Visual servo against a synthetic plant built from the kinematic model (eqs. 1, 8)."""

import math

import numpy as np
import pytest
from xyt_core.model.kinematics import (
    CameraParameters,
    KinematicParameters,
    robot_to_image,
    tool_tip_position,
)
from xyt_core.protocol.servo import (
    ServoConfig,
    ServoController,
    ServoFailed,
    ServoPhase,
    image_jacobian,
)

TRUE = KinematicParameters(gamma=-0.0096, length=86.9e-6, tau=4.310)
CAMERA = CameraParameters(scale=0.9379e-6, zeta=-0.025, u0=841.093, v0=157.548)
TARGET = (512.0, 384.0)
KNOWN = image_jacobian(CAMERA.scale, CAMERA.zeta)  # lambda, zeta known, gamma assumed 0


class Plant:
    """Stages + camera: joints move to the commanded target (with a small positioning
    error), the camera sees the true tool tip plus centroid noise."""

    def __init__(self, theta=0.0, noise_px=0.03, position_error_m=20e-9, seed=0, stuck=False):
        self.rng = np.random.default_rng(seed)
        self.x, self.y, self.theta = 200e-6, 150e-6, theta
        self.noise_px = noise_px
        self.position_error_m = position_error_m
        self.stuck = stuck
        self.moves = []

    def true_image(self):
        return robot_to_image(tool_tip_position(self.x, self.y, self.theta, TRUE), CAMERA)

    def measure(self):
        u, v = self.true_image() + self.rng.normal(0, self.noise_px, 2)
        return float(u), float(v), self.x, self.y

    def move(self, x, y):
        self.moves.append((x - self.x, y - self.y))
        if not self.stuck:
            err = self.rng.normal(0, self.position_error_m, 2)
            self.x, self.y = x + err[0], y + err[1]


def run(controller, plant):
    while True:
        step = controller.update(*plant.measure())
        if step.converged:
            return step
        plant.move(step.x, step.y)


def test_image_jacobian_is_the_derivative_of_eq_8():
    h = 1e-7
    jac = image_jacobian(CAMERA.scale, CAMERA.zeta, TRUE.gamma)

    def w(x, y):
        return robot_to_image(tool_tip_position(x, y, 0.3, TRUE), CAMERA)

    numeric = np.column_stack(
        [
            (w(1e-4 + h, 2e-4) - w(1e-4 - h, 2e-4)) / (2 * h),
            (w(1e-4, 2e-4 + h) - w(1e-4, 2e-4 - h)) / (2 * h),
        ]
    )
    np.testing.assert_allclose(jac, numeric, rtol=1e-6)
    # |dw| = |dX| / lambda: a pure X move of 1 um is 1.066 px.
    assert np.linalg.norm(jac[:, 0]) * 1e-6 == pytest.approx(1 / 0.9379)


def test_known_jacobian_converges_in_few_iterations():
    plant = Plant()
    ctl = ServoController(*TARGET, jacobian=KNOWN)
    step = run(ctl, plant)
    assert step.phase is ServoPhase.CONVERGED
    # ~300 px away: three max-length steps, then the damped Newton steps.
    assert step.iteration <= 6
    assert step.error_px <= ctl.config.tolerance_px
    assert np.linalg.norm(plant.true_image() - TARGET) < ctl.config.tolerance_px + 0.15


def test_unknown_jacobian_is_estimated_by_probes_and_broyden():
    plant = Plant(seed=1)
    ctl = ServoController(*TARGET)
    assert ctl.phase is ServoPhase.PROBE_X
    step = run(ctl, plant)
    assert step.converged
    assert step.iteration <= 8
    true_jac = image_jacobian(CAMERA.scale, CAMERA.zeta, TRUE.gamma)
    np.testing.assert_allclose(ctl.jacobian, true_jac, rtol=0, atol=0.02 * np.abs(true_jac).max())
    # The first two moves are the probes, one per axis.
    assert plant.moves[0] == pytest.approx((20e-6, 0.0), abs=1e-12)
    assert plant.moves[1][0] == pytest.approx(0.0, abs=1e-7)
    assert plant.moves[1][1] == pytest.approx(20e-6, abs=1e-7)


def test_jacobian_carries_over_to_the_next_theta():
    plant = Plant(seed=2)
    first = ServoController(*TARGET)
    run(first, plant)
    iterations = []
    for theta in np.radians([5, 10, 15, 20]):
        plant.theta = theta
        ctl = ServoController(*TARGET, jacobian=first.jacobian)
        step = run(ctl, plant)
        iterations.append(step.iteration)
        assert np.linalg.norm(plant.true_image() - TARGET) < 0.5
    assert max(iterations) <= 4


def test_wrong_jacobian_is_corrected_by_broyden():
    plant = Plant(seed=3)
    wrong = image_jacobian(1.25 * CAMERA.scale, CAMERA.zeta + math.radians(25))
    ctl = ServoController(*TARGET, jacobian=wrong)
    step = run(ctl, plant)
    assert step.converged
    assert step.iteration <= 12


def test_unaccounted_mirror_diverges():
    plant = Plant(seed=4)
    # Ignoring the reflection of eq. 8 (u axis flipped) drives the sphere away.
    mirrored = -image_jacobian(CAMERA.scale, CAMERA.zeta) @ np.diag([1.0, -1.0])
    ctl = ServoController(*TARGET, jacobian=mirrored, broyden=False)
    with pytest.raises(ServoFailed, match="diverging") as err:
        run(ctl, plant)
    assert err.value.error_px > 10


def test_stuck_stage_is_reported_after_the_probes():
    plant = Plant(stuck=True)
    ctl = ServoController(*TARGET)
    with pytest.raises(ServoFailed, match="probe move along X") as err:
        run(ctl, plant)
    assert err.value.iterations == 3


def test_noise_above_tolerance_ends_after_max_iterations():
    plant = Plant(noise_px=2.0, seed=5)
    config = ServoConfig(tolerance_px=0.05, max_iterations=10, divergence_ratio=1e6)
    ctl = ServoController(
        *TARGET, config=config, jacobian=image_jacobian(CAMERA.scale, CAMERA.zeta)
    )
    with pytest.raises(ServoFailed, match="did not converge in 10 iterations") as err:
        run(ctl, plant)
    assert err.value.iterations == 10


def test_steps_are_limited_to_max_step():
    plant = Plant(seed=6)
    plant.x += 600e-6  # sphere ~640 px from the target
    config = ServoConfig(max_step_m=50e-6, max_iterations=40)
    ctl = ServoController(
        *TARGET, config=config, jacobian=image_jacobian(CAMERA.scale, CAMERA.zeta)
    )
    step = run(ctl, plant)
    assert step.converged
    lengths = [math.hypot(*m) for m in plant.moves]
    assert max(lengths) <= 50e-6 + 1e-7
    distance = math.hypot(*np.sum(plant.moves, axis=0))
    assert step.iteration >= distance / 50e-6  # at least one measurement per max step


def test_already_on_target_needs_no_move():
    plant = Plant()
    u, v, _, _ = plant.measure()
    ctl = ServoController(u, v)
    step = ctl.update(u + 0.1, v, plant.x, plant.y)
    assert step.converged and step.iteration == 1
    assert (step.x, step.y) == (plant.x, plant.y)


def test_invalid_inputs_are_refused():
    with pytest.raises(ValueError, match="gain"):
        ServoConfig(gain=0)
    with pytest.raises(ValueError, match="singular"):
        ServoController(*TARGET, jacobian=np.ones((2, 2)))
    with pytest.raises(ValueError, match="scale"):
        image_jacobian(0.0, 0.0)
    ctl = ServoController(*TARGET)
    with pytest.raises(ValueError, match="non-finite"):
        ctl.update(math.nan, 1.0, 0.0, 0.0)


# -- servo residual correction ---------------------------------------------------------------


def _servoed_poses(residual_px=0.3, n=72, seed=3):
    """Joints that leave the tool tip within `residual_px` of TARGET, and the centroids."""
    from xyt_core.model.kinematics import joints_for_image_point

    rng = np.random.default_rng(seed)
    theta = np.radians(5.0 * np.arange(n))
    exact = np.array([joints_for_image_point(TARGET, t, TRUE, CAMERA) for t in theta])
    # stop short along the direction the tip moved in (the tangent of the circle), as
    # a servo approaching each pose from the last one does, plus a random part
    tangent = np.column_stack([-np.sin(theta), np.cos(theta)])
    offset = 0.5 * residual_px * tangent + rng.uniform(-0.5, 0.5, (n, 2)) * residual_px
    w = np.asarray(TARGET) + offset
    jac = image_jacobian(CAMERA.scale, CAMERA.zeta, TRUE.gamma)
    q = exact[:, :2] + np.linalg.solve(jac, offset.T).T
    return q[:, 0], q[:, 1], theta, w[:, 0], w[:, 1], exact


def test_servo_residual_correction_puts_every_pose_back_on_the_fixed_point():
    from xyt_core.protocol.servo import correct_servo_residuals

    x, y, theta, u, v, exact = _servoed_poses()
    assert np.max(np.abs(x - exact[:, 0])) > 1e-7  # 0.3 px is about 0.28 um
    # an approximate Jacobian (gamma unknown, zeta 1 % off) still corrects to ~1 nm
    approx = image_jacobian(CAMERA.scale, 1.01 * CAMERA.zeta)
    xc, yc = correct_servo_residuals(x, y, u, v, TARGET, approx)
    np.testing.assert_allclose(xc, exact[:, 0], atol=3e-9)
    np.testing.assert_allclose(yc, exact[:, 1], atol=3e-9)


def test_servo_residual_correction_removes_the_bias_of_stopping_short():
    from xyt_core.identification.solver import identify_self_calibration
    from xyt_core.protocol.servo import jacobian_to_text, servoed_joints

    x, y, theta, u, v, _ = _servoed_poses()
    raw = identify_self_calibration(x, y, theta, seed=0)
    meta = {
        "target_u_px": str(TARGET[0]),
        "target_v_px": str(TARGET[1]),
        "servo_jacobian_px_per_m": jacobian_to_text(image_jacobian(CAMERA.scale, CAMERA.zeta)),
    }
    xc, yc, how = servoed_joints(x, y, u, v, meta)
    assert "corrected" in how
    fixed = identify_self_calibration(xc, yc, theta, seed=0)
    # stopping half the tolerance short along the circle biases gamma and tau by
    # about 1e-3 rad; corrected (with gamma unknown in J) they are within 5e-5 rad
    assert abs(raw.parameters.tau - TRUE.tau) > 5e-4
    assert abs(raw.parameters.gamma - TRUE.gamma) > 5e-4
    assert abs(fixed.parameters.tau - TRUE.tau) < 5e-5
    assert abs(fixed.parameters.gamma - TRUE.gamma) < 5e-5
    assert abs(fixed.parameters.length - TRUE.length) < 1e-9


def test_servoed_joints_without_a_recorded_jacobian_are_left_alone_and_bad_ones_refused():
    from xyt_core.protocol.servo import jacobian_from_text, servoed_joints

    x, y, theta, u, v, _ = _servoed_poses(n=8)
    xs, ys, how = servoed_joints(x, y, u, v, {"target_u_px": "1", "target_v_px": "2"})
    assert np.array_equal(xs, x) and np.array_equal(ys, y) and how.startswith("none")
    with pytest.raises(ValueError, match="four finite numbers"):
        jacobian_from_text("1 2 3")
    with pytest.raises(ValueError, match="singular"):
        jacobian_from_text("1 1 1 1")
    with pytest.raises(ValueError, match="servo target"):
        servoed_joints(x, y, u, v, {"servo_jacobian_px_per_m": "1e6 0 0 1e6"})
    bad_u = u.copy()
    bad_u[2] = np.nan
    with pytest.raises(ValueError, match="finite centroid"):
        servoed_joints(x, y, bad_u, v, {"target_u_px": "1", "target_v_px": "2",
                                        "servo_jacobian_px_per_m": "1e6 0 0 1e6"})  # fmt: skip


def test_pose_predictor_learns_what_the_prior_gets_wrong():
    from xyt_core.model.kinematics import joints_for_image_point
    from xyt_core.protocol.servo import PosePredictor

    # a nominal prior: L 6 um short, tau 0.1 rad off, the image origin 5 px off
    prior = KinematicParameters(gamma=0.0, length=80e-6, tau=4.41)
    camera = CameraParameters(CAMERA.scale, CAMERA.zeta, CAMERA.u0 + 5.0, CAMERA.v0)
    predictor = PosePredictor(prior, camera, *TARGET)

    def truth(theta):
        return np.array(joints_for_image_point(TARGET, theta, TRUE, CAMERA))

    first = np.linalg.norm(np.array(predictor.predict(0.3)) - truth(0.3))
    assert first > 5e-6  # the prior alone is micrometres off
    for theta in np.radians([0.0, 5.0, 10.0, 15.0]):
        predictor.learn(theta, *truth(theta))
    # a short span: a straight line to the next pose, 5 deg on (<< the 1 px acceptance)
    err = np.linalg.norm(np.array(predictor.predict(math.radians(20.0))) - truth(math.radians(20)))
    assert err < 0.3e-6
    for theta in np.radians(np.arange(20.0, 95.0, 5.0)):
        predictor.learn(theta, *truth(theta))
    # 90 deg covered: the harmonic fit, exact anywhere on the circle
    for theta in np.radians([95.0, 200.0, 300.0]):
        err = np.linalg.norm(np.array(predictor.predict(theta)) - truth(theta))
        assert err < 1e-9, math.degrees(theta)
    np.testing.assert_allclose(
        predictor.jacobian, image_jacobian(camera.scale, camera.zeta, prior.gamma)
    )
    with pytest.raises(ValueError, match="non-finite"):
        predictor.learn(0.0, math.nan, 0.0)
