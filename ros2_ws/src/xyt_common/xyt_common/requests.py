"""Waiting for rclpy futures, service calls and action goals: timeouts and re-sends.

One home for what the calibration node (towards the driver), `self_calib`
(towards the calibration node) and the test harness all do. None of these
functions spins: the caller's node is spun by an executor on another thread,
and these wait on the future's done-callback.

Why re-send: a fresh client's first response can be lost. The server sends it
once it has waited 100 ms (rmw_fastrtps, ros2/rmw_fastrtps#390) for the
client's response reader, which a loaded machine may not have discovered by
then. A request unanswered after `resend_after` seconds is therefore sent
again, but only where the caller says the request is safe to repeat (a stop,
a query, an action's get-result request: `wait_result`); a goal or an
identification is never re-sent.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

#: how long a safe-to-repeat request waits for its answer before it is sent again [s]
RESEND_AFTER = 5.0
#: a result request still unanswered after this long is sent again whatever the status [s]
RESULT_RESEND_EVERY = 30.0
#: action_msgs/GoalStatus codes of a goal that has ended (SUCCEEDED, CANCELED, ABORTED)
_ENDED = (4, 5, 6)


class RequestTimeout(TimeoutError):
    """No answer within the time limit (the message names what was waited for)."""


class RequestAborted(RuntimeError):
    """The wait was ended by the caller's `abort` check (cancel, shutdown, peer gone)."""


def wait_future(
    future: Any,
    timeout: float | None,
    what: str,
    *,
    abort: Callable[[], str | None] | None = None,
    poll: float = 0.05,
) -> Any:
    """The result of an rclpy future, waited for at most `timeout` s (None: no limit).

    `abort`, if given, is called every `poll` s; a non-empty string it returns
    ends the wait with RequestAborted carrying that reason.
    """
    done = threading.Event()
    future.add_done_callback(lambda _f: done.set())
    deadline = None if timeout is None else time.monotonic() + timeout
    while not done.wait(poll):
        if abort is not None:
            reason = abort()
            if reason:
                raise RequestAborted(reason)
        if deadline is not None and time.monotonic() > deadline:
            raise RequestTimeout(f"no {what} within {timeout:g} s")
    return future.result()


def wait_result(
    handle: Any,
    timeout: float | None,
    what: str,
    *,
    abort: Callable[[], str | None] | None = None,
    poll: float = 0.05,
    resend_after: float = RESEND_AFTER,
    resend_every: float = RESULT_RESEND_EVERY,
) -> Any:
    """An accepted goal's result response (`.status`, `.result`), within `timeout` s.

    Get-result is a service of the action of its own, with the goal response's hazard: its
    first response to a fresh client can be lost (ros2/rmw_fastrtps#390), and the wait
    would then last the whole timeout. It is a query, safe to repeat: the request is sent
    again once the goal's status (a topic of its own) has said the goal ended and no
    result came within `resend_after` s, and every `resend_every` s in any case (a lost
    status), at most a third of `timeout` apart, so that a lost first answer is asked for
    again at least twice before the wait gives up. The first answer wins. `abort` as in
    `wait_future`. The one result wait of the project: calibration_node's moves, the
    `calibrate` CLI, the test harness and the benchmarks use it.
    """
    if timeout is not None:
        resend_every = min(resend_every, max(timeout / 3.0, poll))
    answered = threading.Event()
    futures: list[Any] = []

    def send() -> None:
        future = handle.get_result_async()
        future.add_done_callback(lambda _f: answered.set())
        futures.append(future)

    send()
    last = time.monotonic()
    deadline = None if timeout is None else last + timeout
    ended: float | None = None
    while not answered.wait(poll):
        if abort is not None:
            reason = abort()
            if reason:
                raise RequestAborted(reason)
        now = time.monotonic()
        if deadline is not None and now > deadline:
            sent = f" (asked {len(futures)} times)" if len(futures) > 1 else ""
            raise RequestTimeout(f"no {what} within {timeout:g} s{sent}")
        if ended is None and handle.status in _ENDED:
            ended = now
        if (ended is not None and now - max(ended, last) >= resend_after) or (
            now - last >= resend_every
        ):
            send()
            last = now
    return next(f for f in futures if f.done()).result()


def call_service(
    client: Any,
    request: Any,
    *,
    timeout: float,
    what: str,
    resend_after: float | None = None,
    abort: Callable[[], str | None] | None = None,
) -> Any:
    """Call a service and return its response, within `timeout` s in all.

    Waits for the service to appear first (within the same budget). With
    `resend_after`, a request unanswered after that many seconds is sent again
    (pass it only for requests that are safe to repeat); the first answer wins.
    """
    deadline = time.monotonic() + timeout
    if not client.wait_for_service(timeout_sec=timeout):
        raise RequestTimeout(f"{what} is not available (waited {timeout:g} s)")
    answered = threading.Event()
    futures: list[Any] = []
    while True:
        future = client.call_async(request)
        future.add_done_callback(lambda _f: answered.set())
        futures.append(future)
        next_send = None if resend_after is None else time.monotonic() + resend_after
        while True:
            left = deadline - time.monotonic()
            until = left if next_send is None else min(left, next_send - time.monotonic())
            if answered.wait(max(0.0, min(until, 0.05 if abort else until))):
                return next(f for f in futures if f.done()).result()
            if abort is not None:
                reason = abort()
                if reason:
                    raise RequestAborted(reason)
            if time.monotonic() >= deadline:
                sent = f" (sent {len(futures)} times)" if len(futures) > 1 else ""
                raise RequestTimeout(f"{what} did not answer within {timeout:g} s{sent}")
            if next_send is not None and time.monotonic() >= next_send:
                break  # send again


def send_goal(
    client: Any,
    goal: Any,
    *,
    timeout: float,
    what: str,
    feedback: Callable[[Any], None] | None = None,
    abort: Callable[[], str | None] | None = None,
) -> Any:
    """Send an action goal and return its accepted goal handle (never re-sent).

    Raises RequestTimeout if the server is not there or does not answer, and
    RuntimeError if it rejects the goal.
    """
    if not client.wait_for_server(timeout_sec=timeout):
        raise RequestTimeout(f"{what} is not available (waited {timeout:g} s)")
    kwargs = {"feedback_callback": feedback} if feedback is not None else {}
    handle = wait_future(
        client.send_goal_async(goal, **kwargs), timeout, f"goal response from {what}", abort=abort
    )
    if not handle.accepted:
        raise RuntimeError(f"{what} rejected the goal")
    return handle


def parameter_client(node: Any, target: str) -> Any:
    """A client of the `target` node's set_parameters service."""
    from rcl_interfaces.srv import SetParameters

    return node.create_client(SetParameters, f"/{target.strip('/')}/set_parameters")


def set_parameter(client: Any, name: str, value: Any, timeout: float = 30.0) -> bool:
    """Set one parameter through a set_parameters `client` (re-sent after RESEND_AFTER: a
    set is safe to repeat); whether the node took it. RequestTimeout after `timeout` s."""
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter

    request = SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()])
    got = call_service(client, request, timeout=timeout, what=f"set {name}",
                       resend_after=RESEND_AFTER)  # fmt: skip
    return bool(got.results) and got.results[0].successful
