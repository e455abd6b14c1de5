"""Identification against synthetic truth: estimates, uncertainty, identifiability, bad input."""

import json
import math

import numpy as np
import pytest
from xyt_core.identification.search import IdentificationCancelled
from xyt_core.identification.solver import (
    CLASSICAL_DEFAULT_BOUNDS,
    SELF_DEFAULT_BOUNDS,
    BoundsError,
    identify_classical,
    identify_self_calibration,
)
from xyt_core.model.kinematics import CameraParameters, KinematicParameters
from xyt_core.model.paper import PAPER_CAMERA
from xyt_core.protocol.synthetic import NO_NOISE, classical_dataset, self_calibration_dataset
from xyt_core.records.dataset import DatasetError


def truth_of(d):
    values = [d.params.gamma, d.params.length, d.params.tau]
    if d.sequence == "classical":
        values += [d.camera.zeta, d.camera.u0, d.camera.v0]
    return np.array(values, dtype=float)


def angle_aware_error(result, truth):
    e = result.values - truth
    for k, name in enumerate(result.names):
        if name in ("tau", "zeta"):
            e[k] = (e[k] + math.pi) % (2 * math.pi) - math.pi
    return e


@pytest.fixture(scope="module")
def self_data():
    return self_calibration_dataset(seed=21)


@pytest.fixture(scope="module")
def classical_data():
    return classical_dataset(seed=21)


@pytest.mark.parametrize("cost", ["polished", "paper"])
def test_self_calibration_recovers_truth_within_3_sigma(self_data, cost):
    r = identify_self_calibration(self_data.x, self_data.y, self_data.theta, seed=1, cost=cost)
    assert r.method == "self" and r.cost_form == cost
    assert r.names == ("gamma", "length", "tau")
    assert r.identifiable and r.identifiability == "ok"
    err = angle_aware_error(r, truth_of(self_data))
    assert np.all(np.abs(err) < 3 * r.std_dev), (err, r.std_dev)
    # the reported uncertainty agrees with the Cramér–Rao bound of this design
    crb = np.sqrt(np.diag(self_data.crb_covariance()))
    np.testing.assert_allclose(r.std_dev, crb, rtol=0.2)
    assert r.parameters == KinematicParameters(*r.values)
    assert r.camera is None and math.isnan(r.residual_rms_px)
    assert r.n_measurements == 72 and r.dof == 2 * 72 - 5
    assert 0.1e-6 < r.residual_rms_m < 1e-6
    np.testing.assert_allclose(r.fixed_point_m, self_data.fixed_point_m, atol=1e-6)
    assert r.covariance.shape == r.correlation.shape == (3, 3)
    np.testing.assert_allclose(np.diag(r.correlation), 1.0)
    assert 0 <= r.values[2] < 2 * math.pi


@pytest.mark.parametrize("cost", ["polished", "paper"])
def test_classical_recovers_truth_within_3_sigma(classical_data, cost):
    d = classical_data
    r = identify_classical(d.x, d.y, d.theta, d.u, d.v, d.camera.scale, seed=1, cost=cost)
    assert r.names == ("gamma", "length", "tau", "zeta", "u0", "v0")
    assert r.identifiable, r.identifiability
    err = angle_aware_error(r, truth_of(d))
    assert np.all(np.abs(err) < 3 * r.std_dev), err / r.std_dev
    crb = np.sqrt(np.diag(d.crb_covariance()))
    np.testing.assert_allclose(r.std_dev, crb, rtol=0.2)
    assert r.camera == CameraParameters(d.camera.scale, *r.values[3:])
    assert r.residual_rms_m == pytest.approx(r.residual_rms_px * d.camera.scale)
    assert 0.1 < r.residual_rms_px < 0.3
    assert r.dof == 2 * 1081 - 6


