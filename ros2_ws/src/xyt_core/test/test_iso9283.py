"""ISO 9283 pose accuracy and repeatability against hand-computed values."""

import math

import numpy as np
import pytest
from xyt_core.model.iso9283 import (
    iso9283_accuracy,
    iso9283_point,
    iso9283_repeatability,
    iso9283_summary,
    rp_max_standard_error,
)


def test_hand_computed_example():
    # attained = (1, 2) + (±1, 0), (0, ±3): barycentre (1, 2); l_i = 1, 1, 3, 3;
    # l̄ = 2; S_l = sqrt(4 × 1² / 3) = 1.1547; RP = 2 + 3 × 1.1547 = 5.4641;
    # commanded (4, 6): APx = −3, APy = −4, AP = 5
    attained = np.array([[2.0, 2.0], [0.0, 2.0], [1.0, 5.0], [1.0, -1.0]])
    p = iso9283_point((4.0, 6.0), attained)
    np.testing.assert_allclose(p.barycentre, [1.0, 2.0])
    assert (p.ap_x, p.ap_y, p.ap) == pytest.approx((-3.0, -4.0, 5.0))
    assert p.l_mean == pytest.approx(2.0)
    assert p.s_l == pytest.approx(math.sqrt(4 / 3))
    assert p.rp == pytest.approx(5.4641016)
    assert p.cycles == 4


def test_simple_symmetric_case():
    # four points at distance 2 around (10, 0): l̄ = 2, S_l = 0, RP = 2
    attained = np.array([[12.0, 0.0], [8.0, 0.0], [10.0, 2.0], [10.0, -2.0]])
    assert iso9283_repeatability(attained) == pytest.approx(2.0)
    assert iso9283_accuracy((10.0, 0.0), attained) == pytest.approx((0.0, 0.0, 0.0))
    assert iso9283_accuracy((7.0, 4.0), attained) == pytest.approx((5.0, 3.0, -4.0))


def test_units_scale_linearly():
    rng = np.random.default_rng(3)
    attained = rng.normal([5.0, 6.0], 0.3, size=(30, 2))
    a = iso9283_point((5.1, 5.9), attained)
    b = iso9283_point((5.1e-6, 5.9e-6), attained * 1e-6)
    assert b.ap == pytest.approx(a.ap * 1e-6) and b.rp == pytest.approx(a.rp * 1e-6)


def test_summary_over_points():
    commanded = np.array([[0.0, 0.0], [10.0, 0.0]])
    attained = [
        np.array([[1.0, 0.0], [1.0, 0.0]]),  # AP 1, RP 0
        np.array([[10.0, 1.0], [10.0, -1.0], [10.0, 0.0]]),  # AP 0, l = 1, 1, 0
    ]
    s = iso9283_summary(commanded, attained)
    assert len(s.points) == 2
    assert s.ap_max == pytest.approx(1.0) and s.ap_mean == pytest.approx(0.5)
    l_bar, s_l = 2 / 3, math.sqrt(((1 / 3) ** 2 * 2 + (2 / 3) ** 2) / 2)
    assert s.points[1].rp == pytest.approx(l_bar + 3 * s_l)
    assert s.rp_max == pytest.approx(l_bar + 3 * s_l)
    assert s.rp_mean == pytest.approx((l_bar + 3 * s_l) / 2)


def test_bad_input():
    with pytest.raises(ValueError, match="at least 2 cycles"):
        iso9283_point((0, 0), np.zeros((1, 2)))
    with pytest.raises(ValueError, match=r"shape \(n, 2\)"):
        iso9283_point((0, 0), np.zeros((3, 3)))
    with pytest.raises(ValueError, match="non-finite"):
        iso9283_point((0, 0), np.array([[0.0, 0.0], [np.nan, 0.0]]))
    with pytest.raises(ValueError, match="2 commanded points but 1"):
        iso9283_summary(np.zeros((2, 2)), [np.zeros((3, 2))])


def test_rp_standard_error_matches_the_scatter_of_repeated_validations():
    rng = np.random.default_rng(3)
    commanded = np.zeros((5, 2))

    def validation():
        return [rng.normal(0.0, 0.1e-6, (30, 2)) for _ in range(5)]

    rps = [iso9283_summary(commanded, validation()).rp_max for _ in range(200)]
    truth = float(np.std(rps, ddof=1))  # about 7 % of RP
    estimates = [rp_max_standard_error(validation(), resamples=200, seed=k) for k in range(10)]
    assert 0.04 < truth / float(np.mean(rps)) < 0.10
    assert abs(float(np.mean(estimates)) / truth - 1.0) < 0.35
    with pytest.raises(ValueError, match="resamples"):
        rp_max_standard_error(validation(), resamples=1)
    with pytest.raises(ValueError, match="no test points"):
        rp_max_standard_error([])
