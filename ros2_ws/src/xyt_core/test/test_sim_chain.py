"""The physical chain: the zero-error chain is the DH model; each error term alone has its
documented signature at its documented magnitude."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from xyt_core.model.kinematics import KinematicParameters, tool_tip_position, tool_tip_position_dh
from xyt_sim.budget import load_budget, zero_budget
from xyt_sim.chain import Geometry, ideal_tool_tip, tool_tip
from xyt_sim.errors import AxisShapes, BenchErrors, RotaryShapes, realise
from xyt_sim.thermal import delta_temperature, temperature

PAPER = Geometry(gamma=-0.0096, length=86.9e-6, tau=4.310)
HALF_TRAVEL = 7.5e-3


def _random_joints(rng, n):
    return (
        rng.uniform(-HALF_TRAVEL, HALF_TRAVEL, n),
        rng.uniform(-HALF_TRAVEL, HALF_TRAVEL, n),
        rng.uniform(-2 * math.pi, 2 * math.pi, n),
    )


@pytest.mark.parametrize("errors", [None, "zero", "ideal"])
def test_zero_error_chain_is_the_kinematic_model_to_1e_12_m(errors):
    rng = np.random.default_rng(7)
    if errors is not None:
        errors = realise(load_budget(errors) if errors == "ideal" else zero_budget(), seed=3)
    for _ in range(20):  # parameter sets, including large gamma to expose a sign slip
        geo = Geometry(rng.uniform(-0.3, 0.3), rng.uniform(0, 2e-3), rng.uniform(-math.pi, math.pi))
        params = KinematicParameters(geo.gamma, geo.length, geo.tau)
        x, y, theta = _random_joints(rng, 200)
        tip = tool_tip(geo, errors, x, y, theta, t_s=rng.uniform(0, 1e5))
        np.testing.assert_allclose(tip, tool_tip_position(x, y, theta, params), rtol=0, atol=1e-12)
        np.testing.assert_allclose(tip, ideal_tool_tip(geo, x, y, theta), rtol=0, atol=1e-12)
        for i in range(3):  # and the DH chain product itself
            np.testing.assert_allclose(
                tip[i], tool_tip_position_dh(x[i], y[i], theta[i], params), rtol=0, atol=1e-12
            )


def _only(terms, **shapes):
    budget = zero_budget().with_terms(terms)
    return BenchErrors(
        budget,
        None,
        shapes.get("x", AxisShapes()),
        shapes.get("y", AxisShapes()),
        shapes.get("rotary", RotaryShapes()),
        tool_drift_direction=shapes.get("tool_direction", 0.0),
    )


LINEAR = AxisShapes(pitch=(0.0, 1.0), yaw=(0.0, 1.0), roll=(0.0, 1.0))  # shape u = s / half travel


def test_x_pitch_is_an_abbe_error_proportional_to_travel_times_offset():
    a, h = 150e-6, 60e-3
    errors = _only({"linear.pitch_rad": a, "linear.abbe_offset_x_m": h}, x=LINEAR)
    x = np.linspace(-HALF_TRAVEL, HALF_TRAVEL, 31)
    err = tool_tip(PAPER, errors, x, 1e-3, 0.7) - tool_tip(PAPER, None, x, 1e-3, 0.7)
    expected = h * np.sin(a * x / HALF_TRAVEL)  # 9 µm at the end of travel
    np.testing.assert_allclose(err[:, 0], expected, rtol=1e-6, atol=1e-11)
    np.testing.assert_allclose(err[:, 1], 0.0, atol=1e-11)
    assert abs(err[-1, 0]) == pytest.approx(9e-6, rel=1e-6)


def test_y_pitch_acts_along_the_y_axis_through_its_own_offset():
    a, h = 100e-6, 35e-3
    errors = _only({"linear.pitch_rad": a, "linear.abbe_offset_y_m": h}, y=LINEAR)
    y = np.linspace(-HALF_TRAVEL, HALF_TRAVEL, 31)
    err = tool_tip(PAPER, errors, 2e-3, y, -1.0) - tool_tip(PAPER, None, 2e-3, y, -1.0)
    along = np.array([math.sin(PAPER.gamma), math.cos(PAPER.gamma)])  # Y's direction
    np.testing.assert_allclose(err, np.outer(h * np.sin(a * y / HALF_TRAVEL), along), atol=1e-11)


def test_x_yaw_rotates_the_tip_about_the_x_carriage():
    a = 150e-6
    errors = _only({"linear.yaw_rad": a}, x=LINEAR)
    x, y, theta = 5e-3, 4e-3, 1.2
    ideal = tool_tip(PAPER, None, x, y, theta)
    lever = ideal - np.array([x, 0.0])
    eps = a * x / HALF_TRAVEL
    expected = np.array([-lever[1], lever[0]]) * math.sin(eps) + lever * (math.cos(eps) - 1)
    np.testing.assert_allclose(tool_tip(PAPER, errors, x, y, theta) - ideal, expected, atol=1e-13)


def test_x_roll_moves_the_tip_sideways_by_offset_times_roll():
    a, h = 50e-6, 60e-3
    errors = _only({"linear.roll_rad": a, "linear.abbe_offset_x_m": h}, x=LINEAR)
    err = tool_tip(PAPER, errors, HALF_TRAVEL, 0.0, 0.0) - tool_tip(
        PAPER, None, HALF_TRAVEL, 0.0, 0.0
    )
    np.testing.assert_allclose(err, (0.0, -h * math.sin(a)), atol=1e-12)


def test_straightness_is_lateral_zero_at_the_ends_with_its_peak_magnitude():
    errors = realise(zero_budget().with_terms({"linear.straightness_m": 1e-6}), seed=4)
    errors = replace(errors, y=AxisShapes())  # X's straightness alone
    x = np.linspace(-HALF_TRAVEL, HALF_TRAVEL, 2001)
    err = tool_tip(PAPER, errors, x, 0.0, 0.0) - tool_tip(PAPER, None, x, 0.0, 0.0)
    np.testing.assert_allclose(err[:, 0], 0.0, atol=1e-15)
    assert np.max(np.abs(err[:, 1])) == pytest.approx(1e-6, rel=1e-3)
    assert abs(err[0, 1]) < 1e-15 and abs(err[-1, 1]) < 1e-15


def test_scale_error_and_screw_expansion_are_axial_and_proportional_to_travel():
    errors = _only({"linear.scale_error": 50e-6})
    x = np.linspace(-HALF_TRAVEL, HALF_TRAVEL, 7)
    err = tool_tip(PAPER, errors, x, 0.0, 0.3) - tool_tip(PAPER, None, x, 0.0, 0.3)
    np.testing.assert_allclose(err, np.stack([50e-6 * x, 0 * x], -1), atol=1e-15)
    warm = _only({"thermal.screw_expansion_per_k": 11.7e-6, "thermal.warmup_k": 2.0})
    t = 1e6  # fully warm: ΔT = 2 K
    err = tool_tip(PAPER, warm, 0.0, 5e-3, 0.3, t) - tool_tip(PAPER, None, 0.0, 5e-3, 0.3)
    along = np.array([math.sin(PAPER.gamma), math.cos(PAPER.gamma)])
    np.testing.assert_allclose(err, 11.7e-6 * 2.0 * 5e-3 * along, rtol=1e-9)


def _harmonics(values):
    """Amplitudes of the harmonics k = 0.. of samples over one revolution."""
    spectrum = np.fft.rfft(values) / len(values)
    amp = 2 * np.abs(spectrum)
    amp[0] /= 2
    return amp


THETA = np.linspace(0.0, 2 * math.pi, 72, endpoint=False)  # the paper's 72 poses at 5°


def _in_y_carriage_frame(err):
    """Robot-frame vectors in the Y carriage frame (the robot frame turned by −γ)."""
    c, s = math.cos(PAPER.gamma), math.sin(PAPER.gamma)
    return err @ np.array([[c, s], [-s, c]])


def test_runout_alone_is_the_once_per_revolution_harmonic_about_the_ideal_circle():
    errors = realise(zero_budget().with_terms({"rotary.runout_1_m": 1e-6}), seed=5)
    err = tool_tip(PAPER, errors, 0.0, 0.0, THETA) - tool_tip(PAPER, None, 0.0, 0.0, THETA)
    err = _in_y_carriage_frame(err)
    for axis in (0, 1):
        amp = _harmonics(err[:, axis])
        assert amp[1] == pytest.approx(1e-6, rel=1e-9)
        assert np.delete(amp, 1).max() < 1e-15
    twice = realise(zero_budget().with_terms({"rotary.runout_2_m": 0.3e-6}), seed=5)
    err = tool_tip(PAPER, twice, 0.0, 0.0, THETA) - tool_tip(PAPER, None, 0.0, 0.0, THETA)
    err = _in_y_carriage_frame(err)
    amp = _harmonics(err[:, 0])
    assert amp[2] == pytest.approx(0.3e-6, rel=1e-9) and np.delete(amp, 2).max() < 1e-15


def test_wobble_moves_the_tip_by_tip_height_times_tilt_once_per_revolution():
    h = 20e-3
    errors = realise(
        zero_budget().with_terms({"rotary.wobble_1_rad": 50e-6, "rotary.tip_height_m": h}), seed=6
    )
    err = tool_tip(PAPER, errors, 0.0, 0.0, THETA) - tool_tip(PAPER, None, 0.0, 0.0, THETA)
    err = _in_y_carriage_frame(err)
    for axis in (0, 1):
        amp = _harmonics(err[:, axis])
        assert amp[1] == pytest.approx(h * 50e-6, rel=1e-6)  # 1 µm
        assert np.delete(amp, 1).max() < 1e-3 * amp[1]


def test_angular_encoder_error_moves_the_tip_tangentially_by_l_times_the_error():
    errors = realise(zero_budget().with_terms({"rotary.angle_error_2_rad": 50e-6}), seed=8)
    ideal = tool_tip(PAPER, None, 0.0, 0.0, THETA)
    err = tool_tip(PAPER, errors, 0.0, 0.0, THETA) - ideal
    radial = np.sum(err * ideal, axis=1) / PAPER.length
    tangential = (ideal[:, 0] * err[:, 1] - ideal[:, 1] * err[:, 0]) / PAPER.length
    assert np.max(np.abs(radial)) < PAPER.length * 50e-6**2  # second order only
    amp = _harmonics(tangential)
    assert amp[2] == pytest.approx(PAPER.length * 50e-6, rel=1e-6)
    assert np.delete(amp, 2).max() < 1e-6 * amp[2]


def test_tool_drift_moves_the_tip_about_the_rotation_centre_by_sensitivity_times_dt():
    s = 0.46e-6
    terms = {"thermal.tool_drift_m_per_k": s, "thermal.warmup_k": 1.0}
    errors = _only(terms, tool_direction=0.4)
    tau_w = errors.budget.thermal.warmup_time_constant_s
    d_t = 1.0 - math.exp(-1.0)  # ΔT one time constant after power-on
    cold = tool_tip(PAPER, errors, 0.0, 0.0, THETA, 0.0)
    warm = tool_tip(PAPER, errors, 0.0, 0.0, THETA, tau_w)
    moved = np.linalg.norm(warm - cold, axis=1)
    np.testing.assert_allclose(moved, s * d_t, rtol=1e-9)
    # the rotation centre (the mean of the circle) does not move; L and τ do
    np.testing.assert_allclose(warm.mean(axis=0), cold.mean(axis=0), atol=1e-15)
    r_cold = np.linalg.norm(cold - cold.mean(axis=0), axis=1)
    r_warm = np.linalg.norm(warm - warm.mean(axis=0), axis=1)
    assert r_warm.mean() - r_cold.mean() == pytest.approx(
        s * d_t * math.cos(0.4 - PAPER.tau), rel=1e-2
    )


def test_tool_rotation_and_expansion_change_tau_and_l():
    terms = {
        "thermal.tool_rotation_rad_per_k": 5e-6,
        "thermal.tool_expansion_per_k": 23e-6,
        "thermal.warmup_k": 2.0,
    }
    errors = _only(terms)
    warm = tool_tip(PAPER, errors, 0.0, 0.0, 0.0, 1e7)
    expected = ideal_tool_tip(
        Geometry(PAPER.gamma, PAPER.length * (1 + 46e-6), PAPER.tau + 10e-6), 0.0, 0.0, 0.0
    )
    np.testing.assert_allclose(warm, expected, atol=1e-16)


def test_temperature_history_warm_up_and_room_cycle():
    th = (
        zero_budget().with_terms({"thermal.warmup_k": 1.0, "thermal.room_amplitude_k": 0.5}).thermal
    )
    assert temperature(0.0, th) == pytest.approx(293.15)
    assert delta_temperature(1800.0, th, room_phase=0.0) == pytest.approx(
        1 - math.exp(-1) + 0.5 * math.sin(2 * math.pi * 1800 / 86400)
    )
    assert delta_temperature(86400.0 / 4, th, room_phase=0.0) == pytest.approx(
        1 - math.exp(-12) + 0.5
    )
    assert delta_temperature(-10.0, th) == 0.0  # before power-on: as at power-on


def test_two_seeds_are_two_stages_of_the_same_make():
    bench = load_budget("bench")
    one, two, again = realise(bench, 1), realise(bench, 2), realise(bench, 1)
    assert one == again
    assert one.x != two.x and one.rotary != two.rotary and one.room_phase != two.room_phase
    x, y, theta = _random_joints(np.random.default_rng(0), 500)
    e1 = tool_tip(PAPER, one, x, y, theta, 600.0) - tool_tip(PAPER, None, x, y, theta)
    e2 = tool_tip(PAPER, two, x, y, theta, 600.0) - tool_tip(PAPER, None, x, y, theta)
    np.testing.assert_array_equal(
        e1, tool_tip(PAPER, again, x, y, theta, 600.0) - tool_tip(PAPER, None, x, y, theta)
    )
    assert np.max(np.abs(e1 - e2)) > 1e-6
    # same make: the shapes' peaks are the budget's magnitudes for either seed
    u = np.linspace(-HALF_TRAVEL, HALF_TRAVEL, 4001)
    from xyt_sim.errors import axis_error_motion

    for errors in (one, two):
        m = axis_error_motion(errors.x, bench.linear, u)
        assert np.max(np.abs(m.pitch)) == pytest.approx(bench.linear.pitch_rad, rel=1e-3)
        assert np.max(np.abs(m.yaw)) == pytest.approx(bench.linear.yaw_rad, rel=1e-3)
