"""sim_stage on an error budget, as its own process: refusal of a bad budget, the bench
temperature on /xyt/sim/temperature, the error terms' ground truth, the noise precedence."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("xyt_interfaces", reason="needs the built workspace (scripts/setup.sh)")

from action_msgs.msg import GoalStatus  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import PointStamped  # noqa: E402
from rcl_interfaces.srv import GetParameters  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import JointState, Temperature  # noqa: E402
from xyt_core.model.paper import PAPER_SELF_CALIBRATION  # noqa: E402
from xyt_interfaces.action import MoveJoints  # noqa: E402
from xyt_sim.budget import load_budget  # noqa: E402
from xyt_sim.chain import Geometry, tool_tip  # noqa: E402
from xyt_sim.errors import axis_error_motion, realise, rotary_error_motion  # noqa: E402
from xyt_sim.thermal import temperature  # noqa: E402
from xyt_testing.ros import NodeProcess, RosHarness, wait_for  # noqa: E402

pytestmark = pytest.mark.ros

SEED = 2
ERRORS_QOS = QoSProfile(
    depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
)
TARGET = (400e-6, -300e-6, math.radians(70.0))


def _stamp(msg):
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


def _terms(msg):
    (status,) = [s for s in msg.status if s.name == "sim_stage: error terms"]
    return {kv.key: kv.value for kv in status.values}


@pytest.mark.parametrize(
    ("text", "key"),
    [
        ("linear:\n  backlash_mm: 2.0e-6\n", "linear.backlash_mm"),
        ("rotary:\n  runout_1_m: [1, 2]\n", "rotary.runout_1_m"),
        ("thermals:\n  warmup_k: 1\n", "thermals"),
        ("linear: {backlash_m: 1e-6\n", "not valid YAML"),
    ],
)
def test_a_bad_budget_file_ends_start_up_naming_the_key(tmp_path, text, key):
    budget_file = tmp_path / "bad.yaml"
    budget_file.write_text(text)
    proc = NodeProcess("xyt_driver", "sim_stage", params={"error_budget": str(budget_file)})
    try:
        assert proc.wait(60) == 2
        out = proc.output()
        assert "error_budget" in out and key in out, out
    finally:
        proc.stop()


def test_an_unknown_budget_name_ends_start_up():
    proc = NodeProcess("xyt_driver", "sim_stage", params={"error_budget": "no_such_budget"})
    try:
        assert proc.wait(60) == 2
        assert "no_such_budget" in proc.output() and "known names" in proc.output()
    finally:
        proc.stop()


@pytest.fixture(scope="module")
def bench():
    proc = NodeProcess(
        "xyt_driver",
        "sim_stage",
        params={
            "publish_clock": True,
            "time_scale": 20.0,
            "use_sim_time": True,
            "error_budget": "bench",
            "budget_seed": SEED,
            "temperature_rate": 2.0,
            # explicit values override the budget's terms: exact joints, to compare truth
            "repeatability": 0.0,
            "angular_repeatability": 0.0,
        },
    )
    harness = RosHarness("sim_stage_budget_test", use_sim_time=True)
    try:
        harness.wait_for_message(JointState, "/xyt/joint_states", timeout=60)
        yield harness, proc
    finally:
        harness.close()
        proc.stop()


def test_noise_parameters_left_out_take_the_budgets_values_given_ones_override(bench):
    h, _ = bench
    names = ["backlash", "resolution", "repeatability", "error_budget", "budget_seed"]
    reply = h.call(GetParameters, "/sim_stage/get_parameters", GetParameters.Request(names=names))
    values = reply.values
    b = load_budget("bench")
    assert values[0].double_value == b.linear.backlash_m == 2e-6  # the data sheet's, not 0.2 µm
    assert values[1].double_value == b.linear.resolution_m
    assert values[2].double_value == 0.0  # given explicitly
    assert values[3].string_value == "bench" and values[4].integer_value == SEED


def test_temperature_follows_the_thermal_model_at_the_simulated_time(bench):
    h, _ = bench
    terms = _terms(
        h.wait_for_message(DiagnosticArray, "/xyt/sim/ground_truth/errors", qos=ERRORS_QOS)
    )
    power_on = float(terms["power_on_time_s"])
    errors = realise(load_budget("bench"), SEED)
    # wait until the bench has run for a while (warm-up visible), then compare two readings
    readings = h.collect(Temperature, "/xyt/sim/temperature")
    wait_for(lambda: len(readings) >= 4 and _stamp(readings[-1]) - power_on > 30.0, 90)
    for msg in readings[-3:]:
        t_s = _stamp(msg) - power_on
        expected = temperature(t_s, errors.budget.thermal, errors.room_phase) - 273.15
        assert msg.temperature == pytest.approx(expected, abs=1e-9)  # degrees Celsius
    first, last = readings[0], readings[-1]
    assert last.temperature != first.temperature  # it moves (warm-up)


def test_error_terms_topic_carries_the_terms_at_the_stages_state(bench):
    h, _ = bench
    client = h.action_client(MoveJoints, "/xyt/move_joints")
    handle = h.send_goal(client, MoveJoints.Goal(x=TARGET[0], y=TARGET[1], theta=TARGET[2]))
    res = h.result(handle, timeout=60)
    assert res.status == GoalStatus.STATUS_SUCCEEDED, res.result.message

    b = load_budget("bench")
    errors = realise(b, SEED)
    # the platform lags the encoder by half the (budget's) backlash in the last direction
    x = TARGET[0] - 0.5 * b.linear.backlash_m
    y = TARGET[1] + 0.5 * b.linear.backlash_m
    settled = _stamp(h.wait_for_message(JointState, "/xyt/joint_states"))

    def after_move():
        msg = h.wait_for_message(
            DiagnosticArray,
            "/xyt/sim/ground_truth/errors",
            lambda m: _stamp(m) > settled,
            timeout=30,
            qos=ERRORS_QOS,
        )
        return msg

    msg = wait_for(after_move, 60, "error terms after the move")
    terms = {k: v for k, v in _terms(msg).items()}
    assert terms["budget"] == "bench" and terms["budget_seed"] == str(SEED)
    t_s = float(terms["t_s"])
    assert t_s == pytest.approx(_stamp(msg) - float(terms["power_on_time_s"]), abs=1e-6)
    ex = axis_error_motion(errors.x, b.linear, x)
    ey = axis_error_motion(errors.y, b.linear, y)
    er = rotary_error_motion(errors.rotary, b.rotary, TARGET[2])
    assert float(terms["x.pitch_rad"]) == pytest.approx(float(ex.pitch), rel=1e-6)
    assert float(terms["y.straightness_m"]) == pytest.approx(float(ey.lateral), rel=1e-6)
    assert float(terms["rotary.runout_x_m"]) == pytest.approx(float(er.runout_x), rel=1e-6)
    p = PAPER_SELF_CALIBRATION
    tip = tool_tip(Geometry(p.gamma, p.length, p.tau), errors, x, y, TARGET[2], t_s)
    assert (float(terms["tip_x_m"]), float(terms["tip_y_m"])) == pytest.approx(
        tuple(tip), abs=1e-12
    )
    assert math.hypot(float(terms["tip_error_x_m"]), float(terms["tip_error_y_m"])) > 0.1e-6
    for key in ("delta_t_k", "camera_drift_x_m", "tool_drift_y_m", "rotary.wobble_y_rad"):
        assert math.isfinite(float(terms[key]))
    truth = h.wait_for_message(PointStamped, "/xyt/sim/ground_truth/tool_tip")
    assert np.hypot(truth.point.x - tip[0], truth.point.y - tip[1]) < 1e-9
