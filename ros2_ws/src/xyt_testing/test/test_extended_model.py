"""Extended error model on the simulated bench (xyt_sim truth): each term recovers its true
value within 3σ when present and is dropped when absent; held-out AP improves ≥ 4× over the
plain model; more terms than data is an identifiability error; the model is data."""

from __future__ import annotations

import math

import numpy as np
import pytest
import yaml
from xyt_core.identification.extended_basis import ExtendedModelError, IdentifiabilityError
from xyt_core.identification.extended_fit import ClassicalData
from xyt_core.identification.extended_model import (
    ExtendedModel,
    classical_extended_trajectory,
    fit_extended,
)
from xyt_core.identification.extended_selection import select_model
from xyt_core.identification.solver import identify_classical
from xyt_core.model.kinematics import joints_for_image_point
from xyt_core.protocol.synthetic import classical_trajectory
from xyt_testing.sim_bench import (
    CAMERA,
    axis_truth,
    bench,
    rotary_truth,
    scale_from_moves,
    validate,
    validation_targets,
)

#: Terms made detectable: the guide shapes vary 10x faster (1.5 mm travel), lens k1 and
#: the scale gradient ×50 (the bench's own are ~0.01 px over the calibrated area).
PRESENT = {
    "linear.travel_m": 1.5e-3,
    "camera.distortion_k1": 0.05,
    "camera.distortion_k2": 0.0,
    "camera.scale_gradient": 0.01,
}


def _calibrate(sim, points_per_side=5):
    x, y, th = classical_extended_trajectory(points_per_side=points_per_side)
    xr, yr, tr, u, v = sim.measure(x, y, th)
    lam = scale_from_moves(sim, xr, yr, tr, u, v).scale
    plain = identify_classical(xr, yr, tr, u, v, lam)
    data = ClassicalData(xr, yr, tr, u, v, lam)
    return data, plain, select_model(data, plain.values)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_each_kept_term_recovers_its_true_value_within_3_sigma(seed):
    sim = bench(seed, PRESENT)
    data, _, model = _calibrate(sim, points_per_side=7)
    ref = model.reference
    at = axis_truth(sim, ref)
    a = sim.errors.scale_gradient_direction
    truth = {
        **at,
        **rotary_truth(sim, ref.x_ref, ref.y_ref),
        "lens_k1": np.array([0.05]),
        "scale_gradient": 0.01 * np.array([math.cos(a), math.sin(a)]),
        # lambda from eq. 7 times the true axis slopes, relative to the true lambda
        "axis_scale": (data.scale / CAMERA.scale_m_per_px)
        * (1 + np.array([at["x_slope"][0], at["y_slope"][1]]))
        - 1,
    }
    for name in ("rotary_1", "rotary_2", "x_axis_2", "axis_scale", "lens_k1", "scale_gradient"):
        assert name in model.terms, (name, [r.reason for r in model.reports])
    for name in model.terms:
        value, sigma = model.term(name)
        z = (value - truth[name]) / sigma
        assert np.all(np.abs(z) < 3.0), (name, value, truth[name], sigma)


ABSENT = {
    "rotary_1": {"rotary.runout_1_m": 0, "rotary.wobble_1_rad": 0, "rotary.angle_error_2_rad": 0},
    "rotary_2": {
        "rotary.runout_2_m": 0,
        "rotary.wobble_2_rad": 0,
        "rotary.angle_error_1_rad": 0,
        "rotary.angle_error_3_rad": 0,
    },
    "lens_k1": {**PRESENT, "camera.distortion_k1": 0.0},
    "scale_gradient": {**PRESENT, "camera.scale_gradient": 0.0},
}


@pytest.mark.parametrize("term", sorted(ABSENT))
def test_a_term_zeroed_in_the_budget_is_dropped_with_its_reason(term):
    for seed in (1, 2, 3):
        _, _, model = _calibrate(bench(seed, ABSENT[term]))
        assert term not in model.terms
        report = next(r for r in model.reports if r.name == term)
        assert not report.kept and report.reason.startswith("dropped")
        assert ("z =" in report.reason) or ("BIC" in report.reason)


def test_terms_that_fail_alone_enter_as_a_pair_with_their_true_values():
    # budget seed 5: each rotary harmonic alone fails the held-out test (z < 3), the pair
    # passes; the greedy step alone leaves both out and the held-out error 4x higher
    sim = bench(5)
    data, plain, model = _calibrate(sim)
    greedy = select_model(data, plain.values, pairs=False)
    assert not {"rotary_1", "rotary_2"} & set(greedy.terms)
    assert {"rotary_1", "rotary_2"} <= set(model.terms)
    for name in ("rotary_1", "rotary_2"):
        report = next(r for r in model.reports if r.name == name)
        assert "as the pair rotary_1 + rotary_2" in report.reason
    assert greedy.selection["cv_rms_px"] > 3.0 * model.selection["cv_rms_px"]
    truth = rotary_truth(sim, model.reference.x_ref, model.reference.y_ref)
    for name in ("rotary_1", "rotary_2"):
        value, sigma = model.term(name)
        assert np.all(np.abs((value - truth[name]) / sigma) < 3.0), (name, value, truth[name])


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_held_out_ap_improves_at_least_4x_over_plain_and_stays_below_half_a_micrometre(seed):
    sim = bench(seed)
    data, plain, model = _calibrate(sim)
    assert {"rotary_1", "rotary_2"} <= set(model.terms)
    targets, thetas = validation_targets()
    sp, _ = validate(
        sim,
        lambda w, t: joints_for_image_point(w, t, plain.parameters, plain.camera),
        targets,
        thetas,
        data.scale,
    )
    se, _ = validate(sim, model.joints_for_image_point, targets, thetas, data.scale)
    assert se.ap_max <= 0.5e-6
    assert sp.ap_max >= 4.0 * se.ap_max, (sp.ap_max, se.ap_max)


