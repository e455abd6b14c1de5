"""The simulated stage on an error budget: its true tool tip is xyt_sim's physical chain."""

from __future__ import annotations

import math

import numpy as np
import pytest
from xyt_core.model.kinematics import tool_tip_position
from xyt_core.model.paper import PAPER_SELF_CALIBRATION
from xyt_driver.sim_model import SimulatedStage, StageNoise
from xyt_sim.budget import load_budget
from xyt_sim.chain import Geometry, tool_tip
from xyt_sim.errors import realise

TARGET = (300e-6, -200e-6, math.radians(40))


def test_default_is_the_ideal_budget_and_todays_noise():
    stage = SimulatedStage()
    assert stage.budget == load_budget("ideal")
    assert stage.noise == StageNoise()
    t = stage.move_to(TARGET, 0.0)
    stage.noise = StageNoise(0, 0, 0, 0, 0)  # readings exact from here on
    np.testing.assert_allclose(
        stage.tool_tip(t),
        tool_tip_position(*stage.true_joints(t), PAPER_SELF_CALIBRATION),
        rtol=0,
        atol=1e-12,
    )


def test_bench_budget_tip_is_the_chain_of_the_seeded_bench_not_the_dh_model():
    bench = load_budget("bench")
    stage = SimulatedStage(budget=bench, budget_seed=2, settle_s=0.0)
    assert stage.noise.backlash_m == 2e-6  # the data-sheet backlash reaches the axes
    t = stage.move_to(TARGET, 10.0)
    joints = stage.true_joints(t)
    p = PAPER_SELF_CALIBRATION
    chain = tool_tip(Geometry(p.gamma, p.length, p.tau), realise(bench, 2), *joints, t)
    np.testing.assert_allclose(stage.tool_tip(t), chain, rtol=0, atol=1e-15)
    dh = tool_tip_position(*joints, p)
    assert np.linalg.norm(stage.tool_tip(t) - dh) > 0.1e-6
    state = stage.error_state(t)
    assert state.tip_error_m == pytest.approx(tuple(chain - dh), abs=1e-15)
    other = SimulatedStage(budget=bench, budget_seed=3, settle_s=0.0)
    other.move_to(TARGET, 10.0)
    assert np.linalg.norm(other.tool_tip(t) - stage.tool_tip(t)) > 1e-8  # another stage


def test_explicit_noise_overrides_the_budgets_todays_terms():
    stage = SimulatedStage(budget=load_budget("bench"), noise=StageNoise(0, 0, 0, 0, 0))
    assert stage.noise.backlash_m == 0.0
    assert stage.errors.budget.rotary.runout_1_m == 1e-6


def test_drift_signature_the_fixed_image_point_moves_by_sensitivity_times_delta_t():
    """End to end without ROS (what sim_stage + sim_camera compute): the stage parked, the
    camera drifting with temperature; the tip's image moves by s × ΔT / λ, the tip itself
    by the tool drift's s × ΔT about the rotation centre."""
    from xyt_sim.optics import Camera, image_point
    from xyt_sim.thermal import delta_temperature

    camera_s, tool_s, warmup = 1.0e-6, 0.46e-6, 1.0
    budget = load_budget("ideal").with_terms(
        {
            "thermal.camera_drift_m_per_k": camera_s,
            "thermal.tool_drift_m_per_k": tool_s,
            "thermal.warmup_k": warmup,
            "linear.repeatability_m": 0.0,
            "rotary.repeatability_rad": 0.0,
        }
    )
    origin = 1.7e9  # sim_stage's clock starts at the epoch-like wall time
    stage = SimulatedStage(budget=budget, budget_seed=5, settle_s=0.0, time_origin_s=origin)
    done = stage.move_to(TARGET, origin + 1.0)
    cam = Camera(0.9379e-6, -0.025, 841.093, 157.548)
    t1, t2 = done + 10.0, done + 3600.0  # 10 s and an hour after power-on
    d_t = [delta_temperature(stage.thermal_time(t), budget.thermal, stage.errors.room_phase)
           for t in (t1, t2)]  # fmt: skip
    assert d_t[1] - d_t[0] > 0.5  # the warm-up
    tips = [stage.tool_tip(t) for t in (t1, t2)]
    tip_move = np.linalg.norm(tips[1] - tips[0])
    assert tip_move == pytest.approx(tool_s * (d_t[1] - d_t[0]), rel=1e-6)
    fixed = [image_point(tips[0], cam, stage.errors, stage.thermal_time(t)) for t in (t1, t2)]
    fixed_move = np.linalg.norm(fixed[1] - fixed[0])  # a fixed robot-frame point
    assert fixed_move == pytest.approx(camera_s * (d_t[1] - d_t[0]) / cam.scale_m_per_px, rel=1e-9)
    assert stage.error_state(t2).delta_t_k == pytest.approx(d_t[1], abs=1e-15)
