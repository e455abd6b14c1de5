"""The stage interface contract, as tests any backend must pass (driver_node, sim_stage).

Covers /xyt/joint_states, /xyt/move_joints (success with feedback, refusals,
one goal at a time, cancel), /xyt/stop, /xyt/controller_info and /diagnostics,
as docs/conventions.md defines them. Only what both backends promise is
checked here; backend-specific behaviour (faults, reconnects) has its own tests.

Adding a backend: in a `test_<backend>_interface.py` next to this file,

    from interface_suite import *  # noqa: F403  (the tests below)
    from interface_suite import Backend

    @pytest.fixture(scope="module")
    def backend():
        ...start the backend as its own process (xyt_testing.ros.NodeProcess),
        make a RosHarness, bring the axes to a referenced state...
        yield Backend(ros=harness, alive=lambda: proc.returncode is None, ...)
        ...stop everything...

The backend starts referenced (or the fixture references it) with all three
joints reachable, and its joint states use the same clock as the harness.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import pytest

pytest.importorskip("xyt_interfaces", reason="needs the built workspace (scripts/setup.sh)")

from action_msgs.msg import GoalStatus  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402
from xyt_core.model.names import JOINT_NAMES
from xyt_interfaces.action import MoveJoints  # noqa: E402
from xyt_interfaces.srv import GetControllerInfo  # noqa: E402
from xyt_testing.ros import RosHarness, wait_for, wait_future  # noqa: E402

__all__ = [
    "test_joint_states_names_units_and_stamps",
    "test_controller_info",
    "test_move_lands_on_target_with_feedback",
    "test_invalid_goals_are_refused_with_a_reason",
    "test_second_goal_is_refused_and_cancel_stops_the_stages",
    "test_stop_service_aborts_a_running_move",
    "test_diagnostics_report_each_joint_and_the_rate",
]


@dataclass
class Backend:
    """What the suite needs to know about a backend."""

    ros: RosHarness
    alive: Callable[[], bool]
    tolerance: tuple[float, float, float]  # on-target tolerance [m, m, rad]
    short: tuple[float, float, float]  # offsets of a quick move
    long: tuple[float, float, float]  # offsets of a move lasting a few seconds
    beyond: tuple[float, float, float]  # a goal outside the soft limits (X too far)
    joint_states: list = field(default_factory=list)

    def __post_init__(self) -> None:
        self.joint_states = self.ros.collect(JointState, "/xyt/joint_states")


def latest(backend: Backend, count: int = 1) -> JointState:
    """The newest joint state once `count` new ones arrived."""
    start = len(backend.joint_states)
    wait_for(lambda: len(backend.joint_states) >= start + count, what="joint states")
    return backend.joint_states[-1]


def position(backend: Backend) -> tuple[float, float, float]:
    msg = latest(backend)
    assert list(msg.name) == list(JOINT_NAMES), msg.name
    return tuple(msg.position)


def send(backend: Backend, goal: tuple[float, float, float], timeout: float = 0.0, **kw):
    client = backend.ros.action_client(MoveJoints, "/xyt/move_joints")
    x, y, theta = goal
    handle = backend.ros.send_goal(
        client, MoveJoints.Goal(x=x, y=y, theta=theta, timeout=timeout), **kw
    )
    assert handle.accepted  # refusals are accepted then aborted (docs/conventions.md)
    return handle


def offset(start: tuple[float, ...], delta: tuple[float, ...]) -> tuple[float, float, float]:
    """`start` moved by `delta` towards (or through) zero, so repeated moves stay in range."""
    return tuple(s - d if s > 0 else s + d for s, d in zip(start, delta, strict=True))


def wait_motion(backend: Backend, start: tuple[float, ...]) -> None:
    """Wait until a joint state shows any joint away from `start`."""
    wait_for(
        lambda: any(
            abs(p - s) > 10 * t
            for p, s, t in zip(position(backend), start, backend.tolerance, strict=True)
        ),
        what="motion in the joint states",
    )


def stamp(msg: JointState) -> float:
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


def assert_still(backend: Backend, reference: tuple[float, ...], count: int = 10) -> None:
    """The next `count` joint states sampled from now on all sit at `reference`.

    Topics are not ordered with each other: a joint state sampled before the
    action result was sent may arrive after it, so the stamps select.
    """
    since = backend.ros.node.get_clock().now().nanoseconds * 1e-9
    wait_for(
        lambda: sum(stamp(m) > since for m in backend.joint_states[-4 * count :]) >= count,
        what=f"{count} joint states",
    )
    for msg in [m for m in backend.joint_states[-4 * count :] if stamp(m) > since]:
        assert tuple(msg.position) == pytest.approx(reference, abs=max(backend.tolerance))


# -- the suite --------------------------------------------------------------------------


def test_joint_states_names_units_and_stamps(backend):
    latest(backend, 10)
    msgs = backend.joint_states[-10:]
    stamps = [stamp(m) for m in msgs]
    assert all(b > a for a, b in zip(stamps, stamps[1:], strict=False)), stamps
    now = backend.ros.node.get_clock().now().nanoseconds * 1e-9
    assert abs(now - stamps[-1]) < 5.0
    for msg in msgs:
        assert list(msg.name) == list(JOINT_NAMES)
        assert len(msg.position) == 3 and all(math.isfinite(p) for p in msg.position)
        assert abs(msg.position[0]) < 0.1 and abs(msg.position[1]) < 0.1  # metres, not mm


def test_controller_info(backend):
    info = backend.ros.call(GetControllerInfo, "/xyt/controller_info", GetControllerInfo.Request())
    assert list(info.axes) == list(JOINT_NAMES)
    for values in (info.identities, info.ports, info.connected, info.referenced):
        assert len(values) == 3
    assert all(info.connected) and all(info.referenced)
    assert all(lo < hi for lo, hi in zip(info.lower_limits, info.upper_limits, strict=True))
    assert all(identity for identity in info.identities)


def now(backend: Backend) -> float:
    """The harness's ROS time [s] (the backends' joint states use the same clock)."""
    return backend.ros.node.get_clock().now().nanoseconds * 1e-9


def test_move_lands_on_target_with_feedback(backend):
    target = offset(position(backend), backend.short)
    feedback = []
    sent = now(backend)
    handle = send(backend, target, feedback=feedback.append)
    res = backend.ros.result(handle)
    received = now(backend)
    assert res.status == GoalStatus.STATUS_SUCCEEDED, res.result.message
    got = (res.result.x, res.result.y, res.result.theta)
    for value, goal, tol in zip(got, target, backend.tolerance, strict=True):
        assert value == pytest.approx(goal, abs=tol)
    assert res.result.error_code == 0
    # settled_at: ROS time, after the goal was sent and before its result came back;
    # every joint state sampled from then on is on target
    settled = res.result.settled_at.sec + res.result.settled_at.nanosec * 1e-9
    assert sent < settled <= received, (sent, settled, received)
    assert_still(backend, target, count=3)
    after = [m for m in backend.joint_states if stamp(m) >= settled]
    assert after, "no joint state sampled after settled_at"
    for msg in after:
        assert tuple(msg.position) == pytest.approx(target, abs=max(backend.tolerance))
    assert feedback, "no feedback during a move"
    assert all(0.0 <= f.feedback.remaining <= 1.0 + 1e-9 for f in feedback)


@pytest.mark.parametrize(
    ("goal", "words"),
    [
        ((math.nan, 0.0, 0.0), "non-finite"),
        ((0.0, math.inf, 0.0), "non-finite"),
        ((0.0, 0.0, math.nan), "non-finite"),
        ("beyond", "X joint"),
    ],
)
def test_invalid_goals_are_refused_with_a_reason(backend, goal, words):
    before = position(backend)
    handle = send(backend, backend.beyond if goal == "beyond" else goal)
    res = backend.ros.result(handle)
    assert res.status == GoalStatus.STATUS_ABORTED
    assert res.result.message.startswith("refused:") and words in res.result.message
    assert_still(backend, before, count=3)


def test_second_goal_is_refused_and_cancel_stops_the_stages(backend):
    start = position(backend)
    target = offset(start, backend.long)
    handle = send(backend, target)
    wait_motion(backend, start)
    second = backend.ros.result(send(backend, start))
    assert second.status == GoalStatus.STATUS_ABORTED
    assert second.result.message.startswith("refused:") and "another" in second.result.message
    wait_future(handle.cancel_goal_async())
    res = backend.ros.result(handle)
    assert res.status == GoalStatus.STATUS_CANCELED, res.result.message
    stopped = (res.result.x, res.result.y, res.result.theta)
    assert stopped != pytest.approx(target, abs=max(backend.tolerance))  # it stopped short
    assert_still(backend, stopped)
    assert backend.alive()


def test_stop_service_aborts_a_running_move(backend):
    start = position(backend)
    handle = send(backend, offset(start, backend.long))
    wait_motion(backend, start)
    resp = backend.ros.call(Trigger, "/xyt/stop", Trigger.Request())
    assert resp.success, resp.message
    res = backend.ros.result(handle)
    assert res.status == GoalStatus.STATUS_ABORTED and "stop" in res.result.message
    assert_still(backend, (res.result.x, res.result.y, res.result.theta))


def test_diagnostics_report_each_joint_and_the_rate(backend):
    def complete(array: DiagnosticArray) -> bool:
        names = " ".join(s.name for s in array.status)
        return all(j in names for j in JOINT_NAMES)

    array = backend.ros.wait_for_message(DiagnosticArray, "/diagnostics", complete)
    for joint in JOINT_NAMES:
        (status,) = [s for s in array.status if joint in s.name]
        values = {kv.key: kv.value for kv in status.values}
        assert values["connected"] == "true" and "referenced" in values and "last_error" in values
    rates = [s for s in array.status if any(kv.key == "publish_rate_hz" for kv in s.values)]
    assert rates, "no status reports the joint state rate"
    value = {kv.key: kv.value for kv in rates[0].values}["publish_rate_hz"]
    assert float(value) > 0