def test_more_terms_than_data_is_an_identifiability_error_not_an_answer():
    sim = bench(1)
    x, y, th = classical_extended_trajectory(thetas=2, points_per_side=2)  # 8 measurements
    xr, yr, tr, u, v = sim.measure(x, y, th)
    data = ClassicalData(xr, yr, tr, u, v, CAMERA.scale_m_per_px)
    base = [-0.0096, 86.9e-6, 4.31, -0.025, 841.093, 157.548]
    with pytest.raises(IdentifiabilityError, match="not identifiable: .* unknowns .* equations"):
        fit_extended(data, ["rotary_1", "rotary_2", "x_axis_2", "y_axis_2", "axis_scale"], base)
    # 4 Theta values: rotary_1 + rotary_2 + L, tau, w0 have 10 unknown offsets, 8 known
    x, y, th = classical_trajectory(400, squares=4)
    xr, yr, tr, u, v = sim.measure(x, y, th)
    data = ClassicalData(xr, yr, tr, u, v, CAMERA.scale_m_per_px)
    with pytest.raises(IdentifiabilityError, match="cannot separate .*rotary"):
        fit_extended(data, ["rotary_1", "rotary_2"], base)
    # and selection leaves them out, saying why: without the held-out Theta the training
    # folds cannot determine rotary_2 at all (its held-out error explodes), though the
    # BIC on all data would have taken it
    model = select_model(data, base, ["rotary_1", "rotary_2"])
    assert model.terms == ()
    r2 = next(r for r in model.reports if r.name == "rotary_2")
    assert r2.cv_rms_px > 100 * r2.cv_rms_without_px and r2.delta_bic < 0
    assert "held-out gain" in r2.reason


def test_model_is_data_round_trip_and_refusals():
    data, _, model = _calibrate(bench(2))
    doc = yaml.safe_load(yaml.safe_dump(model.to_dict()))
    again = ExtendedModel.from_dict(doc)
    x, y, th = data.x[:20], data.y[:20], data.theta[:20] + 0.3
    np.testing.assert_allclose(again.image_point(x, y, th), model.image_point(x, y, th), atol=1e-9)
    assert doc["version"] == "xyt_extended_model/1"
    for name in model.terms:
        assert set(doc["terms"][name]["values"]) == set(doc["terms"][name]["std_dev"])
    assert len(doc["reports"]) == 9
    bad = dict(doc, version="xyt_extended_model/0")
    with pytest.raises(ExtendedModelError, match="version"):
        ExtendedModel.from_dict(bad)
    with pytest.raises(ExtendedModelError, match="unknown term"):
        ExtendedModel.from_dict(dict(doc, terms={"warp_drive": {}}))


def test_inverse_kinematics_inverts_the_corrected_forward_kinematics():
    _, _, model = _calibrate(bench(3, PRESENT), points_per_side=7)
    rng = np.random.default_rng(0)
    w = np.stack([rng.uniform(350, 650, 40), rng.uniform(250, 500, 40)], -1)
    th = rng.uniform(0, 2 * math.pi, 40)
    x, y = model.joints_for_image_point(w, th)
    np.testing.assert_allclose(model.image_point(x, y, th), w, atol=1e-6)
    p = model.tool_tip(x, y, th)
    x2, y2 = model.joints_for_tool_tip(p, th)
    np.testing.assert_allclose(np.stack([x2, y2], -1), np.stack([x, y], -1), atol=1e-11)


def test_residual_lut_is_kept_only_when_it_lowers_the_held_out_error():
    # bench: nothing left for a table after the terms: dropped, with its CV numbers
    _, _, model = _calibrate(bench(1))
    lut = model.selection["lut"]
    assert lut["kept"] is False and model.lut is None
    assert lut["cv_rms_px"] > 0.95 * lut["cv_rms_without_px"]
    # strong k2 distortion with no lens term allowed: the image-space table takes it
    sim = bench(1, {"camera.distortion_k1": 0.0, "camera.distortion_k2": 2.0})
    x, y, th = classical_extended_trajectory(points_per_side=7)
    xr, yr, tr, u, v = sim.measure(x, y, th)
    lam = scale_from_moves(sim, xr, yr, tr, u, v).scale
    plain = identify_classical(xr, yr, tr, u, v, lam)
    data = ClassicalData(xr, yr, tr, u, v, lam)
    model = select_model(data, plain.values, ["rotary_1", "rotary_2", "axis_scale"])
    assert model.lut is not None, model.selection["lut"]
    assert model.lut.cv_rms_px < 0.95 * model.lut.cv_rms_without_px
    again = ExtendedModel.from_dict(yaml.safe_load(yaml.safe_dump(model.to_dict())))
    np.testing.assert_allclose(again.image_point(xr, yr, tr), model.image_point(xr, yr, tr))
