"""xyt_common.requests over real DDS: timeouts, re-sends of safe requests, goal refusal."""

from __future__ import annotations

import threading
import time

import pytest

rclpy = pytest.importorskip("rclpy")

from rclpy.callback_groups import ReentrantCallbackGroup  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import MultiThreadedExecutor  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402
from xyt_common import requests  # noqa: E402
from xyt_common.rclpy_fixes import keep_spinning  # noqa: E402

pytestmark = pytest.mark.ros


@pytest.fixture
def graph():
    """A server node and a client node in one context, spun by a multi-threaded executor."""
    context = Context()
    rclpy.init(context=context)
    server = rclpy.create_node("requests_server", context=context)
    client_node = rclpy.create_node("requests_client", context=context)
    executor = MultiThreadedExecutor(num_threads=4, context=context)
    executor.add_node(server)
    executor.add_node(client_node)
    thread = threading.Thread(target=keep_spinning, args=(executor,), daemon=True)
    thread.start()
    yield server, client_node
    executor.shutdown(timeout_sec=5.0)
    server.destroy_node()
    client_node.destroy_node()
    rclpy.shutdown(context=context)
    thread.join(timeout=5.0)


def _slow_first_server(server, release: threading.Event) -> list[int]:
    """/slow answers its first request only once `release` is set, later ones at once."""
    calls: list[int] = []

    def answer(_req, resp):
        calls.append(len(calls) + 1)
        n = len(calls)
        if n == 1:
            release.wait(30.0)
        resp.success, resp.message = True, f"answer to request {n}"
        return resp

    server.create_service(Trigger, "/slow", answer, callback_group=ReentrantCallbackGroup())
    return calls


def test_an_unanswered_safe_request_is_sent_again_and_the_first_answer_wins(graph):
    server, node = graph
    release = threading.Event()
    calls = _slow_first_server(server, release)
    client = node.create_client(Trigger, "/slow")
    try:
        resp = requests.call_service(
            client, Trigger.Request(), timeout=30.0, what="/slow", resend_after=0.5
        )
    finally:
        release.set()
    assert resp.message == "answer to request 2"
    assert len(calls) >= 2


def test_without_resend_a_slow_service_times_out_naming_it(graph):
    server, node = graph
    release = threading.Event()
    calls = _slow_first_server(server, release)
    client = node.create_client(Trigger, "/slow")
    try:
        with pytest.raises(requests.RequestTimeout, match=r"/slow did not answer within 1 s"):
            requests.call_service(client, Trigger.Request(), timeout=1.0, what="/slow")
    finally:
        release.set()
    assert calls == [1]


def test_a_missing_service_is_named(graph):
    _server, node = graph
    client = node.create_client(Trigger, "/nobody")
    with pytest.raises(requests.RequestTimeout, match="/nobody is not available"):
        requests.call_service(client, Trigger.Request(), timeout=0.5, what="/nobody")


def test_abort_ends_a_wait_with_its_reason(graph):
    server, node = graph
    release = threading.Event()
    _slow_first_server(server, release)
    client = node.create_client(Trigger, "/slow")
    assert client.wait_for_service(timeout_sec=30.0)
    future = client.call_async(Trigger.Request())
    try:
        with pytest.raises(requests.RequestAborted, match="cancelled by the test"):
            requests.wait_future(future, 30.0, "answer", abort=lambda: "cancelled by the test")
    finally:
        release.set()
    assert requests.wait_future(future, 30.0, "answer").success


class _LosingClient:
    """A SafeActionClient that drops the first result response it takes, as a lost first
    response of a fresh client does (ros2/rmw_fastrtps#390): the loss itself cannot be
    forced, everything else is real DDS."""

    @staticmethod
    def create(node, action_type, name):
        from xyt_common.rclpy_fixes import SafeActionClient

        class Losing(SafeActionClient):
            dropped = 0

            async def execute(self, taken_data):
                if "result" in taken_data and not Losing.dropped:
                    Losing.dropped += 1
                    taken_data = {k: v for k, v in taken_data.items() if k != "result"}
                await super().execute(taken_data)

        return Losing(node, action_type, name)


def _move_server(server):
    from rclpy.action import ActionServer
    from xyt_interfaces.action import MoveJoints

    def execute(handle):
        handle.succeed()
        return MoveJoints.Result(x=handle.request.x, message="done")

    return ActionServer(server, MoveJoints, "/lossy_move", execute)


