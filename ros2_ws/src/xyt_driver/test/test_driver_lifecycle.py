"""driver_node's lifecycle, over DDS: configure opens the ports, activate enables motion.

driver_node runs as its own process with `autostart:=false` on the controller
emulators (another process) and is driven through its lifecycle services
(`/driver_node/change_state`, `/driver_node/get_state`), as `ros2 lifecycle set`
or a lifecycle manager would. Each test first brings the node to the state it
starts from, so the tests do not depend on their order.
"""

from __future__ import annotations

import pytest

pytest.importorskip("xyt_interfaces", reason="needs the built workspace (scripts/setup.sh)")

from action_msgs.msg import GoalStatus  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from interface_suite import assert_still, latest, offset, position, send, wait_motion  # noqa: E402
from lifecycle_msgs.msg import Transition  # noqa: E402
from lifecycle_msgs.srv import ChangeState, GetState  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402
from test_driver_node import Driver, driver_on_emulators  # noqa: E402
from xyt_testing.ros import wait_for  # noqa: E402

pytestmark = pytest.mark.ros

# the transitions that lead from each state towards each other one
PATH = {
    ("unconfigured", "inactive"): "configure",
    ("unconfigured", "active"): "configure",
    ("inactive", "active"): "activate",
    ("inactive", "unconfigured"): "cleanup",
    ("active", "inactive"): "deactivate",
    ("active", "unconfigured"): "deactivate",
}


class Managed(Driver):
    """The driver backend plus its lifecycle services."""

    def state(self) -> str:
        return self.ros.call(
            GetState, "/driver_node/get_state", GetState.Request()
        ).current_state.label

    def transition(self, label: str = "", transition_id: int = 0) -> bool:
        request = ChangeState.Request()
        request.transition.label, request.transition.id = label, transition_id
        return self.ros.call(ChangeState, "/driver_node/change_state", request).success

    def goto(self, target: str) -> None:
        while (state := self.state()) != target:
            label = PATH[(state, target)]
            assert self.transition(label), f"{label} from {state} failed"

    def lifecycle_status(self, state: str) -> DiagnosticStatus:
        """The next lifecycle diagnostics status that reports `state`."""
        msg = self.ros.wait_for_message(
            DiagnosticArray,
            "/diagnostics",
            lambda a: any(
                s.name == "driver_node: lifecycle" and s.message.startswith(state) for s in a.status
            ),
            timeout=30,
        )
        return next(s for s in msg.status if s.name == "driver_node: lifecycle")


@pytest.fixture(scope="module")
def managed():
    with driver_on_emulators("driver_lifecycle_test", Managed, autostart=False) as driver:
        yield driver


def _connected(managed: Managed) -> list[bool]:
    return list(managed.info().connected)


def _refused(managed: Managed, words: str) -> None:
    res = managed.ros.result(send(managed, (0.0, 0.0, 0.0)))
    assert res.status == GoalStatus.STATUS_ABORTED
    assert res.result.message.startswith("refused: ") and words in res.result.message


def test_starts_unconfigured_with_its_ports_closed(managed):
    managed.goto("unconfigured")
    assert _connected(managed) == [False] * 3
    status = managed.lifecycle_status("unconfigured")
    assert status.level == DiagnosticStatus.WARN
    _refused(managed, "driver_node is unconfigured")
    stop = managed.ros.call(Trigger, "/xyt/stop", Trigger.Request())
    assert stop.success and "unconfigured" in stop.message


def test_a_transition_the_state_lacks_is_refused_and_the_node_lives_on(managed):
    managed.goto("unconfigured")
    assert not managed.transition("activate")
    assert not managed.transition(transition_id=Transition.TRANSITION_DEACTIVATE)
    assert not managed.transition("no_such_transition")
    assert managed.alive() and managed.state() == "unconfigured"
    assert "refused: the 'unconfigured' state has only" in managed.node.output()


def test_configure_opens_the_ports_but_motion_waits_for_activate(managed):
    managed.goto("unconfigured")
    assert managed.transition("configure") and managed.state() == "inactive"
    wait_for(lambda: _connected(managed) == [True] * 3, 30, "all three ports open")
    latest(managed)  # joint states flow while inactive
    _refused(managed, "driver_node is inactive")
    res = managed.ros.result(managed.reference())
    assert (
        res.status == GoalStatus.STATUS_ABORTED and "driver_node is inactive" in res.result.message
    )
    assert managed.lifecycle_status("inactive").level == DiagnosticStatus.WARN


def test_activate_enables_motion_and_deactivate_stops_a_running_move(managed):
    managed.goto("active")
    assert managed.lifecycle_status("active").level == DiagnosticStatus.OK
    res = managed.ros.result(managed.reference())
    assert res.status == GoalStatus.STATUS_SUCCEEDED, res.result.message
    start = position(managed)
    target = offset(start, managed.short)
    res = managed.ros.result(send(managed, target))
    assert res.status == GoalStatus.STATUS_SUCCEEDED, res.result.message
    assert (res.result.x, res.result.y, res.result.theta) == pytest.approx(target, abs=1e-5)

    start = position(managed)
    far = offset(start, managed.long)
    handle = send(managed, far)
    wait_motion(managed, start)
    assert managed.transition("deactivate") and managed.state() == "inactive"
    res = managed.ros.result(handle)
    assert res.status == GoalStatus.STATUS_ABORTED and res.result.error_code == 10
    assert "driver_node deactivated" in res.result.message
    stopped = position(managed)
    assert_still(managed, stopped)  # halted, and mid-way: short of the far target
    assert abs(stopped[0] - far[0]) > 1e-4 or abs(stopped[1] - far[1]) > 1e-4
    _refused(managed, "driver_node is inactive")


def test_cleanup_closes_the_ports_and_a_new_configure_reopens_them(managed):
    managed.goto("inactive")
    assert managed.transition("cleanup") and managed.state() == "unconfigured"
    assert _connected(managed) == [False] * 3
    managed.lifecycle_status("unconfigured")
    seen = len(managed.joint_states)
    managed.lifecycle_status("unconfigured")  # a diagnostics period later:
    assert len(managed.joint_states) == seen  # no joint states from closed ports
    managed.goto("active")
    wait_for(lambda: _connected(managed) == [True] * 3, 30, "all three ports open again")
    # the controllers kept their reference: a move goes straight through
    start = position(managed)
    res = managed.ros.result(send(managed, offset(start, managed.short)))
    assert res.status == GoalStatus.STATUS_SUCCEEDED, res.result.message
