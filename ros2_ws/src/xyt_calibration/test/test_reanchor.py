"""Re-anchoring on the simulated graph: identify, then a 1 K warm-up of the simulated bench
(its own thermal model moves the tool and the camera), MoveToolTip shows the error, a
Reanchor (apply) brings it back; refusal without a calibration; FK applies the drift.

The simulator's budget is the ideal one with a warm-up that waits (start_s far negative:
ΔT = 0) until the test sets sim_stage's `warmup_now`; then +1 K with a 15 s time constant
(the simulator's thermal model moves the tool and the camera; truth from xyt_sim).
Restored means within the predicted σ: the RMS over the moves of each restored error
against the cold mean, whitened by the predicted covariance of that difference (the
re-anchor's own error plus both measurements' noise; the cold model's error cancels), is
at most 1.

The periodic drift check (`drift_check_period`) on the same graph: a negative period is
refused, a short one re-anchors by itself (the history grows on /xyt_calibration/drift
and in the calibration), never while a sequence runs."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("xyt_interfaces", reason="needs the built workspace (scripts/setup.sh)")

from action_msgs.msg import GoalStatus  # noqa: E402
from calibration_graph import calibration_graph, data_params  # noqa: E402
from rcl_interfaces.srv import SetParameters  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import Temperature  # noqa: E402
from xyt_core.protocol.drift import (  # noqa: E402
    REANCHOR_NOISE,
    measurement_covariance_px2,
    shift_covariance_px2,
)
from xyt_core.records.dataset import read_dataset  # noqa: E402
from xyt_interfaces.msg import DriftEstimate  # noqa: E402
from xyt_interfaces.srv import ForwardKinematics, GetCalibration  # noqa: E402
from xyt_testing.wait import wait_for  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.slow]

TIME_SCALE = 10.0
REF_C = 20.0  # [degC] the budget's reference temperature
BUDGET = """base: ideal
thermal:
  warmup_k: 1.0
  warmup_time_constant_s: 15.0
  start_s: -1.0e6
  room_amplitude_k: 0.0
  tool_drift_m_per_k: 0.46e-6
  tool_rotation_rad_per_k: 5.0e-6
  tool_expansion_per_k: 23.0e-6
  camera_drift_m_per_k: 1.0e-6
"""
TARGET = (520.0, 400.0)
DRIFT_QOS = QoSProfile(depth=100, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                       reliability=ReliabilityPolicy.RELIABLE)  # fmt: skip
#: [s, node clock] the drift check's period in the test (1.5 s of wall time at 10x)
CHECK_PERIOD_S = 15.0


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    work = tmp_path_factory.mktemp("reanchor")
    budget = work / "delayed_warmup.yaml"
    budget.write_text(BUDGET)
    params = {
        "calibration_node": data_params(work, record_sessions=False, publish_markers=False),
    }
    with calibration_graph(work, "reanchor", params, time_scale=TIME_SCALE,
                           error_budget=budget) as g:  # fmt: skip
        temps = g.ros.collect(Temperature, "/xyt/sim/temperature", 10)
        yield g.ros, g.client, temps, g.graph


def run(client, kind, timeout=300.0, **fields):
    return client.run(kind, client.goal(kind, **fields), None, timeout)


#: MoveToolTips (measured) to TARGET before the drift and after the re-anchor
MOVES = 6


def _moves(client) -> list:
    """MOVES MoveToolTip (image frame, measured) to TARGET at Θ = 0: their results."""
    out = []
    for _ in range(MOVES):
        status, result = run(client, "move", frame="image", a=TARGET[0], b=TARGET[1],
                             measure=True)  # fmt: skip
        assert status == GoalStatus.STATUS_SUCCEEDED, result.message
        out.append(result)
    return out


def _difference_covariance(re, base: dict, after, n_cold: int, n_after: int = 1) -> np.ndarray:
    """Predicted covariance [px²] of the mean of `n_after` restored MoveToolTip errors minus
    the mean of `n_cold` cold ones at the same target: the re-anchor's δ covariance as an
    image shift at Θ = 0 (its theta_start; common to every restored move, so it does not
    average out) plus one centroid measurement's (repeatability through J_q, the centroid σ:
    the noise model the re-anchor's covariance assumes) times 1/n_after + 1/n_cold."""
    shift = shift_covariance_px2(np.reshape(re.covariance, (4, 4)), 0.0, base)
    meas = measurement_covariance_px2(after.x, after.y, 0.0, base, REANCHOR_NOISE)
    return shift + (1.0 / n_after + 1.0 / n_cold) * meas


