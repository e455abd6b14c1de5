"""Optimal design: predicted σ against Monte Carlo identifications, truth, refusals, bench time."""

import math

import numpy as np
import pytest
from xyt_core.design.bench_time import BenchTiming
from xyt_core.design.information import DESIGN_NOISE, predict_classical
from xyt_core.design.optimal import (
    design_classical,
    design_self_calibration,
    paper_classical_design,
    paper_self_calibration_design,
)
from xyt_core.design.result import DesignError, sigma_ratio
from xyt_core.design.search import camera_frames_within, sigma_floor
from xyt_core.identification.solver import identify_classical, identify_self_calibration
from xyt_core.model.kinematics import JointLimits, robot_to_image, tool_tip_position
from xyt_core.model.paper import (
    IMAGE_HEIGHT_PX,
    IMAGE_WIDTH_PX,
    PAPER_CAMERA,
    PAPER_SELF_CALIBRATION,
)
from xyt_core.protocol.synthetic import (
    classical_crb,
    classical_dataset_at,
    classical_trajectory,
    self_calibration_crb,
    self_calibration_dataset,
)

PRIOR = PAPER_SELF_CALIBRATION  # the simulator's truth; here the prior is the truth
CAMERA = PAPER_CAMERA
LIMITS = JointLimits(-7.5e-3, 7.5e-3, -7.5e-3, 7.5e-3, -2 * math.pi, 2 * math.pi)
RUNS = 100  # Monte Carlo identifications: σ estimated to ~7 %


def _normalised(cov):
    """σ on the diagonal, correlations off it: comparable at one tolerance."""
    std = np.sqrt(np.diag(cov))
    out = cov / np.outer(std, std)
    np.fill_diagonal(out, std / std.max())
    return out


def test_presets_predict_the_cramer_rao_bound_of_the_synthetic_model():
    self_preset = paper_self_calibration_design(PRIOR, CAMERA)
    assert len(self_preset) == 72
    crb = self_calibration_crb(
        PRIOR, CAMERA, DESIGN_NOISE, self_preset.x, self_preset.y, self_preset.theta
    )
    np.testing.assert_allclose(_normalised(self_preset.covariance), _normalised(crb), atol=1e-6)
    classical = paper_classical_design(PRIOR, CAMERA)
    x, y, t = classical_trajectory()
    assert len(classical) == 1081 and sorted(classical.x) == sorted(x)
    crb = classical_crb(PRIOR, CAMERA, DESIGN_NOISE, x, y, t)
    np.testing.assert_allclose(_normalised(classical.covariance), _normalised(crb), atol=1e-6)
    # 0.1 um repeatability and 0.1 px centroids: L to 16 nm from 72 poses
    assert self_preset.sigma["length"] == pytest.approx(16.16e-9, rel=1e-3)


def test_self_calibration_design_predicts_the_monte_carlo_sigma():
    design = design_self_calibration(PRIOR, CAMERA, n_points=24, limits=LIMITS)
    assert len(design) == 24 and design.frames == 1
    estimates = []
    for seed in range(RUNS):
        data = self_calibration_dataset(
            PRIOR, CAMERA, DESIGN_NOISE, thetas=design.theta, target_px=design.target_px,
            seed=seed,
        )  # fmt: skip
        estimates.append(identify_self_calibration(data.x, data.y, data.theta, seed=seed).values)
    estimates = np.array(estimates)
    truth = np.array([PRIOR.gamma, PRIOR.length, PRIOR.tau])
    mc_sigma = estimates.std(axis=0, ddof=1)
    predicted = np.array(list(design.sigma.values()))
    np.testing.assert_allclose(mc_sigma, predicted, rtol=0.2)
    # and no bias beyond the Monte Carlo error of the mean
    assert np.all(np.abs(estimates.mean(axis=0) - truth) < 4 * predicted / math.sqrt(RUNS))


