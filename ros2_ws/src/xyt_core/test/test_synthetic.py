"""Synthetic datasets and trajectories: geometry, noise model, image bounds, CRB."""

import math

import numpy as np
import pytest
from xyt_core.model.kinematics import robot_to_image, tool_tip_position
from xyt_core.model.paper import (
    IMAGE_CENTRE_PX,
    IMAGE_HEIGHT_PX,
    IMAGE_WIDTH_PX,
    PAPER_CAMERA,
    PAPER_CLASSICAL_KINEMATICS,
    PAPER_SELF_CALIBRATION,
    SPHERE_DIAMETER_M,
)
from xyt_core.protocol.synthetic import (
    NO_NOISE,
    NoiseModel,
    classical_dataset,
    classical_trajectory,
    self_calibration_dataset,
    self_calibration_thetas,
)


def test_self_calibration_thetas():
    t = self_calibration_thetas()
    assert t.size == 72
    np.testing.assert_allclose(np.diff(t), math.radians(5))
    assert t[0] == 0.0 and t[-1] == pytest.approx(math.radians(355))
    np.testing.assert_allclose(self_calibration_thetas(3, 0.1, 1.0), [1.0, 1.1, 1.2])


def test_classical_trajectory_five_squares():
    x, y, theta = classical_trajectory()
    assert x.size == y.size == theta.size == 1081
    values = np.unique(theta)
    np.testing.assert_allclose(values, 2 * np.pi * np.arange(5) / 5)
    sides = []
    for v in values:
        on = theta == v
        sides.append(np.ptp(x[on]))
        assert np.ptp(x[on]) == pytest.approx(np.ptp(y[on]))
        assert np.mean([x[on].min(), x[on].max()]) == pytest.approx(300e-6)
    np.testing.assert_allclose(sides, [300e-6, 240e-6, 180e-6, 120e-6, 60e-6], rtol=1e-12)
    # consecutive targets on one square are at most one step apart (no jumps)
    on = theta == 0
    steps = np.hypot(np.diff(x[on]), np.diff(y[on]))
    assert steps.max() == pytest.approx(4 * 300e-6 / on.sum(), rel=1e-6)
    with pytest.raises(ValueError, match="theta_values"):
        classical_trajectory(theta_values=[0.0, 1.0])


@pytest.mark.parametrize("params", [PAPER_SELF_CALIBRATION, PAPER_CLASSICAL_KINEMATICS])
def test_defaults_keep_the_sphere_inside_the_image(params):
    radius = SPHERE_DIAMETER_M / 2 / PAPER_CAMERA.scale
    assert radius == pytest.approx(107.1, abs=0.1)
    for d in (classical_dataset(params), self_calibration_dataset(params)):
        assert d.u.min() - radius >= 0 and d.u.max() + radius <= IMAGE_WIDTH_PX - 1
        assert d.v.min() - radius >= 0 and d.v.max() + radius <= IMAGE_HEIGHT_PX - 1


def test_self_calibration_dataset_without_noise_is_exact():
    d = self_calibration_dataset(noise=NO_NOISE)
    w = robot_to_image(tool_tip_position(d.x, d.y, d.theta, d.params), d.camera)
    np.testing.assert_allclose(w, np.tile(IMAGE_CENTRE_PX, (72, 1)), atol=1e-9)
    assert np.all(d.servo_error == 0)


def test_self_calibration_noise_model():
    noise = NoiseModel(joint_sigma_m=0.0, theta_sigma_rad=0.0, centroid_sigma_px=0.0,
                       servo_tolerance_px=2.0)  # fmt: skip
    d = self_calibration_dataset(noise=noise, thetas=np.zeros(2000), seed=5)
    assert d.servo_error.max() <= 2.0
    # uniform in the disc: E[r²] = R²/2
    assert np.mean(d.servo_error**2) == pytest.approx(2.0, rel=0.05)
    # the recorded centroid is the servo's measurement; the true tool tip is there too
    # when there is no centroid noise
    w = robot_to_image(tool_tip_position(d.x, d.y, d.theta, d.params), d.camera)
    np.testing.assert_allclose(w, np.column_stack([d.u, d.v]), atol=1e-9)
    d = self_calibration_dataset(
        noise=NoiseModel(1e-6, 0.0, 0.0, 0.0), thetas=np.zeros(2000), seed=5
    )
    assert np.std(d.x - d.true_x) == pytest.approx(1e-6, rel=0.05)


def test_classical_dataset_noise():
    d = classical_dataset(noise=NoiseModel(0.0, 0.0, 0.3, 0.0), seed=2)
    assert np.std(d.u - d.true_u) == pytest.approx(0.3, rel=0.1)
    assert np.all(np.isnan(d.servo_error))
    np.testing.assert_array_equal(d.x, d.true_x)
    d = classical_dataset(noise=NO_NOISE)
    w = robot_to_image(tool_tip_position(d.x, d.y, d.theta, d.params), d.camera)
    np.testing.assert_allclose(w, np.column_stack([d.u, d.v]), atol=1e-9)


def test_crb_scales_with_noise_and_is_positive_definite():
    d = self_calibration_dataset()
    cov = d.crb_covariance()
    assert cov.shape == (3, 3)
    assert np.all(np.linalg.eigvalsh(cov) > 0)
    # same seed, half the noise: the bound halves (the design moves by the servo error only)
    half = self_calibration_dataset(noise=NoiseModel(25e-9, 2.5e-6, 0.05, 0.25)).crb_covariance()
    np.testing.assert_allclose(np.diag(half), np.diag(cov) / 4, rtol=1e-3)
    c = classical_dataset().crb_covariance()
    assert c.shape == (6, 6)
    assert np.all(np.linalg.eigvalsh(c) > 0)


def test_noise_model_validation():
    with pytest.raises(ValueError, match="centroid_sigma_px"):
        NoiseModel(centroid_sigma_px=-1.0)