def image_error(result) -> np.ndarray:
    """Measured minus target [px] of a MoveToolTip in the image frame."""
    return np.array([result.u - TARGET[0], result.v - TARGET[1]])


def test_reanchor_after_a_1_kelvin_warm_up_restores_move_tool_tip(sim):
    ros, client, temps, graph = sim
    status, result = run(client, "reanchor")
    assert status == GoalStatus.STATUS_ABORTED and result.message.startswith("refused: ")
    assert "calibration" in result.message, result.message

    status, result = run(client, "scale", repetitions=1, apply=True)
    assert status == GoalStatus.STATUS_SUCCEEDED, result.message
    status, result = run(client, "classical", measurements=40, seed=3, apply=True)
    assert status == GoalStatus.STATUS_SUCCEEDED, result.message
    cal = result.calibration
    scale = cal.scale
    colds = _moves(client)
    assert temps and temps[-1].temperature == pytest.approx(REF_C, abs=1e-6)
    assert not any(c.drift_compensated for c in colds)

    warm_up = Parameter("warmup_now", value=True).to_parameter_msg()
    response = ros.call(SetParameters, "/sim_stage/set_parameters",
                        SetParameters.Request(parameters=[warm_up]))  # fmt: skip
    assert response.results[0].successful, response.results[0].reason

    ros.wait_for_message(Temperature, "/xyt/sim/temperature",
                         lambda m: m.temperature > REF_C + 0.995, timeout=120.0)  # fmt: skip
    status, warm = run(client, "move", frame="image", a=TARGET[0], b=TARGET[1], measure=True)
    assert status == GoalStatus.STATUS_SUCCEEDED, warm.message
    cold_mean = np.mean([image_error(c) for c in colds], axis=0)
    drifted = np.hypot(*(image_error(warm) - cold_mean)) * scale
    assert drifted > 0.5e-6, drifted  # 1 K moves the tool tip by about a micrometre

    status, re = run(client, "reanchor", apply=True)
    assert status == GoalStatus.STATUS_SUCCEEDED, re.message
    assert 3 <= re.poses <= 6 and re.bench_s > 0, re.message  # (bench time: benchmarks)
    assert re.calibration.drift_observations == 1 and len(re.calibration.drift_offset) == 4
    assert re.tool_drift_m == pytest.approx(0.46e-6, abs=4 * re.tool_drift_sigma_m + 0.1e-6)

    afters = _moves(client)
    after = afters[-1]
    assert all(a.drift_compensated for a in afters)
    # The mean restored error against the cold mean, whitened by its predicted covariance
    # (`_difference_covariance`): the re-anchor's own error at Θ = 0 plus the measurement
    # noise of the moves and of the cold mean; the cold model's own error cancels. Its
    # squared norm is χ²₂ when the prediction is right: 13.8 is its 0.999 quantile. (The
    # RMS of the six whitened single errors, used before, counted the re-anchor's error,
    # common to all six, as if it averaged out: a 2.8 σ draw of it failed a clean clone.)
    base = {n: getattr(cal, n) for n in ("gamma", "length", "tau", "scale", "zeta", "u0", "v0")}
    cov = _difference_covariance(re, base, after, len(colds), len(afters))
    diffs = np.array([image_error(a) - cold_mean for a in afters])
    mean = diffs.mean(axis=0)
    chi2 = float(mean @ np.linalg.solve(cov, mean))
    back = np.hypot(*mean) * scale
    assert chi2 <= 13.8, (chi2, diffs, cov)
    assert back < drifted / 3

    # the history topic and the services apply the model
    drift = ros.wait_for_message(
        DriftEstimate, "/xyt_calibration/drift", lambda m: m.source == "reanchor", qos=DRIFT_QOS
    )
    assert list(drift.offset) == pytest.approx(list(re.offset))
    assert drift.temperature_k == pytest.approx(REF_C + 273.15 + 1.0, abs=0.01)
    fk = ros.call(ForwardKinematics, "/xyt_calibration/forward_kinematics",
                  ForwardKinematics.Request(x=after.x, y=after.y, theta=0.0))  # fmt: skip
    assert fk.success and fk.drift_compensated
    assert (fk.u, fk.v) == pytest.approx(TARGET, abs=0.3)  # at the joints reached
    assert math.isfinite(re.residual_rms_px)


