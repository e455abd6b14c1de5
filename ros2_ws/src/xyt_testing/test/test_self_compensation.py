"""The self model's located frame, its uncertainty and its compensated validation, against the
simulated bench's truth (xyt_sim; no ROS).

The self model is validated in the robot frame located at validation time from the tool
tip's images at Θ = 0 / π (IV-B-1): its measured error goes with p − p_c (the frame is
located with the same γ), adds the frame's own errors (origin, λ, ζ), and, compensated,
takes γ combined with the classical extended model's and L, τ from the probe's images.
"""

import dataclasses
import math

import numpy as np
import pytest
from xyt_core.model.kinematics import (
    CameraParameters,
    KinematicParameters,
    image_to_robot,
    joints_for_tool_tip,
)
from xyt_core.model.uncertainty import (
    LocatedFrame,
    Repeatability,
    combine_estimate,
    located_tool_tip_covariance,
    radial_sigma,
)
from xyt_core.protocol.procedures import (
    jacobian_from_increments,
    zeta_from_jacobian,
    zeta_sigma_from_increments,
)
from xyt_core.protocol.run_classical import ClassicalRequest, run_classical
from xyt_core.protocol.run_scale import ScaleRequest, run_scale
from xyt_core.protocol.run_self import SelfRequest, run_self
from xyt_core.protocol.run_validate import ValidateRequest, run_validate
from xyt_core.protocol.sequences import (
    RobotFrameProbe,
    ScalePath,
    locate_robot_frame,
    origin_with_displacement,
    probe_tool_vector,
)
from xyt_core.protocol.session import CalibrationSession, IdentificationRunner, SessionSettings
from xyt_core.protocol.state import CalibrationState
from xyt_core.records.calibration import Calibration
from xyt_core.records.store import CalibrationStore
from xyt_sim.chain import Geometry, ideal_tool_tip, tool_tip
from xyt_sim.optics import ideal_image_point, image_point
from xyt_testing.sim_bench import CAMERA, GEOMETRY, SimRig, bench

CENTROID_PX = 0.1
REP = Repeatability(0.1e-6, 2e-6)


def _robot(x, y, gamma=GEOMETRY.gamma):
    """The rotation centre at joints (X, Y) in the robot frame (xyt_sim's chain, L = 0)."""
    g0 = Geometry(gamma, 0.0, 0.0)
    return ideal_tool_tip(g0, x, y, 0.0)


def test_zeta_sigma_matches_the_scatter_of_zeta_over_repeated_scale_paths():
    rng = np.random.default_rng(4)
    poses = ScalePath.centred(300e-6, 210e-6).poses()
    joints = np.array([[p.x, p.y] for p in poses])
    clean = ideal_image_point(_robot(joints[:, 0], joints[:, 1]), CAMERA)
    zetas, sigmas = [], []
    for _ in range(400):
        w = clean + rng.normal(0.0, CENTROID_PX, clean.shape)
        zetas.append(zeta_from_jacobian(jacobian_from_increments(joints, w)))
        sigmas.append(zeta_sigma_from_increments(joints, w))
    assert np.mean(sigmas) == pytest.approx(np.std(zetas), rel=0.15)
    # the X stage direction is the camera's ζ plus γ's share of the Y moves: unbiased
    assert abs(np.mean(zetas) - CAMERA.zeta) < 4 * np.std(zetas) / math.sqrt(len(zetas)) + 1e-5
    assert math.isnan(zeta_sigma_from_increments(joints[:3], clean[:3]))


