"""sim_stage as its own process on a fast simulated clock, commanded over DDS."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

pytest.importorskip("xyt_interfaces", reason="needs the built workspace (scripts/setup.sh)")

from action_msgs.msg import GoalStatus  # noqa: E402
from geometry_msgs.msg import PointStamped  # noqa: E402
from rcl_interfaces.msg import Parameter as ParameterMsg  # noqa: E402
from rcl_interfaces.msg import ParameterType, ParameterValue  # noqa: E402
from rcl_interfaces.srv import GetParameters, SetParameters  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402
from xyt_core.model.kinematics import KinematicParameters, tool_tip_position  # noqa: E402
from xyt_interfaces.action import MoveJoints, Reference  # noqa: E402
from xyt_interfaces.srv import GetControllerInfo  # noqa: E402
from xyt_testing.ros import NodeProcess, RosHarness, wait_for  # noqa: E402

pytestmark = pytest.mark.ros

TRUE = KinematicParameters(gamma=-0.01, length=90e-6, tau=4.0)
SCALE = 10.0


@pytest.fixture(scope="module")
def sim():
    proc = NodeProcess(
        "xyt_driver",
        "sim_stage",
        params={
            "publish_clock": True,
            "time_scale": SCALE,
            "use_sim_time": True,
            "true_gamma": TRUE.gamma,
            "true_length": TRUE.length,
            "true_tau": TRUE.tau,
            "repeatability": 0.0,
            "angular_repeatability": 0.0,
            "backlash": 0.0,
            # slow linear axes, so a cancelled 5 mm move is still running seconds of
            # wall time later, even on a loaded machine
            "velocity": 1.0e-4,
        },
    )
    harness = RosHarness("sim_stage_test", use_sim_time=True)
    try:
        harness.wait_for_message(JointState, "/xyt/joint_states", timeout=60)
        yield harness, proc
    finally:
        harness.close()
        proc.stop()


def set_parameter(h, name, value):
    kind = (
        ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=value)
        if isinstance(value, bool)
        else ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=value)
    )
    req = SetParameters.Request(parameters=[ParameterMsg(name=name, value=kind)])
    assert h.call(SetParameters, "/sim_stage/set_parameters", req).results[0].successful


def get_parameter(h, name):
    values = h.call(GetParameters, "/sim_stage/get_parameters", GetParameters.Request(names=[name]))
    return values.values[0]


def ros_seconds(stamp) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


def move(h, x, y, theta, timeout=0.0):
    client = h.action_client(MoveJoints, "/xyt/move_joints")
    handle = h.send_goal(client, MoveJoints.Goal(x=x, y=y, theta=theta, timeout=timeout))
    assert handle.accepted
    return handle, client


def test_simulated_clock_runs_time_scale_times_faster(sim):
    h, _ = sim
    # 3 s of wall time: the receive latencies of the two clock messages (tens of ms, more
    # on a loaded machine) stay small beside it
    first = h.wait_for_message(Clock, "/clock", timeout=30)
    wall0 = time.monotonic()
    last = wait_for(
        lambda: None if time.monotonic() - wall0 < 3.0 else h.wait_for_message(Clock, "/clock")
    )
    sim_dt = (last.clock.sec + last.clock.nanosec * 1e-9) - (
        first.clock.sec + first.clock.nanosec * 1e-9
    )
    wall_dt = time.monotonic() - wall0
    assert sim_dt / wall_dt == pytest.approx(SCALE, rel=0.3)


def test_the_stage_runs_on_the_clock_it_publishes_without_subscribing_to_it(sim):
    """With publish_clock (and use_sim_time given, as SimGraph does) the node's clock is
    set on each tick: a subscription to its own 200 Hz /clock would cost most of a core."""
    from rcl_interfaces.msg import ParameterEvent

    h, _ = sim
    subscribers = [i.node_name for i in h.node.get_subscriptions_info_by_topic("/clock")]
    assert "sim_stage" not in subscribers
    # The node clock is the simulated one: its parameter events carry simulated stamps
    # (simulated time runs 10x ahead of the wall clock it started from).
    events = []
    h.node.create_subscription(ParameterEvent, "/parameter_events", events.append, 10)
    req = SetParameters.Request(
        parameters=[
            ParameterMsg(
                name="drift_x",
                value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=0.0),
            )
        ]
    )

    def simulated_now():
        clock = h.wait_for_message(Clock, "/clock", timeout=30).clock
        return clock.sec + clock.nanosec * 1e-9

    before = simulated_now()
    assert h.call(SetParameters, "/sim_stage/set_parameters", req).results[0].successful
    event = wait_for(lambda: next((e for e in events if e.node == "/sim_stage"), None))
    after = simulated_now()
    stamp = event.stamp.sec + event.stamp.nanosec * 1e-9
    assert before - 0.5 <= stamp <= after + 0.5
    assert stamp - time.time() > 5.0  # not the wall clock


def test_move_lands_on_target_and_ground_truth_follows_the_model(sim):
    h, _ = sim
    handle, _ = move(h, 300e-6, -200e-6, math.radians(30))
    res = h.result(handle, timeout=60)
    assert res.status == GoalStatus.STATUS_SUCCEEDED, res.result.message
    assert (res.result.x, res.result.y, res.result.theta) == pytest.approx(
        (300e-6, -200e-6, math.radians(30)), abs=1e-8
    )
    js = h.wait_for_message(JointState, "/xyt/joint_states")
    assert list(js.name) == ["stage_x_joint", "stage_y_joint", "stage_theta_joint"]
    np.testing.assert_allclose(js.position, (300e-6, -200e-6, math.radians(30)), atol=1e-8)
    truth = h.wait_for_message(PointStamped, "/xyt/sim/ground_truth/tool_tip")
    expected = tool_tip_position(300e-6, -200e-6, math.radians(30), TRUE)
    assert (truth.point.x, truth.point.y) == pytest.approx(tuple(expected), abs=1e-8)


@pytest.mark.parametrize(
    ("goal", "reason"),
    [
        ((1.0, 0.0, 0.0), "X joint"),
        ((0.0, float("nan"), 0.0), "non-finite"),
        ((0.0, 0.0, 7.0), "Theta joint"),
    ],
)
def test_invalid_goals_are_refused_with_a_reason(sim, goal, reason):
    h, _ = sim
    handle, _ = move(h, *goal)
    res = h.result(handle)
    assert res.status == GoalStatus.STATUS_ABORTED
    assert res.result.message.startswith("refused:") and reason in res.result.message


def test_cancel_stops_the_stage_and_a_second_goal_is_refused(sim):
    h, _ = sim
    handle, client = move(h, 5e-3, 0.0, 0.0)  # 50 s of simulated motion, 5 s of wall time
    second = h.send_goal(client, MoveJoints.Goal(x=0.0, y=0.0, theta=0.0))
    res2 = h.result(second)
    assert res2.status == GoalStatus.STATUS_ABORTED and "another move" in res2.result.message
    wait_for(
        lambda: h.wait_for_message(JointState, "/xyt/joint_states").velocity[0] > 0, what="motion"
    )
    from xyt_testing.ros import wait_future

    wait_future(handle.cancel_goal_async())
    res = h.result(handle)
    assert res.status == GoalStatus.STATUS_CANCELED
    stopped_at = res.result.x
    assert 0 < stopped_at < 5e-3
    later = h.wait_for_message(JointState, "/xyt/joint_states", lambda m: m.velocity[0] == 0.0)
    assert later.position[0] == pytest.approx(stopped_at, abs=1e-8)


def test_stop_service_aborts_a_running_move(sim):
    h, _ = sim
    handle, _ = move(h, 0.0, 4e-3, 0.0)
    wait_for(
        lambda: abs(h.wait_for_message(JointState, "/xyt/joint_states").velocity[1]) > 0,
        what="motion",
    )
    resp = h.call(Trigger, "/xyt/stop", Trigger.Request())
    assert resp.success
    res = h.result(handle)
    assert res.status == GoalStatus.STATUS_ABORTED and "stop" in res.result.message


def test_injected_controller_fault_aborts_with_its_code(sim):
    h, _ = sim
    req = SetParameters.Request(
        parameters=[
            ParameterMsg(
                name="fault_abort_next_move",
                value=ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=True),
            )
        ]
    )
    assert h.call(SetParameters, "/sim_stage/set_parameters", req).results[0].successful
    handle, _ = move(h, 0.0, 0.0, 0.0)
    res = h.result(handle)
    assert res.status == GoalStatus.STATUS_ABORTED
    assert res.result.error_code == 1024 and "fault injection" in res.result.message
    assert get_parameter(h, "fault_abort_next_move").bool_value is False  # used: reset
    handle, _ = move(h, 10e-6, 0.0, 0.0)  # the fault is one-shot
    assert h.result(handle, timeout=60).status == GoalStatus.STATUS_SUCCEEDED


def test_settled_at_is_the_simulated_time_the_joints_settled(sim):
    h, _ = sim
    handle, client = move(h, 0.0, 0.0, 0.0)
    assert h.result(handle, timeout=60).status == GoalStatus.STATUS_SUCCEEDED
    states = h.collect(JointState, "/xyt/joint_states")
    sent = h.node.get_clock().now().nanoseconds * 1e-9
    res = h.result(h.send_goal(client, MoveJoints.Goal(x=200e-6, y=0.0, theta=0.0)), timeout=60)
    assert res.status == GoalStatus.STATUS_SUCCEEDED, res.result.message
    settled = ros_seconds(res.result.settled_at)
    assert settled >= sent + 200e-6 / 1.0e-4 + 0.05  # 2 s at the fixture's velocity, settling
    # truth from the joint states: X arrives settle_time (0.05 s) before it is on target
    arrived = settled - 0.05
    wait_for(lambda: any(ros_seconds(m.header.stamp) > settled for m in states), what="states")
    stamps = [(ros_seconds(m.header.stamp), abs(m.position[0] - 200e-6) < 1e-8) for m in states]
    # the last state short of the target and the first on it (one tick apart) bracket it
    assert max(t for t, there in stamps if not there) < arrived + 1e-6
    assert arrived <= min(t for t, there in stamps if there) + 1e-6


def test_a_stuck_axis_times_out_without_a_goal_timeout(sim):
    """A goal with timeout 0 takes the distance-based timeout, so it cannot hang."""
    h, _ = sim
    set_parameter(h, "fault_stuck_axis", "theta")
    try:
        handle, _ = move(h, 0.0, 0.0, math.radians(20))
        res = h.result(handle, timeout=60)
    finally:
        set_parameter(h, "fault_stuck_axis", "")
    assert res.status == GoalStatus.STATUS_ABORTED
    assert res.result.message.startswith("timeout: not on target") and (
        "stage_theta_joint" in res.result.message
    )
    handle, _ = move(h, 0.0, 0.0, 0.0)
    assert h.result(handle, timeout=60).status == GoalStatus.STATUS_SUCCEEDED


def test_reference_names_the_axes_it_referenced(sim):
    h, _ = sim
    client = h.action_client(Reference, "/xyt/reference")
    stages = []
    handle = h.send_goal(
        client, Reference.Goal(x=True, y=False, theta=True), feedback=stages.append
    )
    res = h.result(handle, timeout=60)
    assert res.status == GoalStatus.STATUS_SUCCEEDED, res.result.message
    assert res.result.message == "referenced: stage_x_joint, stage_theta_joint"
    assert list(res.result.referenced) == [True, True, True]
    info = h.call(GetControllerInfo, "/xyt/controller_info", GetControllerInfo.Request())
    assert list(info.referenced) == [True, True, True]
    assert stages and stages[0].feedback.stage == "referencing stage_x_joint, stage_theta_joint"


def test_nonsensical_parameters_are_refused_at_start_with_the_parameter_named():
    proc = NodeProcess("xyt_driver", "sim_stage", params={"velocity": -1.0})
    try:
        assert proc.wait(timeout=60) == 2
        assert "velocity" in proc.output()
    finally:
        proc.stop()


def test_a_72_pose_sweep_takes_bench_time_on_the_simulated_clock_and_seconds_of_wall_time(sim):
    """The self-calibration sweep (72 poses at 5 deg) runs time_scale x faster than the bench."""
    h, _ = sim
    handle, client = move(h, 0.0, 0.0, 0.0)
    assert h.result(handle, timeout=60).status == GoalStatus.STATUS_SUCCEEDED
    wall0, sim0 = time.monotonic(), h.node.get_clock().now().nanoseconds * 1e-9
    for k in range(72):
        goal = MoveJoints.Goal(x=0.0, y=0.0, theta=math.radians(5.0 * k))
        res = h.result(h.send_goal(client, goal), timeout=60)
        assert res.status == GoalStatus.STATUS_SUCCEEDED, res.result.message
        assert res.result.theta == pytest.approx(math.radians(5.0 * k), abs=1e-7)
    wall = time.monotonic() - wall0
    simulated = h.node.get_clock().now().nanoseconds * 1e-9 - sim0
    # each 5 deg step at 45 deg/s plus 50 ms settling, as a bench would take it
    assert simulated >= 71 * (5.0 / 45.0 + 0.05)
    assert wall < 60.0  # seconds, not the minutes of simulated time
    assert simulated / wall == pytest.approx(SCALE, rel=0.35)