def _set_node(ros, **values):
    """Set calibration_node parameters; the SetParametersResult of the first."""
    params = [Parameter(k, value=v).to_parameter_msg() for k, v in values.items()]
    response = ros.call(SetParameters, "/calibration_node/set_parameters",
                        SetParameters.Request(parameters=params))  # fmt: skip
    return response.results[0]


def _observations(ros) -> int:
    got = ros.call(GetCalibration, "/xyt_calibration/get_calibration", GetCalibration.Request())
    assert got.success, got.message
    return int(got.calibration.drift_observations)


def _stamp_s(msg) -> float:
    return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec


def test_periodic_drift_check_reanchors_by_itself_but_never_during_a_sequence(sim):
    ros, client, _temps, _graph = sim
    got = ros.call(GetCalibration, "/xyt_calibration/get_calibration", GetCalibration.Request())
    if not (got.success and got.calibration.method == "classical"):  # run on its own
        assert run(client, "scale", repetitions=1, apply=True)[0] == GoalStatus.STATUS_SUCCEEDED
        status, result = run(client, "classical", measurements=40, seed=3, apply=True)
        assert status == GoalStatus.STATUS_SUCCEEDED, result.message

    bad = _set_node(ros, drift_check_period=-5.0)
    assert not bad.successful
    assert "drift_check_period" in bad.reason and ">= 0" in bad.reason, bad.reason

    drift = ros.collect(DriftEstimate, "/xyt_calibration/drift", DRIFT_QOS)
    checks = lambda: [m for m in list(drift) if m.source == "check"]  # noqa: E731
    assert not checks(), "no check while the period is 0 (off)"
    before = _observations(ros)
    try:
        assert _set_node(ros, drift_check_period=CHECK_PERIOD_S).successful
        wait_for(lambda: checks(), 300.0, "a periodic drift check")
        wait_for(lambda: _observations(ros) > before, 60.0, "the drift history to grow")

        # a sequence longer than two periods: no check inside it (the busy lock)
        for _ in range(10):  # a check running at the goal's arrival refuses it: send again
            status, seq = run(client, "classical", measurements=60, seed=4, apply=False)
            if not (status == GoalStatus.STATUS_ABORTED and "is running" in seq.message):
                break
            # right after that check ends: the next is a period away (on a loaded machine
            # the checks ran back to back and ten quick re-sends all met the same one)
            done = len(checks())
            wait_for(lambda n=done: len(checks()) > n, 120.0, "the running drift check to end")
        assert status == GoalStatus.STATUS_SUCCEEDED, seq.message
        stamps = read_dataset(seq.dataset_path).stamp
        start, end = float(np.nanmin(stamps)), float(np.nanmax(stamps))
        assert end - start > 2 * CHECK_PERIOD_S, (start, end)  # else the test proves nothing
        # ... and the check still on: one comes after the sequence
        wait_for(lambda: any(_stamp_s(m) > end for m in checks()), 300.0, "a check after it")
        inside = [_stamp_s(m) for m in checks() if start <= _stamp_s(m) <= end]
        assert not inside, (start, end, inside)
    finally:
        assert _set_node(ros, drift_check_period=0.0).successful
