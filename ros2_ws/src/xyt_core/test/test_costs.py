"""Cost functions (eqs. 2, 3): paper forms, least-squares forms, population vectorisation."""

import itertools

import numpy as np
import pytest
from xyt_core.identification.costs import (
    ClassicalCosts,
    SelfCalibrationCosts,
    classical_cost,
    classical_cost_gradient,
    classical_image_points,
    classical_jacobian,
    classical_lsq_cost,
    classical_offset,
    classical_profiled_cost,
    classical_profiled_lsq_cost,
    classical_residuals,
    self_calibration_cost,
    self_calibration_cost_gradient,
    self_calibration_lsq_cost,
    self_calibration_points,
    self_calibration_residuals,
)
from xyt_core.model.paper import PAPER_CAMERA, PAPER_SELF_CALIBRATION
from xyt_core.protocol.synthetic import NO_NOISE, classical_dataset, self_calibration_dataset

SELF = self_calibration_dataset(seed=3, thetas=np.radians(np.arange(0, 360, 15.0)))
SELF_TRUE = np.array([PAPER_SELF_CALIBRATION.gamma, PAPER_SELF_CALIBRATION.length, 4.310])
CLA = classical_dataset(seed=3, n_measurements=101)
CLA_TRUE = np.array([-0.006, 17.027e-6, 2.530, -0.025, 841.093, 157.548])
LAM = PAPER_CAMERA.scale
RNG = np.random.default_rng(7)


def population(centre, spread, s):
    return centre[:, None] + spread[:, None] * RNG.uniform(-1, 1, size=(centre.size, s))


def test_self_calibration_paper_cost_is_sum_over_pairs():
    pts = self_calibration_points(SELF_TRUE, SELF.x, SELF.y, SELF.theta)
    n = len(pts)
    brute = sum(np.linalg.norm(pts[i] - pts[j]) for i, j in itertools.combinations(range(n), 2))
    assert self_calibration_cost(SELF_TRUE, SELF.x, SELF.y, SELF.theta) == pytest.approx(brute)
    squares = sum(
        np.sum((pts[i] - pts[j]) ** 2) for i, j in itertools.combinations(range(n), 2)
    )  # N(N−1)/2 planar differences; Σ_{i<j}|a_i − a_j|² = N Σ|a_i − ā|²
    lsq = self_calibration_lsq_cost(SELF_TRUE, SELF.x, SELF.y, SELF.theta)
    assert lsq == pytest.approx(squares / n, rel=1e-10)
    r = self_calibration_residuals(SELF_TRUE, SELF.x, SELF.y, SELF.theta)
    assert r.shape == (2 * n,)
    assert r @ r == pytest.approx(lsq, rel=1e-12)


def test_self_calibration_costs_vanish_at_truth_without_noise():
    d = self_calibration_dataset(noise=NO_NOISE, seed=0)
    assert self_calibration_cost(SELF_TRUE, d.x, d.y, d.theta) < 1e-15
    assert self_calibration_lsq_cost(SELF_TRUE, d.x, d.y, d.theta) < 1e-28
    wrong = SELF_TRUE + [0.0, 1e-6, 0.0]
    assert self_calibration_cost(wrong, d.x, d.y, d.theta) > 1e-4
    r = self_calibration_residuals(SELF_TRUE, d.x, d.y, d.theta, fixed_point=d.fixed_point_m)
    assert np.abs(r).max() < 1e-16


def test_self_calibration_population_matches_single():
    pop = population(SELF_TRUE, np.array([0.05, 50e-6, 1.0]), 9)
    for fn in (self_calibration_cost, self_calibration_lsq_cost):
        out = fn(pop, SELF.x, SELF.y, SELF.theta)
        assert out.shape == (9,)
        single = [fn(pop[:, s], SELF.x, SELF.y, SELF.theta) for s in range(9)]
        np.testing.assert_allclose(out, single, rtol=1e-12)
    fast = SelfCalibrationCosts(SELF.x, SELF.y, SELF.theta)
    np.testing.assert_allclose(
        fast.lsq_cost(pop), self_calibration_lsq_cost(pop, SELF.x, SELF.y, SELF.theta), rtol=1e-8
    )
    np.testing.assert_allclose(
        fast.paper_cost(pop), self_calibration_cost(pop, SELF.x, SELF.y, SELF.theta), rtol=1e-12
    )
    np.testing.assert_allclose(
        fast.points(pop), self_calibration_points(pop, SELF.x, SELF.y, SELF.theta), atol=1e-18
    )
    assert isinstance(fast.lsq_cost(SELF_TRUE), float)


def test_self_calibration_gradient_matches_finite_differences():
    at = SELF_TRUE + [0.001, 2e-6, 0.01]
    f, g = self_calibration_cost_gradient(at, SELF.x, SELF.y, SELF.theta)
    assert f == pytest.approx(self_calibration_cost(at, SELF.x, SELF.y, SELF.theta))
    for k, h in enumerate((1e-7, 1e-11, 1e-7)):
        e = np.zeros(3)
        e[k] = h
        fd = (
            self_calibration_cost(at + e, SELF.x, SELF.y, SELF.theta)
            - self_calibration_cost(at - e, SELF.x, SELF.y, SELF.theta)
        ) / (2 * h)
        assert g[k] == pytest.approx(fd, rel=1e-5)


