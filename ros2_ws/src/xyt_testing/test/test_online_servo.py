"""The one-step servo without a prior model (`servo.CirclePredictor`) on the simulated bench.

λ and ζ are known (the scale factor), nothing else: the tool tip's circle in joint space is
fitted from the first servoed poses and predicts every later pose. Truth comes from xyt_sim
only (`sim_bench.SimRig`: the stage's chain and the optics, with the budget's noise): the
joints that put the true tool tip on the target are found by Newton's method on the
simulator's noise-free physics, never from the code under test.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from xyt_core.identification.solver import identify_self_calibration
from xyt_core.protocol.rig import Recorder, UnidirectionalRig
from xyt_core.protocol.self_collection import collect_self_calibration
from xyt_core.protocol.sequences import self_calibration_poses
from xyt_core.protocol.servo import (
    CirclePredictor,
    correct_servo_residuals,
    image_jacobian,
)
from xyt_sim.budget import load_budget
from xyt_sim.chain import tool_tip
from xyt_sim.errors import realise
from xyt_sim.optics import image_point
from xyt_testing.sim_bench import CAMERA, GEOMETRY, SimBench, SimRig

TARGET = (511.5, 383.5)  # [px] the image centre
START = (300e-6, 210e-6)  # [m] the workspace centre: the first pose's servo start
#: the image Jacobian after the scale factor: λ and ζ known, γ not (0)
JAC = image_jacobian(CAMERA.scale_m_per_px, CAMERA.zeta, 0.0)
#: Bonferroni z of a 1e-4 family rate for k = 3 parameters (calibration_graph.sigma_bound)
BOUND_3 = 4.15


def _bench(budget: str, seed: int) -> SimBench:
    return SimBench(realise(load_budget(budget), seed), seed=100 + seed)


def true_joints(sim: SimBench, theta: float, t_s: float = 0.0) -> np.ndarray:
    """Commanded X, Y [m] that put the true tool tip on TARGET at Θ (noise-free physics):
    the platform lags the commanded joints by half the backlash (every move ends +X, +Y)."""
    lag = 0.5 * sim.budget.linear.backlash_m

    def image(q: np.ndarray) -> np.ndarray:
        tip = tool_tip(sim.geometry, sim.errors, q[0] - lag, q[1] - lag, theta, t_s)
        return np.asarray(image_point(tip, sim.camera, sim.errors, t_s), dtype=float)

    q = np.array(START, dtype=float)
    for _ in range(20):
        w = image(q)
        h = 1e-7
        jac = np.column_stack([(image(q + h * e) - w) / h for e in np.eye(2)])
        step = np.linalg.solve(jac, np.asarray(TARGET) - w)
        q = q + step
        if np.linalg.norm(step) < 1e-12:
            break
    return q


def _one_step(sim: SimBench, poses: int = 72, step_deg: float = 5.0):
    predictor = CirclePredictor(*TARGET, JAC, START)
    rig = SimRig(sim)
    got = collect_self_calibration(
        UnidirectionalRig(rig), self_calibration_poses(poses, math.radians(step_deg)), TARGET,
        START, Recorder("self"), predictor=predictor,
    )  # fmt: skip
    return got, predictor, rig


def _identified(got):
    x, y = correct_servo_residuals(got.x, got.y, got.u, got.v, TARGET, JAC)
    return identify_self_calibration(x, y, np.array(got.theta), seed=4)


def test_the_circle_fitted_on_line_is_the_simulators():
    """On the ideal bench (the DH model exactly, its noise and backlash), the circle fitted
    from the servoed poses at the true γ has the true L, τ − γ and centre; at the assumed
    γ = 0 (no prior) L and the joint-space points it predicts still agree, and τ − γ is
    off by γ/2 (to first order the shear γ leaves half of itself in the rotating term)."""
    sim = _bench("ideal", 1)
    thetas = self_calibration_poses(72)
    truth = np.array([true_joints(sim, float(t)) for t in thetas])
    known_gamma = CirclePredictor(*TARGET, JAC, START, gamma=GEOMETRY.gamma)
    for theta, (x, y) in zip(thetas, truth, strict=True):
        known_gamma.learn(float(theta), float(x), float(y))
    fit = known_gamma.fit()
    assert fit is not None and fit.poses == 72
    assert fit.length == pytest.approx(GEOMETRY.length, abs=1e-9)
    assert fit.tau_minus_gamma == pytest.approx(
        math.remainder(GEOMETRY.tau - GEOMETRY.gamma, 2 * math.pi), abs=1e-5
    )
    for theta, q in zip(thetas, truth, strict=True):  # exact: the model is the truth's
        assert np.hypot(*(np.array(fit.joints(float(theta))) - q)) < 1e-9

    got, predictor, _ = _one_step(sim)
    assert len(got) == 72 and not got.failed
    fit = predictor.fit()
    assert fit is not None and fit.gamma == 0.0 and fit.poses == 72
    # noise: 72 poses of ~0.14 um each give L to ~0.02 um, the phase to ~0.3 mrad
    assert fit.length == pytest.approx(GEOMETRY.length, abs=0.1e-6)
    half = math.remainder(GEOMETRY.tau - GEOMETRY.gamma + GEOMETRY.gamma / 2, 2 * math.pi)
    assert fit.tau_minus_gamma == pytest.approx(half, abs=1.5e-3)
    # after the whole circle, the predictions (the harmonic fit) are the truth's joints
    # to within the noise: far inside the one-step servo's 1 px acceptance (~0.94 um)
    off = [
        np.hypot(*(np.array(predictor.predict(float(t))) - q))
        for t, q in zip(thetas, truth, strict=True)
    ]
    assert max(off) < 0.15e-6, max(off)


def test_each_prediction_lands_on_the_target_after_the_first_two_poses():
    """Replaying the servoed poses one at a time: the prediction made before each pose is
    learned, from the third pose on (the first is servoed from the workspace centre, the
    second from the first's joints), is within twice the acceptance of the truth's joints,
    and within 0.7 of it once four poses are learned (two points 5° apart leave their
    noise, 0.14 µm a pose, amplified in the extrapolation); so too two poses ahead (the
    pipelined rig predicts the next pose before it learns this one)."""
    sim = _bench("ideal", 2)
    got, _, _ = _one_step(sim)
    accept_m = 1.0 * CAMERA.scale_m_per_px
    replay = CirclePredictor(*TARGET, JAC, START)
    x, y = correct_servo_residuals(got.x, got.y, got.u, got.v, TARGET, JAC)
    misses = {1: [], 2: []}
    for n, theta in enumerate(got.theta):
        truth = true_joints(sim, theta)
        if replay.ready:
            misses[1].append(np.hypot(*(np.array(replay.predict(theta)) - truth)))
        if n + 1 < len(got.theta) and replay.ready:
            ahead = true_joints(sim, got.theta[n + 1])
            misses[2].append(np.hypot(*(np.array(replay.predict(got.theta[n + 1])) - ahead)))
        replay.learn(theta, float(x[n]), float(y[n]))
    assert len(misses[1]) == 70
    for ahead, miss in misses.items():
        assert max(miss) < 2.0 * accept_m, (ahead, max(miss))
        assert max(miss[2:]) < 0.7 * accept_m, (ahead, np.round(np.array(miss) / accept_m, 2))
    assert got.frames[2:] == [1] * 70 and got.frames_per_pose <= 1.1, got.frames


def test_without_a_prior_the_bench_takes_about_one_frame_per_pose():
    """The bench budget (guides, run-out, wobble, thermal: terms the model lacks): the
    circle and then the harmonic fit still predict within the acceptance almost always."""
    for seed in (0, 3):
        got, _, _ = _one_step(_bench("bench", seed))
        assert len(got) == 72 and not got.failed
        assert got.frames_per_pose <= 1.3, (seed, got.frames)
        assert max(got.servo_error) <= 1.0


@pytest.mark.parametrize("budget", ["ideal", "bench"])
def test_a_no_prior_one_step_run_identifies_what_the_iterative_servo_does(budget):
    """The same bench servoed both ways: γ, L, τ agree within the Bonferroni bound of the
    two runs' combined σ (independent noise; the bench's own model error is common to both).
    What the bound still catches: a bias of the one-step servo of 4.15 combined σ (5.9 σ of
    one run) in one parameter fails half the runs; the simulator's noise is seeded here, so
    a run that passes passes always."""
    sim = _bench(budget, 5)
    iterative_got = collect_self_calibration(
        UnidirectionalRig(SimRig(sim)), self_calibration_poses(72), TARGET, START,
        Recorder("self"), jacobian=JAC,
    )  # fmt: skip
    one_step_got, _, _ = _one_step(sim)
    assert iterative_got.frames_per_pose > 2.5  # the servo it replaces: ~3.4 frames a pose
    assert one_step_got.frames_per_pose <= 1.3
    iterative, one_step = _identified(iterative_got), _identified(one_step_got)
    z = {}
    for name in ("gamma", "length", "tau"):
        i = iterative.names.index(name)
        sigma = math.hypot(iterative.std_dev[i], one_step.std_dev[i])
        z[name] = (one_step.value(name) - iterative.value(name)) / sigma
        # the one-step run is as precise: its σ within 10 % of the iterative run's
        assert one_step.std_dev[i] <= 1.1 * iterative.std_dev[i], name
    assert all(abs(v) < BOUND_3 for v in z.values()), z
