"""Predicted uncertainty against Monte Carlo identifications, lambda's own uncertainty, the
re-anchor after a 1 K drift on the simulated bench, the drift model, and old YAML."""

from __future__ import annotations

import math

import numpy as np
import pytest
from xyt_core.identification.extended_fit import ClassicalData
from xyt_core.identification.extended_model import classical_extended_trajectory, fit_extended
from xyt_core.identification.extended_selection import select_model
from xyt_core.identification.solver import identify_classical
from xyt_core.model.kinematics import joints_for_image_point, robot_to_image, tool_tip_position
from xyt_core.model.uncertainty import (
    Repeatability,
    centroid_noise_sigma,
    classical_covariance_with_scale,
    extended_image_covariance,
    image_point_covariance,
    tool_tip_covariance,
)
from xyt_core.protocol.drift import (
    DriftError,
    DriftModel,
    DriftObservation,
    design_reanchor,
    estimate_reanchor,
)
from xyt_core.records.calibration import Calibration, read_calibration
from xyt_core.records.calibration_checks import CalibrationError
from xyt_sim.budget import load_budget
from xyt_sim.errors import realise
from xyt_testing.sim_bench import (
    CAMERA,
    SimBench,
    bench,
    scale_from_moves,
    validate,
    validation_targets,
)

TEST_JOINTS = (np.array([250e-6, 360e-6]), np.array([150e-6, 260e-6]), np.array([0.4, 2.9]))


def _close(predicted, scatter, tol=0.30):
    for k in range(predicted.shape[0]):
        sp = np.sqrt(np.diag(predicted[k]))
        sm = np.sqrt(np.diag(scatter[k]))
        assert np.all(np.abs(sp / sm - 1) < tol), (k, sp, sm)


def test_plain_predicted_covariance_matches_monte_carlo_within_30_percent():
    budget = load_budget("ideal")
    errors = realise(budget, 1)
    x, y, th = classical_extended_trajectory(thetas=6, points_per_side=4)
    predicted, points = [], []
    for run in range(40):
        sim = SimBench(errors, seed=1000 + run)
        xr, yr, tr, u, v = sim.measure(x, y, th)
        res = identify_classical(xr, yr, tr, u, v, CAMERA.scale_m_per_px)
        predicted.append(
            image_point_covariance(*TEST_JOINTS, res.parameters, res.camera, res.covariance)
        )
        points.append(robot_to_image(tool_tip_position(*TEST_JOINTS, res.parameters), res.camera))
    points = np.array(points)  # (runs, k, 2)
    scatter = np.stack([np.cov(points[:, k].T) for k in range(points.shape[1])])
    _close(np.mean(predicted, axis=0), scatter)
    # robot frame from the (gamma, L, tau) block
    cov3 = res.covariance[:3, :3]
    c = tool_tip_covariance(*TEST_JOINTS, res.parameters, cov3, Repeatability())
    assert c.shape == (2, 2, 2) and np.all(np.linalg.eigvalsh(c) > 0)


def test_extended_predicted_covariance_matches_monte_carlo_within_30_percent():
    errors = bench(2).errors
    x, y, th = classical_extended_trajectory()
    terms = ("rotary_1", "rotary_2", "axis_scale")
    predicted, points = [], []
    base0 = None
    for run in range(30):
        sim = SimBench(errors, seed=2000 + run)
        xr, yr, tr, u, v = sim.measure(x, y, th)
        if base0 is None:
            base0 = identify_classical(xr, yr, tr, u, v, CAMERA.scale_m_per_px).values
        model = fit_extended(ClassicalData(xr, yr, tr, u, v, CAMERA.scale_m_per_px), terms, base0)
        predicted.append(extended_image_covariance(model, *TEST_JOINTS))
        points.append(model.image_point(*TEST_JOINTS))
    points = np.array(points)
    scatter = np.stack([np.cov(points[:, k].T) for k in range(points.shape[1])])
    _close(np.mean(predicted, axis=0), scatter)


def test_lambda_uncertainty_enters_the_classical_covariance_as_its_sensitivity():
    sim = bench(1)
    x, y, th = classical_extended_trajectory()
    xr, yr, tr, u, v = sim.measure(x, y, th)
    sf = scale_from_moves(sim, xr, yr, tr, u, v)
    lam = sf.scale
    res = identify_classical(xr, yr, tr, u, v, lam)
    d = 1e-4 * lam
    res2 = identify_classical(xr, yr, tr, u, v, lam + d)
    full = classical_covariance_with_scale(res.values, res.covariance, xr, yr, tr, lam, d)
    # the added block is g g^T d^2 with g = d(theta)/d(lambda): compare with re-identifying
    g = full[:6, 6] / d**2
    numeric = (res2.values - res.values) / d
    for k in (1, 4, 5):  # L, u0, v0
        assert g[k] * d == pytest.approx(numeric[k] * d, rel=0.05, abs=1e-3 * res.std_dev[k])
    grown = np.sqrt(np.diag(full)[:6]) / res.std_dev
    assert grown[1] > 1.0 and grown[4] > 1.0 and grown[5] > 1.0
    # and the image covariance accepts the 7x7 form
    c7 = image_point_covariance(*TEST_JOINTS, res.parameters, res.camera, full)
    c6 = image_point_covariance(*TEST_JOINTS, res.parameters, res.camera, res.covariance)
    assert np.all(np.trace(c7, axis1=1, axis2=2) > np.trace(c6, axis1=1, axis2=2))