def test_noise_free_data_is_recovered_exactly():
    d = self_calibration_dataset(noise=NO_NOISE, thetas=np.radians(np.arange(0, 360, 10.0)))
    r = identify_self_calibration(d.x, d.y, d.theta)
    np.testing.assert_allclose(r.values, truth_of(d), rtol=1e-7, atol=1e-12)
    d = classical_dataset(noise=NO_NOISE, n_measurements=200)
    r = identify_classical(d.x, d.y, d.theta, d.u, d.v, d.camera.scale)
    np.testing.assert_allclose(r.values, truth_of(d), rtol=1e-7, atol=1e-9)


def test_angles_near_the_wrap_around():
    params = KinematicParameters(0.01, 60e-6, 2 * math.pi - 0.002)
    d = self_calibration_dataset(params, seed=4)
    r = identify_self_calibration(d.x, d.y, d.theta)
    assert 0 <= r.values[2] < 2 * math.pi
    assert abs(angle_aware_error(r, truth_of(d))[2]) < 3 * r.std_dev[2]
    camera = CameraParameters(PAPER_CAMERA.scale, math.pi - 0.001, 300.0, 200.0)
    d = classical_dataset(KinematicParameters(0.0, 30e-6, 0.001), camera, seed=4,
                          centre=(-300e-6, 200e-6))  # fmt: skip
    r = identify_classical(d.x, d.y, d.theta, d.u, d.v, camera.scale)
    assert -math.pi <= r.values[3] < math.pi
    assert r.identifiable, r.identifiability
    assert np.all(np.abs(angle_aware_error(r, truth_of(d))) < 4 * r.std_dev)


def test_same_seed_same_result(self_data):
    a = identify_self_calibration(self_data.x, self_data.y, self_data.theta, seed=5)
    b = identify_self_calibration(self_data.x, self_data.y, self_data.theta, seed=5)
    np.testing.assert_array_equal(a.values, b.values)
    assert a.de_generations == b.de_generations


def test_callback_reports_progress_and_can_cancel(self_data, classical_data):
    calls = []

    def watch(generation, best_cost, best_params):
        calls.append((generation, best_cost, best_params.copy()))
        return False

    r = identify_self_calibration(self_data.x, self_data.y, self_data.theta, callback=watch)
    assert [c[0] for c in calls] == list(range(1, r.de_generations + 1))
    assert all(c[2].shape == (3,) for c in calls)
    costs = [c[1] for c in calls]
    assert all(b <= a for a, b in zip(costs, costs[1:], strict=False))  # elitist DE

    d = classical_data
    seen = []

    def stop_at_3(generation, best_cost, best_params):
        seen.append(best_params.shape)
        return generation >= 3

    with pytest.raises(IdentificationCancelled, match="generation 3"):
        identify_classical(d.x, d.y, d.theta, d.u, d.v, d.camera.scale, callback=stop_at_3)
    assert seen == [(6,)] * 3


def test_constant_theta_is_reported_not_identifiable():
    d = self_calibration_dataset(thetas=np.full(30, 0.7), seed=2)
    r = identify_self_calibration(d.x, d.y, d.theta)
    assert not r.identifiable
    assert "length" in r.identifiability and "tau" in r.identifiability
    assert "Theta spans only" in r.identifiability
    assert not np.all(np.isfinite(r.std_dev) & (r.std_dev < 1e-3))
    d = classical_dataset(theta_values=np.zeros(5), noise=NO_NOISE, n_measurements=200)
    r = identify_classical(d.x, d.y, d.theta, d.u, d.v, d.camera.scale)
    assert not r.identifiable
    assert "cannot separate length, tau, u0 and v0" in r.identifiability
    assert np.isinf(r.std_dev[1]) and np.isinf(r.std_dev[2])
    assert np.isfinite(r.std_dev[0])  # gamma and zeta still come from the X-Y motion
    json.dumps(r.to_dict(), allow_nan=False)