def test_combine_estimate_is_the_inverse_variance_combination():
    cov = np.array([[4.0, 1.0, 0.5], [1.0, 9.0, 0.0], [0.5, 0.0, 1.0]]) * 1e-8
    cal = Calibration(
        method="self", gamma=0.01, length=87e-6, tau=4.3,
        parameter_names=("gamma", "length", "tau"),
        std_dev=tuple(np.sqrt(np.diag(cov))), covariance=tuple(map(tuple, cov)),
    )  # fmt: skip
    out = combine_estimate(cal, "gamma", 0.02, 1e-4)  # σ_b² = 1e-8, σ_a² = 4e-8
    assert out.gamma == pytest.approx(0.2 * 0.01 + 0.8 * 0.02)
    c = out.covariance_matrix()
    assert c[0, 0] == pytest.approx(4e-8 * 1e-8 / 5e-8)
    assert c[0, 1] == pytest.approx(0.2 * 1e-8) and c[1, 0] == c[0, 1]
    assert c[1, 1] == cov[1, 1] and out.sigma("gamma") == pytest.approx(math.sqrt(0.8e-8))
    assert combine_estimate(cal, "gamma", 0.02, math.nan) is cal
    assert combine_estimate(cal, "zeta", 0.02, 1e-4) is cal


def _images(geometry, errors, poses, t_s=0.0):
    tips = np.array([tool_tip(geometry, errors, p.x, p.y, p.theta, t_s) for p in poses])
    return tips, np.array([image_point(tip, CAMERA, errors, t_s) for tip in tips])


def test_probe_tool_vector_is_the_tool_vector_now_and_removes_a_models_displacement():
    probe = RobotFrameProbe(x=300e-6, y=210e-6, dx=100e-6)
    drifted = Geometry(GEOMETRY.gamma, 87.3e-6, GEOMETRY.tau + 0.004)  # a drifted tool
    _, w = _images(drifted, None, probe.poses())
    loc = locate_robot_frame(probe, w, drifted.gamma, CAMERA.scale_m_per_px, CAMERA.zeta)
    t = probe_tool_vector(loc)
    a = probe.theta0 - drifted.gamma + drifted.tau
    np.testing.assert_allclose(t, drifted.length * np.array([math.cos(a), math.sin(a)]), atol=1e-12)

    # the bench's error motions move the tips: the truth's displacement at the probe poses
    # (xyt_sim: true tip − the DH tip) given, the DH tool vector comes out again
    sim = bench(2, {"thermal.warmup_k": 0.0, "thermal.room_amplitude_k": 0.0})
    tips, w = _images(GEOMETRY, sim.errors, probe.poses())
    dh = np.array([ideal_tool_tip(GEOMETRY, p.x, p.y, p.theta) for p in probe.poses()])
    loc = locate_robot_frame(probe, w, GEOMETRY.gamma, CAMERA.scale_m_per_px, CAMERA.zeta)
    a = probe.theta0 - GEOMETRY.gamma + GEOMETRY.tau
    truth = GEOMETRY.length * np.array([math.cos(a), math.sin(a)])
    lens = 2e-9  # the lens's share at these image points
    assert np.hypot(*(probe_tool_vector(loc, tips - dh) - truth)) < lens
    assert np.hypot(*(probe_tool_vector(loc) - truth)) > 20 * lens  # without it, off
    with pytest.raises(ValueError, match="4 finite"):
        probe_tool_vector(loc, np.zeros((3, 2)))