def test_classical_design_predicts_the_monte_carlo_sigma_and_recovers_the_truth():
    design = design_classical(
        PRIOR, CAMERA, n_points=60, limits=LIMITS, grid=(9, 7), theta_levels_options=(3,)
    )
    assert len(design) == 60
    # every point keeps the sphere in the field
    w = robot_to_image(tool_tip_position(design.x, design.y, design.theta, PRIOR), CAMERA)
    radius = 100.45e-6 / CAMERA.scale
    assert np.all((w[:, 0] > radius) & (w[:, 0] < IMAGE_WIDTH_PX - 1 - radius))
    assert np.all((w[:, 1] > radius) & (w[:, 1] < IMAGE_HEIGHT_PX - 1 - radius))
    truth = np.array([PRIOR.gamma, PRIOR.length, PRIOR.tau, CAMERA.zeta, CAMERA.u0, CAMERA.v0])
    estimates, reported = [], []
    for seed in range(RUNS):
        data = classical_dataset_at(
            design.x, design.y, design.theta, PRIOR, CAMERA, DESIGN_NOISE, seed=seed
        )
        result = identify_classical(
            data.x, data.y, data.theta, data.u, data.v, CAMERA.scale, seed=seed
        )
        estimates.append(result.values)
        reported.append(result.std_dev)
    estimates = np.array(estimates)
    predicted = np.array(list(design.sigma.values()))
    np.testing.assert_allclose(estimates.std(axis=0, ddof=1), predicted, rtol=0.2)
    # one designed set: the truth within 3 sigma of what the identification reports
    assert np.all(np.abs(estimates[0] - truth) < 3 * reported[0])
    assert np.mean(np.all(np.abs(estimates - truth) < 3 * np.array(reported), axis=1)) > 0.9


def test_designed_self_calibration_recovers_the_truth_within_3_sigma():
    design = design_self_calibration(
        PRIOR, CAMERA, target_sigma={"gamma": 1e-3, "length": 40e-9, "tau": 1e-3}, limits=LIMITS
    )
    assert all(design.sigma[n] <= t for n, t in (("gamma", 1e-3), ("length", 40e-9)))
    data = self_calibration_dataset(
        PRIOR, CAMERA, DESIGN_NOISE, thetas=design.theta, target_px=design.target_px, seed=7
    )
    result = identify_self_calibration(data.x, data.y, data.theta)
    for k, name in enumerate(result.names):
        assert abs(result.values[k] - getattr(PRIOR, name)) < 3 * result.std_dev[k], name


def test_the_paper_sigma_needs_the_paper_count_and_fits_the_bench_time_target():
    preset = paper_self_calibration_design(PRIOR, CAMERA)
    design = design_self_calibration(PRIOR, CAMERA, target_sigma=preset.sigma, limits=LIMITS)
    # evenly spaced poses are D-optimal: fewer than 72 cannot match 72 on gamma
    assert len(design) == 72
    assert all(r <= 1.0 + 1e-9 for r in sigma_ratio(design, preset).values())
    assert design.bench_s <= 30.0
    # half the poses: no parameter as good as the preset's; L at its bound sqrt(2)
    fewer = design_self_calibration(PRIOR, CAMERA, n_points=36, limits=LIMITS)
    ratio = sigma_ratio(fewer, preset)
    assert ratio["length"] >= math.sqrt(2) * 0.999
    assert all(r > 1.0 for r in ratio.values())
    # the A-optimal choice is at least as good as 36 evenly spaced poses (ratios sqrt 2)
    assert sum(r**2 for r in ratio.values()) <= 3 * 2 * (1 + 1e-6)


def test_classical_length_sigma_is_bounded_per_point():
    # dw/dL is a unit vector / lambda at every point: sigma_L >= s lambda / sqrt(N)
    design = design_classical(PRIOR, CAMERA, n_points=100, grid=(9, 7), theta_levels_options=(3,))
    s = math.hypot(DESIGN_NOISE.centroid_sigma_px, DESIGN_NOISE.joint_sigma_m / CAMERA.scale)
    bound = s * CAMERA.scale / math.sqrt(100)
    assert design.sigma["length"] >= 0.999 * bound
    # but the design beats the paper's squares of the same count on the other parameters
    squares = paper_classical_design(PRIOR, CAMERA, measurements=100)
    ratio = sigma_ratio(design, squares)
    assert ratio["gamma"] < 0.8 and ratio["zeta"] < 0.8


