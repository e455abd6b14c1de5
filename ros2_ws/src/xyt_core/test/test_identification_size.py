"""Bounded identification, so that a large dataset cannot exhaust memory: linear memory, size
limits, exact chunked sums."""

import itertools
import math
import tracemalloc

import numpy as np
import pytest
from xyt_core.identification import costs
from xyt_core.identification import solver as identification
from xyt_core.identification.costs import pairwise_norm_sum_projected, self_calibration_cost
from xyt_core.identification.solver import (
    MAX_MEASUREMENTS,
    MAX_PAPER_SELF_MEASUREMENTS,
    identify_classical,
    identify_self_calibration,
)
from xyt_core.model.paper import PAPER_CLASSICAL_KINEMATICS, PAPER_SELF_CALIBRATION
from xyt_core.protocol.synthetic import classical_dataset, self_calibration_dataset
from xyt_core.records.dataset import DatasetError

RNG = np.random.default_rng(11)


def brute_pairs(points):
    return sum(
        math.hypot(*(points[i] - points[j]))
        for i, j in itertools.combinations(range(len(points)), 2)
    )


def test_chunked_pairwise_sum_equals_brute_force(monkeypatch):
    points = RNG.normal(size=(2, 150, 2)) * 1e-5  # a population of two point sets
    truth = [brute_pairs(p) for p in points]
    monkeypatch.setattr(costs, "_PAIR_CHUNK", 1000)  # 11 175 pairs: row blocks of 6
    got = costs._pairwise_norm_sum(points)
    np.testing.assert_allclose(got, truth, rtol=1e-12)


def test_chunked_gradient_weights_equal_all_pairs(monkeypatch):
    points = RNG.normal(size=(120, 2)) * 1e-5
    total, weight = costs._pair_weights(points)
    monkeypatch.setattr(costs, "_PAIR_CHUNK", 500)
    total_c, weight_c = costs._pair_weights(points)
    assert total_c == pytest.approx(brute_pairs(points), rel=1e-12)
    assert total == pytest.approx(total_c, rel=1e-12)
    np.testing.assert_allclose(weight_c, weight, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("shape", ["cloud", "collinear"])
def test_projected_pairwise_sum_within_its_bound(shape):
    if shape == "cloud":
        points = RNG.normal(size=(400, 2)) * 1e-5
    else:  # every pair along one direction: the rule's worst case
        t = RNG.uniform(-1, 1, 400)
        points = np.stack([t, 0.3 * t], axis=-1) * 1e-5
    exact = brute_pairs(points)
    x = math.pi / (2 * costs.PROJECTION_DIRECTIONS)
    assert abs(pairwise_norm_sum_projected(points) / exact - 1.0) <= x * x / 3
    if shape == "collinear":  # and two directions are visibly wrong (the test can fail)
        assert abs(pairwise_norm_sum_projected(points, 2) / exact - 1.0) > 1e-2


def test_refuses_more_than_max_measurements_before_work():
    n = MAX_MEASUREMENTS + 1
    z = np.zeros(n)
    with pytest.raises(DatasetError, match=r"limit is 500000 \(MAX_MEASUREMENTS\)"):
        identify_self_calibration(z, z, z)
    with pytest.raises(DatasetError, match="MAX_MEASUREMENTS"):
        identify_classical(z, z, z, z, z, 1e-6)


def test_paper_cost_self_calibration_size_is_limited():
    z = np.zeros(MAX_PAPER_SELF_MEASUREMENTS + 1)
    with pytest.raises(DatasetError, match="MAX_PAPER_SELF_MEASUREMENTS.*polished"):
        identify_self_calibration(z, z, z, cost="paper")


def test_reported_cost_of_large_sets_is_the_projected_eq2(monkeypatch):
    d = self_calibration_dataset(seed=5)
    exact = identify_self_calibration(d.x, d.y, d.theta)
    monkeypatch.setattr(identification, "EXACT_SELF_COST_MAX", 10)
    projected = identify_self_calibration(d.x, d.y, d.theta)
    np.testing.assert_array_equal(projected.values, exact.values)
    assert exact.cost == pytest.approx(self_calibration_cost(exact.values, d.x, d.y, d.theta))
    assert projected.cost == pytest.approx(exact.cost, rel=1.3e-5)


def test_twenty_thousand_rows_identify_in_linear_memory():
    # all N(N−1)/2 pairs at once, as the self-calibration cost once had them, took 9.5 GB
    n = 20_000
    thetas = RNG.uniform(0.0, 2 * math.pi, n)
    d = self_calibration_dataset(thetas=thetas, seed=1)
    c = classical_dataset(seed=1, n_measurements=n)
    tracemalloc.start()
    try:
        r = identify_self_calibration(d.x, d.y, d.theta)
        rc = identify_classical(c.x, c.y, c.theta, c.u, c.v, c.camera.scale)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 100e6  # bytes; about 1 kB per measurement
    assert r.identifiable and rc.identifiable
    assert r.value("length") == pytest.approx(PAPER_SELF_CALIBRATION.length, rel=1e-3)
    assert rc.value("length") == pytest.approx(PAPER_CLASSICAL_KINEMATICS.length, rel=1e-3)
    assert r.n_measurements == rc.n_measurements == n