def test_origin_with_the_models_displacement_maps_the_true_tip_at_the_probe_theta():
    # only the second run-out harmonic (the same at Θ0 and Θ0 + π): it moves the mean of the
    # probe pair's images, which locate_robot_frame reads as eq. 1's rotation centre
    off = {
        "linear": dict.fromkeys(("pitch_rad", "yaw_rad", "roll_rad", "straightness_m",
                                 "scale_error"), 0.0),
        "rotary": {**dict.fromkeys(("runout_1_m", "wobble_1_rad", "wobble_2_rad",
                                    "angle_error_1_rad", "angle_error_2_rad",
                                    "angle_error_3_rad"), 0.0), "runout_2_m": 1.0e-6},
        "thermal": dict.fromkeys(("warmup_k", "room_amplitude_k"), 0.0),
        "camera": dict.fromkeys(("distortion_k1", "distortion_k2", "scale_gradient"), 0.0),
    }  # fmt: skip
    sim = bench(1, off)
    probe = RobotFrameProbe(x=300e-6, y=210e-6, dx=100e-6)
    tips, w = _images(GEOMETRY, sim.errors, probe.poses())
    dh = np.array([ideal_tool_tip(GEOMETRY, p.x, p.y, p.theta) for p in probe.poses()])
    displacement = tips - dh
    assert np.hypot(*displacement[:2].mean(axis=0)) > 0.2e-6  # the harmonic moves the centre
    loc = locate_robot_frame(probe, w, GEOMETRY.gamma, CAMERA.scale_m_per_px, CAMERA.zeta)
    # test points at the probe's Θ: the image of the true tip, read through the located frame,
    # must be the true tip (the model is the truth here: DH plus the true displacement)
    joints = [(220e-6, 150e-6), (360e-6, 270e-6), (40e-6, 30e-6)]
    true = np.array([tool_tip(GEOMETRY, sim.errors, x, y, probe.theta0, 0.0) for x, y in joints])
    seen = np.array([image_point(t, CAMERA, sim.errors, 0.0) for t in true])

    def read(u0v0):
        cam = CameraParameters(CAMERA.scale_m_per_px, CAMERA.zeta, *u0v0)
        return np.array([image_to_robot(s, cam) for s in seen])

    off_plain = np.max(np.hypot(*(read((loc.u0, loc.v0)) - true).T))
    off_model = np.max(np.hypot(*(read(origin_with_displacement(loc, displacement)) - true).T))
    assert off_plain > 0.2e-6 and off_model < 0.02e-6, (off_plain, off_model)
    with pytest.raises(ValueError, match="4 finite"):
        origin_with_displacement(loc, np.zeros((2, 2)))


def test_located_covariance_matches_the_monte_carlo_scatter_of_the_measured_error():
    """Model (γ, L, τ), λ and ζ errors, probe and test-point scatter and centroid noise drawn
    around xyt_sim's ideal chain and camera; the error measured through the located frame."""
    rng = np.random.default_rng(7)
    kin_cov = np.diag([(2e-3) ** 2, (0.06e-6) ** 2, (1e-3) ** 2])
    lam, lam_sigma, zeta_sigma = CAMERA.scale_m_per_px, 6e-10, 3e-4
    probe = RobotFrameProbe(x=300e-6, y=210e-6, dx=100e-6)
    frame = LocatedFrame(probe.x, probe.y, 0.0, lam, lam_sigma, zeta_sigma, CENTROID_PX)
    targets = [(360e-6, 30e-6), (40e-6, 270e-6), (200e-6, 150e-6)]
    truth = np.array([GEOMETRY.gamma, GEOMETRY.length, GEOMETRY.tau])
    n = 1500
    errs = np.zeros((len(targets), n, 2))

    def seen(q):  # the true tip after a move's scatter, imaged with centroid noise
        q = np.asarray(q, float) + rng.normal(0, [REP.linear_m, REP.linear_m, REP.rotary_rad])
        tip = ideal_tool_tip(GEOMETRY, *q)
        return ideal_image_point(tip, CAMERA) + rng.normal(0, CENTROID_PX, 2)

    for k in range(n):
        g, length, tau = rng.multivariate_normal(truth, kin_cov)
        w = np.array([seen((p.x, p.y, p.theta)) for p in probe.poses()])
        lam_hat = lam + rng.normal(0, lam_sigma)
        zeta_hat = CAMERA.zeta + rng.normal(0, zeta_sigma)
        loc = locate_robot_frame(probe, w, g, lam_hat, zeta_hat)
        cam = CameraParameters(lam_hat, loc.zeta, loc.u0, loc.v0)
        model = KinematicParameters(g, length, tau)
        for i, target in enumerate(targets):
            x, y = joints_for_tool_tip(target, 0.0, model)
            errs[i, k] = image_to_robot(seen((x, y, 0.0)), cam) - np.array(target)
    kin = KinematicParameters(*truth)
    for i, target in enumerate(targets):
        x, y = joints_for_tool_tip(target, 0.0, kin)
        cov = located_tool_tip_covariance(x, y, 0.0, kin, kin_cov, frame, REP)[0]
        cov = cov + (CENTROID_PX * lam) ** 2 * np.eye(2)  # the measurement's own centroid
        measured = math.sqrt(float((errs[i] ** 2).sum(-1).mean()))
        assert float(radial_sigma(cov)) == pytest.approx(measured, rel=0.1), target
    # γ enters through p − p_c: at the probe's own Y its share vanishes
    x, y = joints_for_tool_tip((300e-6, 210e-6), 0.0, kin)
    only_gamma = np.diag([(2e-3) ** 2, 0.0, 0.0])
    quiet = LocatedFrame(probe.x, probe.y, 0.0, lam, 0.0, 0.0, 0.0)
    cov = located_tool_tip_covariance(x, y, 0.0, kin, only_gamma, quiet)[0]
    assert float(radial_sigma(cov)) < 2e-3 * 2 * GEOMETRY.length