def test_a_lost_result_response_is_asked_for_again_once_the_goal_has_ended(graph):
    from xyt_interfaces.action import MoveJoints

    server, node = graph
    _move_server(server)
    client = _LosingClient.create(node, MoveJoints, "/lossy_move")
    handle = requests.send_goal(client, MoveJoints.Goal(x=1e-3), timeout=30.0, what="mover")
    response = requests.wait_result(handle, 30.0, "move result", resend_after=0.5)
    assert type(client).dropped == 1
    assert response.status == 4 and response.result.x == 1e-3
    assert response.result.message == "done"


def test_without_asking_again_a_lost_result_is_waited_for_in_vain(graph):
    from xyt_interfaces.action import MoveJoints

    server, node = graph
    _move_server(server)
    client = _LosingClient.create(node, MoveJoints, "/lossy_move")
    handle = requests.send_goal(client, MoveJoints.Goal(x=1e-3), timeout=30.0, what="mover")
    future = handle.get_result_async()
    deadline = time.monotonic() + 60.0
    while not type(client).dropped and time.monotonic() < deadline:
        time.sleep(0.05)
    assert type(client).dropped == 1
    with pytest.raises(requests.RequestTimeout, match="no move result within 2 s"):
        requests.wait_future(future, 2.0, "move result")


def test_safe_action_server_answers_a_goal_expired_before_its_result_is_set():
    """The canary's race (test_rclpy_canaries.expire_in_the_window) with SafeActionServer:
    the spin goes on, the waiting result request gets the result, and the expired goal is
    then forgotten."""
    import rclpy
    from action_msgs.msg import GoalStatus
    from rclpy.context import Context
    from test_rclpy_canaries import expire_in_the_window
    from xyt_common.rclpy_fixes import SafeActionServer

    context = Context()
    rclpy.init(context=context)
    try:
        errors, result, server = expire_in_the_window(
            context, SafeActionServer, settled=lambda s: not s._result_futures
        )
    finally:
        rclpy.try_shutdown(context=context)
    assert not errors, errors
    assert result.done() and result.result().status == GoalStatus.STATUS_ABORTED
    assert result.result().result.message == "aborted"
    assert not server._result_futures and not server._goal_handles  # forgotten after all


def test_safe_action_server_keeps_a_goal_accepted_before_its_clock_ran():
    """A goal stamped 0 (use_sim_time before the first /clock) is hours old to rcl and
    expires as it ends: SafeActionServer keeps it, so a result request that comes after
    the expiry is answered with the result, not STATUS_UNKNOWN and an empty one (a
    clean-clone run's warm-up of a refused classical goal got that)."""
    import rclpy
    from action_msgs.msg import GoalStatus
    from rclpy.context import Context
    from test_rclpy_canaries import expire_in_the_window
    from xyt_common.rclpy_fixes import SafeActionServer

    context = Context()
    rclpy.init(context=context)
    try:
        errors, result, server = expire_in_the_window(
            context, SafeActionServer, stamp_s=0, ask_again=True
        )
    finally:
        rclpy.try_shutdown(context=context)
    assert not errors, errors
    assert result.done() and result.result().status == GoalStatus.STATUS_ABORTED
    assert result.result().result.message == "aborted"
    assert len(server._goal_handles) == 1 and len(server._xyt_unclocked) == 1  # kept


class _FakeFuture:
    def __init__(self) -> None:
        self._done, self._value, self._callbacks = False, None, []

    def add_done_callback(self, cb) -> None:
        self._callbacks.append(cb)
        if self._done:
            cb(self)

    def done(self) -> bool:
        return self._done

    def result(self):
        return self._value

    def set_result(self, value) -> None:
        self._done, self._value = True, value
        for cb in self._callbacks:
            cb(self)


class _StatusLostHandle:
    """A goal handle whose status never arrives and whose first result answer is lost."""

    status = 0  # unknown: the status message was lost too

    def __init__(self) -> None:
        self.asked = 0

    def get_result_async(self):
        self.asked += 1
        future = _FakeFuture()
        if self.asked > 1:
            future.set_result("the result")
        return future


def test_a_lost_result_is_asked_for_again_within_the_timeout_even_without_a_status():
    """The result's first answer and the goal's status both lost: a move_timeout shorter
    than RESULT_RESEND_EVERY still asks again (a third of the timeout) instead of waiting
    it out for nothing."""
    handle = _StatusLostHandle()
    assert requests.wait_result(handle, 3.0, "move result", poll=0.01) == "the result"
    assert handle.asked == 2