def test_classical_costs_by_definition():
    w = classical_image_points(CLA_TRUE, CLA.x, CLA.y, CLA.theta, LAM)
    d = w - np.column_stack([CLA.u, CLA.v])
    assert classical_cost(CLA_TRUE, CLA.x, CLA.y, CLA.theta, CLA.u, CLA.v, LAM) == pytest.approx(
        np.linalg.norm(d, axis=1).sum()
    )
    assert classical_lsq_cost(
        CLA_TRUE, CLA.x, CLA.y, CLA.theta, CLA.u, CLA.v, LAM
    ) == pytest.approx(np.sum(d**2))
    r = classical_residuals(CLA_TRUE, CLA.x, CLA.y, CLA.theta, CLA.u, CLA.v, LAM)
    np.testing.assert_allclose(r, d.ravel())


def test_classical_offset_is_the_least_squares_w0():
    p4 = CLA_TRUE[:4] + [0.001, 1e-6, 0.02, 0.003]
    w0 = classical_offset(p4, CLA.x, CLA.y, CLA.theta, CLA.u, CLA.v, LAM)
    best = classical_lsq_cost(np.r_[p4, w0], CLA.x, CLA.y, CLA.theta, CLA.u, CLA.v, LAM)
    profiled = classical_profiled_lsq_cost(p4, CLA.x, CLA.y, CLA.theta, CLA.u, CLA.v, LAM)
    assert profiled == pytest.approx(best, rel=1e-10)
    for dw in ([0.1, 0], [0, -0.1]):
        other = classical_lsq_cost(np.r_[p4, w0 + dw], CLA.x, CLA.y, CLA.theta, CLA.u, CLA.v, LAM)
        assert other == pytest.approx(best + CLA.x.size * 0.01, rel=1e-8)
    paper = classical_profiled_cost(p4, CLA.x, CLA.y, CLA.theta, CLA.u, CLA.v, LAM)
    assert paper == pytest.approx(
        classical_cost(np.r_[p4, w0], CLA.x, CLA.y, CLA.theta, CLA.u, CLA.v, LAM)
    )


def test_classical_fast_forms_match_direct_forms_on_a_population():
    pop = population(CLA_TRUE[:4], np.array([0.05, 50e-6, 2.0, 0.5]), 11)
    fast = ClassicalCosts(CLA.x, CLA.y, CLA.theta, CLA.u, CLA.v, LAM)
    args = (CLA.x, CLA.y, CLA.theta, CLA.u, CLA.v, LAM)
    np.testing.assert_allclose(
        fast.lsq_cost(pop), classical_profiled_lsq_cost(pop, *args), rtol=1e-8
    )
    np.testing.assert_allclose(
        fast.paper_cost(pop), classical_profiled_cost(pop, *args), rtol=1e-10
    )
    np.testing.assert_allclose(fast.offset(pop), classical_offset(pop, *args), atol=1e-9)
    full = fast.full(pop)
    assert full.shape == (6, 11)
    np.testing.assert_allclose(
        classical_lsq_cost(full, *args), fast.lsq_cost(pop), rtol=1e-8
    )  # the full vectors carry the offset used
    assert isinstance(fast.lsq_cost(CLA_TRUE[:4]), float)
    # an offset clipped by bounds pays N |w0* − w0|²
    free = fast.offset(CLA_TRUE[:4])
    clipped = ClassicalCosts(*args, w0_lower=(free[0] + 1.0, -np.inf))
    assert clipped.lsq_cost(CLA_TRUE[:4]) == pytest.approx(
        fast.lsq_cost(CLA_TRUE[:4]) + CLA.x.size * 1.0, rel=1e-8
    )
    assert clipped.offset(CLA_TRUE[:4])[0] == pytest.approx(free[0] + 1.0)


def test_classical_jacobian_and_gradient_match_finite_differences():
    at = CLA_TRUE + [0.001, 1e-6, 0.01, 0.002, 0.5, -0.5]
    jac = classical_jacobian(at, CLA.x, CLA.y, CLA.theta, LAM)
    f, g = classical_cost_gradient(at, CLA.x, CLA.y, CLA.theta, CLA.u, CLA.v, LAM)
    for k, h in enumerate((1e-7, 1e-11, 1e-7, 1e-7, 1e-4, 1e-4)):
        e = np.zeros(6)
        e[k] = h
        fd = (
            classical_image_points(at + e, CLA.x, CLA.y, CLA.theta, LAM)
            - classical_image_points(at - e, CLA.x, CLA.y, CLA.theta, LAM)
        ) / (2 * h)
        np.testing.assert_allclose(jac[..., k], fd, rtol=1e-5, atol=1e-6 * np.abs(fd).max())
        fd_cost = (
            classical_cost(at + e, CLA.x, CLA.y, CLA.theta, CLA.u, CLA.v, LAM)
            - classical_cost(at - e, CLA.x, CLA.y, CLA.theta, CLA.u, CLA.v, LAM)
        ) / (2 * h)
        assert g[k] == pytest.approx(fd_cost, rel=1e-4)


def test_bad_parameter_shapes():
    with pytest.raises(ValueError, match=r"shape \(3,\) or \(3, S\)"):
        self_calibration_cost(np.zeros(4), SELF.x, SELF.y, SELF.theta)
    with pytest.raises(ValueError, match=r"shape \(6,\) or \(6, S\)"):
        classical_cost(np.zeros((3, 2)), CLA.x, CLA.y, CLA.theta, CLA.u, CLA.v, LAM)