def _replica(seed: int, tmp_path):
    """benchmarks/accuracy.py --quick's self-model steps, ROS-free on SimRig."""
    rig = SimRig(bench(seed, noise_seed=100 + seed))
    state = CalibrationState(
        CalibrationStore(tmp_path / "store"), conditions=lambda: (rig.t, math.nan)
    )
    (tmp_path / "sessions").mkdir()
    (tmp_path / "reports").mkdir()
    settings = {"s": SessionSettings()}

    def run(sequence, fn, req):
        session = CalibrationSession(
            sequence, rig, state, IdentificationRunner(), sessions_dir=tmp_path / "sessions",
            reports_dir=tmp_path / "reports", settings=settings["s"],
        )  # fmt: skip
        return session.run(fn, req)

    run("scale", run_scale, ScaleRequest(apply=True))
    run("self", run_self, SelfRequest(poses=24, theta_step=math.radians(15), apply=True))
    plain = run("validate", run_validate, ValidateRequest(model="self", cycles=5)).summary
    settings["s"] = dataclasses.replace(settings["s"], error_model="extended")
    run("classical", run_classical, ClassicalRequest(measurements=300))
    compensated = run("validate", run_validate, ValidateRequest(model="self", cycles=5)).summary
    return plain, compensated, state


def _predicted_over_measured(summary) -> float:
    """As benchmarks/accuracy.py: mean predicted σ (plus the measurement's centroid) over the
    measured RMS error."""
    noise = CENTROID_PX * summary.scale
    predicted = np.mean([math.hypot(p, math.sqrt(2) * noise) for p in summary.predicted_sigma_m])
    err2 = np.concatenate([((p.attained - p.commanded) ** 2).sum(-1) for p in summary.iso.points])
    return float(predicted / math.sqrt(err2.mean()))


def test_compensated_self_model_takes_the_classical_gamma_and_the_probes_tool(tmp_path):
    # budget seed 2: the quick self-calibration's γ is 5 σ off (the axes' curvature over its
    # 2L circle), and the tool drifts between the self-calibration and the validation
    plain, compensated, state = _replica(2, tmp_path)
    assert plain.ap_max_m > 1.5e-6  # γ's error across the test points
    assert compensated.ap_max_m < 0.6e-6 and compensated.ap_max_m < plain.ap_max_m / 3
    assert "combined" in compensated.compensated and "re-anchored" in compensated.compensated
    # the plain prediction misses γ's bias (5 σ) but not the frame's own errors
    assert all(s > 0.2e-6 for s in compensated.predicted_sigma_m)
    assert 0.5 < _predicted_over_measured(compensated) < 1.5
    # the compensated frame is not kept as the self model's: its γ is not the self model's
    self_cal = state.latest["self"]
    assert "combined" not in str(self_cal.extra) and self_cal.gamma != pytest.approx(
        GEOMETRY.gamma, abs=1e-3
    )