def test_unreachable_sigma_is_refused_with_the_best_achievable():
    with pytest.raises(DesignError, match="best achievable with 100 points") as info:
        design_self_calibration(
            PRIOR, CAMERA, target_sigma={"length": 1e-9}, max_points=100, frames_options=(1,)
        )
    best = info.value.best_sigma
    assert info.value.points == 100
    # the best is 100 evenly spaced poses: 16.16 nm * sqrt(72 / 100)
    assert best["length"] == pytest.approx(16.16e-9 * math.sqrt(0.72), rel=0.01)
    assert "length" in str(info.value) and "nm" in str(info.value)
    with pytest.raises(DesignError, match="within 20 bench s"):
        preset = paper_classical_design(PRIOR, CAMERA)
        design_classical(
            PRIOR, CAMERA, target_sigma=preset.sigma, max_bench_s=20.0, grid=(9, 7),
            theta_levels_options=(3,),
        )  # fmt: skip


def test_joint_limits_restrict_the_candidates():
    half = JointLimits(-7.5e-3, 7.5e-3, -7.5e-3, 7.5e-3, 0.0, math.pi)
    design = design_self_calibration(PRIOR, CAMERA, n_points=20, limits=half)
    assert np.all((design.theta >= 0.0) & (design.theta <= math.pi))
    assert half.contains(design.x, design.y, design.theta).all()
    tight = JointLimits(-7.5e-3, 7.5e-3, -7.5e-3, 7.5e-3, 0.0, math.radians(20))
    with pytest.raises(DesignError):
        design_self_calibration(
            PRIOR, CAMERA, target_sigma={"length": 20e-9}, limits=tight, step=math.radians(5)
        )


def test_bad_requests_name_what_is_wrong():
    with pytest.raises(ValueError, match="not both"):
        design_self_calibration(PRIOR, CAMERA, target_sigma={"length": 1e-8}, n_points=10)
    with pytest.raises(ValueError, match="unknown parameters"):
        design_self_calibration(PRIOR, CAMERA, target_sigma={"zeta": 1e-3})
    with pytest.raises(ValueError, match="target σ of length must be > 0"):
        design_self_calibration(PRIOR, CAMERA, target_sigma={"length": 0.0})
    with pytest.raises(ValueError, match="criterion"):
        design_classical(PRIOR, CAMERA, n_points=10, criterion="E")
    with pytest.raises(ValueError, match="velocity_m_s"):
        BenchTiming(velocity_m_s=0.0)


def test_bench_time_model():
    timing = BenchTiming(approach_margin_m=0.0)
    # 1 mm along X at 1 mm/s, 50 ms settling, one 1/7.5 s frame at each end
    t = timing.sequence_s(np.array([0.0, 1e-3]), np.zeros(2), np.zeros(2))
    assert t == pytest.approx(2 * (0.05 + 1 / 7.5) + 1.0)
    # 90 deg at 45 deg/s is the slowest axis
    t = timing.sequence_s(np.zeros(2), np.array([0.0, 1e-4]), np.array([0.0, math.pi / 2]))
    assert t == pytest.approx(2 * (0.05 + 1 / 7.5) + 2.0)
    # with a 5 um unidirectional margin, a move down first goes 5 um beyond
    uni = BenchTiming()
    t = uni.sequence_s(np.array([1e-3, 0.0]), np.zeros(2), np.zeros(2), start=(1e-3, 0.0, 0.0))
    pre, back = (1e-3 + 5e-6) / 1e-3 + 0.05, 5e-6 / 1e-3 + 0.05
    first = 5e-6 / 1e-3 + 0.05 + 5e-6 / 1e-3 + 0.05  # a repeated pose is approached afresh
    assert t == pytest.approx(first + 1 / 7.5 + pre + back + 1 / 7.5)


def test_predicted_covariance_of_a_degenerate_design_is_infinite():
    # Theta constant: L and tau are inseparable from w0
    x, y, t = classical_trajectory(100, squares=1, theta_values=np.array([0.3]))
    cov = predict_classical(x, y, t, PRIOR, CAMERA)
    assert not np.all(np.isfinite(cov))


def test_design_poses_follow_the_visiting_order():
    design = design_classical(PRIOR, CAMERA, n_points=30, grid=(9, 7), theta_levels_options=(3,))
    poses = design.poses()
    assert [p.x for p in poses] == list(design.x)
    assert {p.pose for p in poses} == {0, 1, 2}  # three Theta levels, visited in turn
    assert np.all(np.diff(design.theta) >= 0)
    summary = design.to_dict()
    assert summary["points"] == 30 and summary["theta_levels"] == 3
    assert summary["predicted_sigma"] == design.sigma