def test_bounds_excluding_the_truth_are_reported(self_data):
    r = identify_self_calibration(
        self_data.x, self_data.y, self_data.theta, bounds={"length": (0.0, 50e-6)}
    )
    assert not r.identifiable
    assert "length is at its upper search bound" in r.identifiability
    assert r.values[1] == pytest.approx(50e-6)
    r = identify_self_calibration(
        self_data.x, self_data.y, self_data.theta, bounds={"gamma": (0.0, 0.1)}
    )
    assert "gamma is at its lower search bound" in r.identifiability


def test_to_dict_is_si_json(self_data, classical_data):
    r = identify_self_calibration(self_data.x, self_data.y, self_data.theta)
    out = json.loads(json.dumps(r.to_dict(), allow_nan=False))
    assert out["values"]["length"] == pytest.approx(r.values[1])
    assert out["std_dev"]["tau"] == pytest.approx(r.std_dev[2])
    assert out["units"]["length"] == "m"
    assert out["residual_rms_px"] is None
    assert len(out["covariance"]) == 3 and len(out["fixed_point_m"]) == 2
    d = classical_data
    r = identify_classical(d.x, d.y, d.theta, d.u, d.v, d.camera.scale)
    out = json.loads(json.dumps(r.to_dict(), allow_nan=False))
    assert out["scale_m_per_px"] == d.camera.scale
    assert out["units"]["u0"] == "px" and out["identifiable"] is True
    assert out["bounds"]["u0"] == [None, None]


def test_default_bounds_contain_the_paper_values():
    for name, value in (("gamma", -0.0096), ("length", 86.9e-6), ("tau", 4.310)):
        lo, hi = SELF_DEFAULT_BOUNDS[name]
        assert lo < value < hi
    lo, hi = CLASSICAL_DEFAULT_BOUNDS["zeta"]
    assert lo < -0.025 < hi


def test_bad_input_raises_dataset_errors(self_data):
    x, y, t = self_data.x, self_data.y, self_data.theta
    bad = y.copy()
    bad[[4, 9]] = np.nan
    with pytest.raises(DatasetError, match=r"y is not finite at measurement 4 \(nan\) and 1 more"):
        identify_self_calibration(x, bad, t)
    with pytest.raises(DatasetError, match=r"differ in length \(x: 72, y: 72, theta: 71\)"):
        identify_self_calibration(x, y, t[:-1])
    with pytest.raises(DatasetError, match="at least 3 measurements.*got 2"):
        identify_self_calibration(x[:2], y[:2], t[:2])
    with pytest.raises(DatasetError, match="at least 4 measurements.*got 3"):
        identify_classical(x[:3], y[:3], t[:3], x[:3], y[:3], 1e-6)
    with pytest.raises(DatasetError, match="scale"):
        identify_classical(x, y, t, self_data.u, self_data.v, -1.0)
    with pytest.raises(DatasetError, match="1-D"):
        identify_self_calibration(np.zeros((3, 2)), y, t)
    assert issubclass(DatasetError, ValueError)


def test_bad_bounds_and_options(self_data):
    x, y, t = self_data.x, self_data.y, self_data.theta
    with pytest.raises(BoundsError, match="unknown parameter 'zeta'"):
        identify_self_calibration(x, y, t, bounds={"zeta": (0, 1)})
    with pytest.raises(BoundsError, match=r"gamma: lower \(0.1\) must be < upper \(-0.1\)"):
        identify_self_calibration(x, y, t, bounds={"gamma": (0.1, -0.1)})
    with pytest.raises(BoundsError, match="length must be >= 0"):
        identify_self_calibration(x, y, t, bounds={"length": (-1e-6, 1e-4)})
    with pytest.raises(BoundsError, match="finite"):
        identify_self_calibration(x, y, t, bounds={"tau": (0, math.inf)})
    with pytest.raises(ValueError, match="cost must be"):
        identify_self_calibration(x, y, t, cost="l1")
