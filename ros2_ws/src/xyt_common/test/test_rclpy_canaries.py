"""Canaries: each rclpy bug that `rclpy_fixes` works around, reproduced WITHOUT the workaround.

Each test asserts that the installed rclpy still has the bug. When one fails, upstream
has fixed it: the message names the workaround that is then obsolete (remove it, and
this canary). Citations and fixed versions: the docstrings of `rclpy_fixes` and
docs/development.md ("rclpy bugs worked around").

All three reproductions are deterministic: the moment a second thread would have to
hit (a response handled before its request is registered, an entity destroyed while
the wait set is built) is forced in-process, in the same order every run. Each test
has its own Context; waits are on events with generous timeouts, no sleeps.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from typing import Any

import pytest

rclpy = pytest.importorskip("rclpy")

from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402

pytestmark = pytest.mark.ros

TIMEOUT = 30.0  # [s] for anything DDS has to deliver on a loaded 2-core machine
FIXED_WAIT = 10.0  # [s] how long the forced ordering waits before concluding "fixed"


@pytest.fixture
def context() -> Iterator[Context]:
    ctx = Context()
    rclpy.init(context=ctx)
    try:
        yield ctx
    finally:
        rclpy.try_shutdown(context=ctx)


def _obsolete(workaround: str, upstream: str) -> str:
    return (
        f"rclpy {_rclpy_version()} no longer has the bug fixed by {upstream}: "
        f"{workaround} is obsolete; remove it and this canary"
    )


def _rclpy_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    for dist in ("rclpy", "ros-rclpy", "ros-jazzy-rclpy"):
        try:
            return version(dist)
        except PackageNotFoundError:
            continue
    return "(unknown version)"


# --- guard_lifecycle_transitions: ros2/rclpy#1209, fixed by ros2/rclpy#1319 -------------


def test_lifecycle_change_state_with_an_unavailable_transition_raises(context):
    """An `activate` request to an unconfigured node raises RCLError out of the callback.

    The executor re-raises it, so the node's spin ends on a client's mistake.
    """
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
    from rclpy.lifecycle import LifecycleNode

    node = LifecycleNode("canary_lifecycle", context=context)
    try:
        request = ChangeState.Request()
        request.transition.id = Transition.TRANSITION_ACTIVATE  # not available: unconfigured
        try:
            response = node._service_change_state.callback(request, ChangeState.Response())
        except _rclpy.RCLError:
            return  # the bug is there: guard_lifecycle_transitions is still needed
        assert response.success is False, "an unavailable transition was reported done"
        pytest.fail(_obsolete("rclpy_fixes.guard_lifecycle_transitions", "ros2/rclpy#1319"))
    finally:
        node.destroy_node()


# --- SafeActionClient: ros2/rclpy#1123, fixed by ros2/rclpy#1308 (Jazzy: #1517, 7.1.6) ---


class _SendThenWaitForTheResponse:
    """The action client's C handle, with the goal send held until its response is handled.

    This is the interleaving a multi-threaded executor can produce: the goal response
    is taken and executed between `send_goal_request` and the registration of its
    sequence number in `send_goal_async`.
    """

    def __init__(self, handle: Any, handled: threading.Event) -> None:
        self._handle = handle
        self._handled = handled
        self.response_handled_first: bool | None = None

    def send_goal_request(self, request: Any) -> int:
        sequence = self._handle.send_goal_request(request)
        self.response_handled_first = self._handled.wait(FIXED_WAIT)
        return sequence

    def __enter__(self) -> Any:
        return self._handle.__enter__()

    def __exit__(self, *exc: Any) -> None:
        self._handle.__exit__(*exc)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._handle, name)


def test_action_client_drops_a_goal_response_handled_before_send_goal_async_returns(context):
    pytest.importorskip("xyt_interfaces")
    from rclpy.action import ActionClient, ActionServer
    from xyt_interfaces.action import Reference

    def execute(goal_handle: Any) -> Any:
        goal_handle.succeed()
        return Reference.Result(message="done")

    server_node = Node("canary_action_server", context=context)
    client_node = Node("canary_action_client", context=context)
    server = ActionServer(server_node, Reference, "canary_reference", execute)
    client = ActionClient(client_node, Reference, "canary_reference")
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(server_node)
    executor.add_node(client_node)
    stop = threading.Event()

    def spin() -> None:
        while not stop.is_set() and context.ok():
            executor.spin_once(timeout_sec=0.1)

    spinner = threading.Thread(target=spin, name="canary-spin", daemon=True)
    spinner.start()
    try:
        assert client.wait_for_server(timeout_sec=TIMEOUT), "no action server"
        # one ordinary goal first: discovery complete both ways, the server answers
        warm_up = client.send_goal_async(Reference.Goal(x=True))
        done = threading.Event()
        warm_up.add_done_callback(lambda _: done.set())
        assert done.wait(TIMEOUT), "the warm-up goal got no response"

        handled = threading.Event()
        original_execute = client.execute

        async def execute_and_tell(taken_data: Any) -> None:
            await original_execute(taken_data)
            if "goal" in taken_data:
                handled.set()

        client.execute = execute_and_tell
        forced = _SendThenWaitForTheResponse(client._client_handle, handled)
        client._client_handle = forced
        try:
            future = client.send_goal_async(Reference.Goal(y=True))
        finally:
            client._client_handle = forced._handle
        if not forced.response_handled_first:
            # the response could not be handled before registration: the send is serialised
            pytest.fail(_obsolete("rclpy_fixes.SafeActionClient", "ros2/rclpy#1308"))
        # the only goal response was handled (and ignored) before the future was
        # registered: nothing can complete it any more
        assert not future.done(), _obsolete("rclpy_fixes.SafeActionClient", "ros2/rclpy#1308")
    finally:
        stop.set()
        spinner.join(timeout=TIMEOUT)
        client.destroy()
        server.destroy()
        executor.shutdown(timeout_sec=1.0)
        client_node.destroy_node()
        server_node.destroy_node()


# --- spin / Spinner: ros2/rclpy#1284, fixed by ros2/rclpy#1590 (rolling) ----------------


def test_spin_once_raises_invalid_handle_for_an_event_handler_destroyed_while_waiting(context):
    """A subscription destroyed while the executor builds its wait set ends `spin_once`.

    The executor lists the waitables (a subscription's QoS event handlers among
    them), enters each (an InvalidHandle there is caught), and then adds *every*
    listed waitable to the wait set, the destroyed one too: InvalidHandle escapes.
    The destruction is placed in that window by a waitable listed before the
    handlers whose `__enter__` destroys the subscription, as another thread would.
    """
    from rclpy.exceptions import InvalidHandle
    from rclpy.waitable import NumberOfEntities, Waitable
    from std_msgs.msg import Empty

    class DestroyOnEnter(Waitable):
        def __init__(self, node: Node) -> None:
            super().__init__(node.default_callback_group)
            self.node = node
            self.victim: Any = None

        def __enter__(self) -> DestroyOnEnter:
            if self.victim is not None:
                self.node.destroy_subscription(self.victim)
                self.victim = None
            return self

        def __exit__(self, *exc: Any) -> None:
            pass

        def get_num_entities(self) -> NumberOfEntities:
            return NumberOfEntities()

        def add_to_wait_set(self, wait_set: Any) -> None:
            pass

        def is_ready(self, wait_set: Any) -> bool:
            return False

        def take_data(self) -> None:
            return None

        async def execute(self, taken_data: Any) -> None:
            pass

    node = Node("canary_destroy", context=context)
    executor = SingleThreadedExecutor(context=context)
    try:
        destroyer = DestroyOnEnter(node)
        node.add_waitable(destroyer)  # listed before the subscription's event handlers
        subscription = node.create_subscription(Empty, "canary_topic", lambda _: None, 1)
        assert subscription.event_handlers, "no QoS event handler: the reproduction needs one"
        destroyer.victim = subscription
        executor.add_node(node)
        try:
            executor.spin_once(timeout_sec=0.0)
        except InvalidHandle:
            return  # the bug is there: rclpy_fixes.spin and Spinner's guard are still needed
        pytest.fail(_obsolete("rclpy_fixes.spin (and Spinner's InvalidHandle case)", "#1590"))
    finally:
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()


# --- SafeActionServer: ros2/rclpy#1236 / #1667, fix proposed in ros2/rclpy#1668 --------


def expire_in_the_window(
    context: Context, server_class: type, settled: Any = None, *, stamp_s: int = 1,
    ask_again: bool = False,
) -> tuple[list, Any, Any]:  # fmt: skip
    """A goal that rcl expires between its execute callback ending and its result being set.

    The expiry is forced there in-process: the execute callback, after aborting the goal,
    runs the server's expiry coroutine for it, as the executor's expire task on another
    thread would, for the goal stamped `stamp_s` (0: accepted before the node's clock
    ran). A result request is registered first. Returns (exceptions the spin raised, the
    result future, the server) once the spin failed or the result came, and
    `settled(server)` holds (when given; the spin goes on meanwhile). With `ask_again`,
    the result future is that of a second request, sent once the first was answered.
    """
    pytest.importorskip("xyt_interfaces")
    from action_msgs.msg import GoalInfo
    from builtin_interfaces.msg import Time
    from rclpy.executors import MultiThreadedExecutor
    from xyt_common.rclpy_fixes import SafeActionClient
    from xyt_interfaces.action import Reference

    asked, release = threading.Event(), threading.Event()
    holder: dict[str, Any] = {}

    def execute(goal_handle: Any) -> Any:
        assert release.wait(TIMEOUT), "the result request never reached the server"
        goal_handle.abort()
        info = GoalInfo(goal_id=goal_handle.goal_id, stamp=Time(sec=stamp_s))
        expiry = holder["server"]._execute_expire_goals([info])
        try:
            expiry.send(None)
        except StopIteration:
            pass
        return Reference.Result(message="aborted")

    server_node = Node("canary_expire_server", context=context)
    client_node = Node("canary_expire_client", context=context)
    server = holder["server"] = server_class(server_node, Reference, "canary_expire", execute)
    original = server._execute_get_result_request

    async def tell_when_asked(request: Any) -> None:
        await original(request)
        asked.set()

    server._execute_get_result_request = tell_when_asked
    client = SafeActionClient(client_node, Reference, "canary_expire")
    executor = MultiThreadedExecutor(num_threads=4, context=context)
    executor.add_node(server_node)
    executor.add_node(client_node)
    stop, failed, errors = threading.Event(), threading.Event(), []

    def spin() -> None:
        while not stop.is_set() and context.ok():
            try:
                executor.spin_once(timeout_sec=0.1)
            except Exception as exc:  # noqa: BLE001 - what the node's spin would die of
                errors.append(exc)
                failed.set()

    spinner = threading.Thread(target=spin, name="canary-expire-spin", daemon=True)
    spinner.start()
    try:
        assert client.wait_for_server(timeout_sec=TIMEOUT), "no action server"
        sent = client.send_goal_async(Reference.Goal(x=True))
        accepted = threading.Event()
        sent.add_done_callback(lambda _: accepted.set())
        assert accepted.wait(TIMEOUT) and sent.result().accepted, "the goal was not accepted"
        result = sent.result().get_result_async()
        assert asked.wait(TIMEOUT), "the server did not take the result request"
        release.set()
        came = threading.Event()
        result.add_done_callback(lambda _: came.set())
        deadline = threading.Event()
        for _ in range(int(TIMEOUT / 0.1)):
            if came.is_set() or failed.is_set() or deadline.wait(0.1):
                break
        for _ in range(int(TIMEOUT / 0.1) if settled is not None else 0):
            if failed.is_set() or settled(server) or deadline.wait(0.1):
                break
        if ask_again and came.is_set():
            result = sent.result().get_result_async()
            again = threading.Event()
            result.add_done_callback(lambda _: again.set())
            again.wait(TIMEOUT)
        return errors, result, server
    finally:
        stop.set()
        spinner.join(timeout=TIMEOUT)
        client.destroy()
        server.destroy()
        executor.shutdown(timeout_sec=1.0)
        client_node.destroy_node()
        server_node.destroy_node()


def test_action_server_loses_the_result_of_a_goal_expired_before_its_result_is_set(context):
    from rclpy.action import ActionServer

    errors, result, _ = expire_in_the_window(context, ActionServer)
    assert any(isinstance(e, KeyError) for e in errors), _obsolete(
        "rclpy_fixes.SafeActionServer", "ros2/rclpy#1668"
    )
    assert not result.done()