COLD = {"thermal.warmup_k": 0.0, "thermal.room_amplitude_k": 0.0}
WARM = {"thermal.warmup_k": 1.0, "thermal.room_amplitude_k": 0.0}  # +1 K, 4 h after power-on


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_reanchor_after_1_kelvin_restores_the_held_out_error_within_its_sigma(seed):
    before = bench(seed, COLD)
    after = SimBench(realise(load_budget("bench", overrides=WARM), seed), seed=7)
    x, y, th = classical_extended_trajectory()
    xr, yr, tr, u, v = before.measure(x, y, th)
    lam = scale_from_moves(before, xr, yr, tr, u, v).scale
    plain = identify_classical(xr, yr, tr, u, v, lam)
    model = select_model(ClassicalData(xr, yr, tr, u, v, lam), plain.values)
    targets, thetas = validation_targets()
    s0, e0 = validate(before, model.joints_for_image_point, targets, thetas, lam)
    s1, _ = validate(after, model.joints_for_image_point, targets, thetas, lam)
    assert s1.ap_max > 1.0e-6  # 1 K moves the tip by more than a micrometre

    base = dict(zip(("gamma", "length", "tau", "zeta", "u0", "v0"), model.base, strict=True))
    base["scale"] = lam
    design = design_reanchor(base)
    assert design.sigma_m <= 0.1e-6 and design.bench_s <= 20.0 and design.theta.size <= 6
    tgt = np.tile(np.asarray(design.target_px), (design.theta.size, 1))
    xq, yq = model.joints_for_image_point(tgt, design.theta)
    xa, ya, ta, ua, va = after.measure(xq, yq, design.theta)
    ra = estimate_reanchor(xa, ya, ta, ua, va, base, predicted_px=model.image_point(xa, ya, ta))
    assert ra.tool_drift_m == pytest.approx(0.46e-6, abs=4 * ra.tool_drift_sigma_m + 0.05e-6)
    new = model.with_base(**{k: ra.parameters[k] for k in ("length", "tau", "u0", "v0")})
    s2, e2 = validate(after, new.joints_for_image_point, targets, thetas, lam)
    assert s2.ap_max <= 0.5e-6
    # the error's change against before the drift: within 3 predicted sigma at every point
    shift = (e2.mean(axis=1) - e0.mean(axis=1)) / lam  # px
    for k in range(shift.shape[0]):
        c = ra.tip_covariance_px2(float(thetas[k]), base) + 2 * (0.137e-6 / lam) ** 2 / 30 * np.eye(
            2
        )
        m = float(shift[k] @ np.linalg.solve(c, shift[k]))
        assert m < 3.0**2 * 2, (k, shift[k], c)


def test_reanchor_refuses_poses_at_one_theta():
    base = dict(gamma=-0.0096, length=86.9e-6, tau=4.31, scale=0.9379e-6, zeta=-0.025,
                u0=841.1, v0=157.5)  # fmt: skip
    with pytest.raises(DriftError, match="span only"):
        estimate_reanchor([1e-4, 2e-4], [1e-4, 1e-4], [0.1, 0.2], [500, 600], [400, 400], base)
    with pytest.raises(DriftError, match="lacks"):
        estimate_reanchor([0, 1e-4], [0, 0], [0, 3], [1, 2], [1, 2], {"gamma": 0.0})


def test_drift_model_interpolates_in_temperature_and_round_trips():
    model = DriftModel(t_ref_s=0.0, temperature_ref_k=293.15)
    cov = tuple(tuple(v) for v in np.diag([1e-16, 1e-16, 1e-4, 1e-4]))
    for dt, t in ((0.5, 600.0), (1.0, 1200.0)):
        offset = (0.4e-6 * dt, -0.2e-6 * dt, 1.1 * dt, -0.3 * dt)
        model.add(DriftObservation(t, offset, cov, 293.15 + dt))
    mean, c = model.predict(900.0, 293.9)
    np.testing.assert_allclose(mean, [0.4e-6 * 0.75, -0.2e-6 * 0.75, 1.1 * 0.75, -0.3 * 0.75],
                               rtol=0.02)  # fmt: skip
    assert np.all(np.diag(c) > 0)
    again = DriftModel.from_dict(model.to_dict())
    np.testing.assert_allclose(again.predict(900.0, 293.9)[0], mean)
    with pytest.raises(DriftError, match="temperature"):
        model.predict(900.0)


