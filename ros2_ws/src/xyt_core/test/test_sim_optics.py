"""The camera model: eq. 8 with zero errors, the lens's radial r³ pattern, the scale gradient
and the camera's thermal drift."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from xyt_core.model.kinematics import CameraParameters, robot_to_image
from xyt_sim.budget import load_budget, zero_budget
from xyt_sim.errors import realise
from xyt_sim.optics import Camera, camera_drift, image_point, lens_displacement, renderer_arguments

CAMERA = Camera(scale_m_per_px=0.9379e-6, zeta=-0.025, u0=841.093, v0=157.548)


@pytest.mark.parametrize("zeta", [-0.025, 0.7, -2.5])
def test_zero_error_camera_is_eq_8_of_the_kinematic_model(zeta):
    rng = np.random.default_rng(1)
    cam = replace(CAMERA, zeta=zeta)
    p = rng.uniform(-1e-3, 1e-3, size=(500, 2))
    expected = robot_to_image(p, CameraParameters(cam.scale_m_per_px, zeta, cam.u0, cam.v0))
    np.testing.assert_allclose(image_point(p, cam), expected, rtol=0, atol=1e-9)
    zero = realise(zero_budget(), seed=2)
    np.testing.assert_allclose(image_point(p, cam, zero, t_s=5000.0), expected, rtol=0, atol=1e-9)


def _grid(cam):
    u, v = np.meshgrid(np.linspace(0, cam.width - 1, 33), np.linspace(0, cam.height - 1, 25))
    return np.stack([u.ravel(), v.ravel()], axis=-1)


def test_radial_distortion_is_a_radial_pattern_growing_as_r_cubed():
    k1 = 1e-3
    errors = realise(zero_budget().with_terms({"camera.distortion_k1": k1}), seed=3)
    w = _grid(CAMERA)
    d = w - CAMERA.centre
    r = np.linalg.norm(d, axis=1)
    disp = lens_displacement(w, CAMERA, errors)
    cross = d[:, 0] * disp[:, 1] - d[:, 1] * disp[:, 0]
    np.testing.assert_allclose(cross, 0.0, atol=1e-9)  # radial
    radial = np.sum(disp * d, axis=1) / np.where(r > 0, r, 1)
    np.testing.assert_allclose(radial, k1 * r**3 / CAMERA.half_diagonal_px**2, atol=1e-12)
    corner = np.argmax(r)
    r_corner = math.hypot(511.5, 383.5)  # the corner pixel's centre, 0.1 % of 640 px
    assert radial[corner] == pytest.approx(1e-3 * r_corner**3 / 640.0**2, rel=1e-12)
    assert radial[corner] == pytest.approx(0.638, abs=1e-3)  # [px]


def test_scale_gradient_is_a_linear_change_of_scale_along_its_direction():
    g = 2e-4
    errors = realise(zero_budget().with_terms({"camera.scale_gradient": g}), seed=3)
    a = errors.scale_gradient_direction
    along = np.array([math.cos(a), math.sin(a)])
    d = np.outer(np.linspace(-300, 300, 7), along)  # points on the gradient's line
    disp = lens_displacement(CAMERA.centre + d, CAMERA, errors)
    t = d @ along
    np.testing.assert_allclose(disp, d * (g * t / CAMERA.half_diagonal_px)[:, None], atol=1e-12)


def test_camera_drift_moves_the_image_of_a_fixed_point_by_sensitivity_times_dt_over_lambda():
    s = 1.0e-6
    terms = {"thermal.camera_drift_m_per_k": s, "thermal.warmup_k": 1.0}
    errors = realise(zero_budget().with_terms(terms), seed=9)
    tau = errors.budget.thermal.warmup_time_constant_s
    p = np.array([120e-6, -40e-6])
    moved = image_point(p, CAMERA, errors, t_s=3 * tau) - image_point(p, CAMERA, errors, t_s=0.0)
    d_t = 1 - math.exp(-3)
    assert np.linalg.norm(moved) == pytest.approx(s * d_t / CAMERA.scale_m_per_px, rel=1e-9)
    assert np.linalg.norm(camera_drift(errors, 3 * tau)) == pytest.approx(s * d_t, rel=1e-12)


def test_renderer_arguments_carry_the_budgets_noise_and_blur():
    args = renderer_arguments(load_budget("bench"))
    assert args == {
        "blur_sigma_px": 1.2,
        "read_noise_e": 12.0,
        "full_well_e": 10000.0,
        "photon_noise": True,
    }
    assert renderer_arguments(zero_budget())["photon_noise"] is False


def test_camera_refuses_bad_geometry():
    with pytest.raises(ValueError, match="scale_m_per_px must be > 0"):
        Camera(0.0, 0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match=r"shape \(\.\.\., 2\)"):
        image_point(np.zeros(3), CAMERA)
