"""The simulated stage model against its own definition (no ROS)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from xyt_core.model.kinematics import UnreachableError, tool_tip_position
from xyt_core.model.paper import PAPER_SELF_CALIBRATION
from xyt_driver.sim_model import SimulatedStage, StageNoise

NO_NOISE = StageNoise(0, 0, 0, 0, 0)


def test_move_takes_distance_over_velocity_and_lands_exactly_without_noise():
    stage = SimulatedStage(noise=NO_NOISE, velocity_m_s=1e-3, settle_s=0.05)
    done = stage.move_to((200e-6, -100e-6, math.radians(90)), t=1.0)
    # theta: 90 deg at 45 deg/s = 2 s is the slowest axis
    assert done == pytest.approx(1.0 + 2.0 + 0.05)
    assert stage.moving(2.0) and not stage.on_target(2.0)
    mid = stage.joint_readings(1.3)
    assert mid[0] == pytest.approx(200e-6, rel=1e-9)  # X arrived after 0.2 s
    assert 0 < mid[2] < math.radians(90)
    assert stage.on_target(done)
    np.testing.assert_allclose(stage.joint_readings(done), (200e-6, -100e-6, math.radians(90)))
    tip = stage.tool_tip(done)
    np.testing.assert_allclose(
        tip, tool_tip_position(200e-6, -100e-6, math.radians(90), PAPER_SELF_CALIBRATION)
    )


def test_backlash_offsets_platform_by_direction_and_encoder_reads_target():
    noise = StageNoise(0, 0, 0, 0, backlash_m=0.4e-6)
    stage = SimulatedStage(noise=noise, settle_s=0.0)
    t = stage.move_to((100e-6, 0, 0), 0.0)
    from_below = stage.true_joints(t)[0]
    t = stage.move_to((300e-6, 0, 0), t)
    t = stage.move_to((100e-6, 0, 0), t)
    from_above = stage.true_joints(t)[0]
    assert stage.joint_readings(t)[0] == pytest.approx(100e-6)
    assert from_above - from_below == pytest.approx(0.4e-6)


def test_repeatability_scatter_and_quantisation():
    noise = StageNoise(
        repeatability_m=0.1e-6,
        repeatability_rad=0,
        resolution_m=7e-9,
        resolution_rad=0,
        backlash_m=0,
    )
    stage = SimulatedStage(noise=noise, seed=3, settle_s=0.0)
    ends, t = [], 0.0
    for _ in range(400):
        t = stage.move_to((0.0, 0, 0), t)
        t = stage.move_to((50e-6, 0, 0), t)
        ends.append(stage.true_joints(t)[0])
        reading = stage.joint_readings(t)[0]
        assert reading / 7e-9 == pytest.approx(round(reading / 7e-9), abs=1e-6)
    assert np.std(ends) == pytest.approx(0.1e-6, rel=0.15)
    assert np.mean(ends) == pytest.approx(50e-6, abs=0.03e-6)


def test_out_of_limits_and_nan_targets_are_refused():
    stage = SimulatedStage()
    with pytest.raises(UnreachableError, match="X joint"):
        stage.move_to((0.02, 0, 0), 0.0)
    with pytest.raises(ValueError, match="finite"):
        stage.move_to((float("nan"), 0, 0), 0.0)


def test_stop_freezes_axes_and_stuck_axis_never_arrives():
    stage = SimulatedStage(noise=NO_NOISE, settle_s=0.0)
    stage.move_to((1e-3, 0, 0), 0.0)
    stage.stop(0.5)
    assert stage.joint_readings(10.0)[0] == pytest.approx(0.5e-3)
    assert not stage.moving(0.6)
    stage.set_stuck("y")
    stage.move_to((0.5e-3, 1e-3, 0), 1.0)
    assert not stage.on_target(1e6)
    assert 0 < stage.joint_readings(100.0)[1] < 1e-3


def test_thermal_drift_moves_the_tool_tip():
    stage = SimulatedStage(noise=StageNoise(0, 0, 0, 0, 0, drift_x_m_s=1e-9))
    np.testing.assert_allclose(
        stage.tool_tip(100.0) - stage.tool_tip(0.0), (100e-9, 0.0), atol=1e-15
    )


def test_state_queries_at_any_time_never_fail():
    stage = SimulatedStage(noise=NO_NOISE, settle_s=0.0)
    stage.move_to((0.0, 0.0, 0.0), 5.0)  # a zero-length move
    stage.move_to((1e-4, 0.0, 0.0), 6.0)
    for t in (4.0, 5.0, 5.5, 6.0, 6.05, 7.0):  # including before the last move started
        assert np.all(np.isfinite(stage.joint_velocities(t)))
        assert np.all(np.isfinite(stage.joint_readings(t)))