OLD_YAML = """# xyt calibration: SI units (m, rad, m/px; u0, v0 in px)
format: xyt_calibration/1
method: classical
identified_at: '2025-01-02T03:04:05.000000Z'
units: {gamma: rad, length: m, tau: rad, scale: m/px, zeta: rad, u0: px, v0: px}
parameters:
  gamma: -0.006
  length: 1.7027e-05
  tau: 2.53
  scale: 9.379e-07
  zeta: -0.025
  u0: 841.093
  v0: 157.548
identified:
  names: [gamma, length, tau, zeta, u0, v0]
  std_dev: [1.0e-05, 1.0e-08, 0.001, 1.0e-05, 0.01, 0.01]
  covariance: []
residuals: {rms_m: 1.0e-07, rms_px: 0.1}
measurement_count: 1081
identifiability: ok
dataset_path: ''
extra: {seed: 0}
"""


def test_a_plain_yaml_from_before_loads_and_moves_the_tool_tip_as_before(tmp_path):
    path = tmp_path / "calibration.yaml"
    path.write_text(OLD_YAML)
    cal = read_calibration(path)
    assert cal.extended_model is None and cal.drift_model is None and cal.extended() is None
    from xyt_core.model.kinematics import CameraParameters, KinematicParameters

    kin = KinematicParameters(cal.gamma, cal.length, cal.tau)
    cam = CameraParameters(cal.scale, cal.zeta, cal.u0, cal.v0)
    x, y = joints_for_image_point(np.array([500.0, 400.0]), 0.7, kin, cam)
    ref = joints_for_image_point(
        np.array([500.0, 400.0]),
        0.7,
        KinematicParameters(-0.006, 1.7027e-05, 2.53),
        CameraParameters(9.379e-07, -0.025, 841.093, 157.548),
    )
    np.testing.assert_allclose((x, y), ref, rtol=0, atol=1e-15)  # angle wrap: 1 ulp
    assert "extended_model" not in cal.to_dict() and "drift_model" not in cal.to_dict()


def test_the_extended_and_drift_sections_ride_in_the_calibration_yaml(tmp_path):
    sim = bench(1)
    x, y, th = classical_extended_trajectory()
    xr, yr, tr, u, v = sim.measure(x, y, th)
    res = identify_classical(xr, yr, tr, u, v, CAMERA.scale_m_per_px)
    model = select_model(ClassicalData(xr, yr, tr, u, v, CAMERA.scale_m_per_px), res.values)
    drift = DriftModel(t_ref_s=0.0, temperature_ref_k=293.15)
    cal = Calibration.from_identification(res).with_updates(
        extended_model=model.to_dict(), drift_model=drift.to_dict()
    )
    from xyt_core.records.calibration import write_calibration

    path = write_calibration(tmp_path / "c.yaml", cal)
    back = read_calibration(path)
    np.testing.assert_allclose(
        back.extended().image_point(xr, yr, tr), model.image_point(xr, yr, tr)
    )
    assert back.gamma == cal.gamma  # the plain parameters stay the plain fit's
    bad = dict(model.to_dict(), version="nope")
    with pytest.raises(CalibrationError, match="extended_model"):
        cal.with_updates(extended_model=bad)


def test_validation_helper_agrees_with_the_plain_model_on_a_perfect_bench():
    sim = SimBench(realise(load_budget("bench", scale=0.0), 1), centroid_sigma_px=0.0)
    from xyt_core.model.kinematics import CameraParameters, KinematicParameters

    kin = KinematicParameters(sim.geometry.gamma, sim.geometry.length, sim.geometry.tau)
    cam = CameraParameters(CAMERA.scale_m_per_px, CAMERA.zeta, CAMERA.u0, CAMERA.v0)
    targets, thetas = validation_targets()
    s, _ = validate(sim, lambda w, t: joints_for_image_point(w, t, kin, cam), targets, thetas,
                    CAMERA.scale_m_per_px, cycles=2)  # fmt: skip
    assert s.ap_max < 1e-9 and math.isfinite(s.rp_max)


def test_centroid_noise_sigma_matches_its_truth_and_ignores_a_slow_drift():
    rng = np.random.default_rng(5)
    sigmas = [centroid_noise_sigma(rng.normal(0.0, 0.02, (10, 2))) for _ in range(2000)]
    # the docstring's relative standard error at n = 10: sqrt(3 / 80) = 19 %
    assert np.mean(sigmas) == pytest.approx(0.02, rel=0.03)
    assert np.std(sigmas) / 0.02 == pytest.approx(math.sqrt(3 / 80), rel=0.15)
    # a 0.5 px drift over 50 frames (0.01 px per frame): the sample standard deviation reads
    # 0.14 px, successive differences 0.021 px (+6 %, their SE 9 %)
    w = rng.normal(0.0, 0.02, (50, 2)) + np.linspace(0.0, 0.5, 50)[:, None]
    assert float(np.std(w[:, 0])) > 0.1
    assert centroid_noise_sigma(w) == pytest.approx(0.02, rel=0.3)
    with pytest.raises(ValueError, match=">= 2 finite"):
        centroid_noise_sigma([[1.0, 2.0]])
    with pytest.raises(ValueError, match=">= 2 finite"):
        centroid_noise_sigma([[1.0, 2.0], [math.nan, 2.0]])