def test_sigma_floor_bounds_every_design_of_as_many_frames():
    rng = np.random.default_rng(5)
    floor = sigma_floor("classical", PRIOR, CAMERA, frames=100)
    # the paper's squares, a greedy design and random field points of 100 frames
    squares = paper_classical_design(PRIOR, CAMERA, measurements=100)
    greedy = design_classical(PRIOR, CAMERA, n_points=100, grid=(9, 7), theta_levels_options=(3,))
    two_frames = paper_classical_design(PRIOR, CAMERA, measurements=50, frames=2)
    u = rng.uniform(100, IMAGE_WIDTH_PX - 100, 100)
    v = rng.uniform(100, IMAGE_HEIGHT_PX - 100, 100)
    theta = rng.uniform(0, 2 * math.pi, 100)
    from xyt_core.model.kinematics import joints_for_image_point

    x, y = joints_for_image_point(np.stack([u, v], -1), theta, PRIOR, CAMERA)
    random = predict_classical(x, y, theta, PRIOR, CAMERA)
    for cov in (squares.covariance, greedy.covariance, two_frames.covariance, random):
        for k, name in enumerate(floor):
            assert math.sqrt(cov[k, k]) >= floor[name] * (1 - 1e-9), name
    # sigma_L's floor is the known s lambda / sqrt(N), and the paper's 1081 points sit on it
    s = math.hypot(DESIGN_NOISE.centroid_sigma_px, DESIGN_NOISE.joint_sigma_m / CAMERA.scale)
    assert floor["length"] == pytest.approx(s * CAMERA.scale / 10.0, rel=0.01)
    preset = paper_classical_design(PRIOR, CAMERA)
    at_1081 = sigma_floor("classical", PRIOR, CAMERA, frames=1081)
    assert preset.sigma["length"] == pytest.approx(at_1081["length"], rel=0.01)
    # self: 72 evenly spaced poses are on the floor of L (one frame each)
    self_floor = sigma_floor("self", PRIOR, CAMERA, frames=72)
    paper_self = paper_self_calibration_design(PRIOR, CAMERA)
    assert paper_self.sigma["length"] == pytest.approx(self_floor["length"], rel=0.01)
    assert all(paper_self.sigma[n] >= self_floor[n] * (1 - 1e-9) for n in self_floor)
    with pytest.raises(ValueError, match="frames"):
        sigma_floor("classical", PRIOR, CAMERA, frames=0)
    with pytest.raises(ValueError, match="method"):
        sigma_floor("scale", PRIOR, CAMERA, frames=10)


def test_the_camera_rate_makes_the_paper_sigma_unreachable_in_60_s():
    # 60 s at 7.5 frames/s: 451 frames, settled or on the fly; tau's floor is above the
    # paper protocol's sigma (and L's, with lambda known), whatever the design
    assert camera_frames_within(60.0) == 451
    assert camera_frames_within(0.0) == 1
    with pytest.raises(ValueError):
        camera_frames_within(-1.0)
    preset = paper_classical_design(PRIOR, CAMERA)
    floor = sigma_floor("classical", PRIOR, CAMERA, frames=451)
    assert floor["tau"] / preset.sigma["tau"] == pytest.approx(1.055, abs=0.01)
    assert floor["length"] / preset.sigma["length"] == pytest.approx(1.544, abs=0.01)
    with pytest.raises(DesignError, match="No design can meet it within 60 bench s") as info:
        design_classical(PRIOR, CAMERA, target_sigma=preset.sigma, max_bench_s=60.0,
                         grid=(9, 7), theta_levels_options=(3,))  # fmt: skip
    assert set(info.value.floor) == set(preset.sigma)
    assert "451 frames" in str(info.value) and "tau >=" in str(info.value)
    # a target only the search misses (not the camera) does not blame the camera
    with pytest.raises(DesignError) as info:
        design_classical(PRIOR, CAMERA, target_sigma={"gamma": 4e-5}, max_bench_s=10.0,
                         grid=(9, 7), theta_levels_options=(3,))  # fmt: skip
    assert info.value.floor == {} and "No design can" not in str(info.value)
