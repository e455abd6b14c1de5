"""One guard around every service, action and subscription callback of a node.

rclpy re-raises an exception of a callback out of the executor's ``spin``, which
ends the node (and any sequence it is running). The callbacks of the xyt nodes
handle the errors they expect; these wrappers are the backstop for the rest
(a MemoryError, an OverflowError deep in a parser, a bug): the request still
gets an answer naming what went wrong, the traceback goes to the node's log, and
the node keeps serving.

- `guard_service(node, name, callback, check=...)`: a service callback that answers a
  failed response (``success = False``, ``message`` = the bounded reason);
  every answer's ``message`` is also cut to `REPLY_LIMIT` characters (a reason
  that echoes a giant request field never goes back whole).
- `guard_execute(node, name, execute, result_type, check=...)`: an action execute
  callback that aborts the goal with ``result.message`` = the reason.
- Both answer `serving.Busy` with its reason ("busy: ..."; a goal "refused: busy: ..."),
  and with `check` (`serving.request_problem`) refuse a request or goal whose fields it
  finds unusable before the callback sees it.
- `guard_goal` / `guard_cancel`: goal and cancel callbacks (a failing goal
  callback rejects, a failing cancel callback accepts: the stages are stopped by
  the execute callback seeing the cancel request).
- `guard_subscription(node, name, callback)`: a message that breaks its
  callback is dropped and logged (the first few), the subscription goes on;
  the same for a timer callback (no message).

Messages are cut to `xyt_core.records.text.MESSAGE_LIMIT` characters and never carry
more of the exception than its type and (bounded) text.
"""

from __future__ import annotations

import functools
import traceback
from collections.abc import Callable
from typing import Any

from rclpy.action import CancelResponse, GoalResponse
from xyt_core.records.text import MESSAGE_LIMIT, bounded

from xyt_common.serving import Busy

__all__ = [
    "REPLY_LIMIT",
    "describe",
    "guard_cancel",
    "guard_execute",
    "guard_goal",
    "guard_service",
    "guard_subscription",
]


#: longest ``message`` a guarded service answers with (success messages list parameters)
REPLY_LIMIT = 5 * MESSAGE_LIMIT


def describe(exc: BaseException) -> str:
    """A short reason for an unexpected exception: its type and bounded text."""
    if isinstance(exc, MemoryError):
        return "out of memory (the request is too large for this node)"
    if isinstance(exc, RecursionError):
        return "input nested too deeply (recursion limit)"
    text = bounded(str(exc), MESSAGE_LIMIT - 40) if str(exc) else ""
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _log(node: Any, what: str, exc: BaseException) -> None:
    try:
        tb = "".join(traceback.format_exception(type(exc), exc, exc.__traceback__, limit=20))
        node.get_logger().error(f"{what} failed ({describe(exc)}); the node goes on\n{tb}")
    except Exception:  # noqa: BLE001, S110 - logging must never be what kills the node
        pass


def _refusal(response: Any, message: str) -> Any:
    if hasattr(response, "success"):
        response.success = False
    if hasattr(response, "message"):
        response.message = bounded(message)
    return response


def guard_service(
    node: Any,
    name: str,
    callback: Callable[[Any, Any], Any],
    *,
    check: Callable[[Any], str] | None = None,
) -> Callable:
    """`callback(request, response)` that answers a failed response instead of raising;
    `check(request)` non-empty: refused with that reason, the callback not called."""

    @functools.wraps(callback)
    def guarded(request: Any, response: Any) -> Any:
        try:
            problem = check(request) if check is not None else ""
            if problem:
                return _refusal(response, f"refused: {problem}")
            answer = callback(request, response)
            message = getattr(answer, "message", None)
            if isinstance(message, str) and len(message) > REPLY_LIMIT:
                answer.message = bounded(message, REPLY_LIMIT)
            return answer
        except Busy as exc:  # work that cannot be queued: refused at once, with what runs
            return _refusal(response, str(exc))
        except Exception as exc:  # noqa: BLE001 - every request gets an answer
            _log(node, f"service {name}", exc)
            try:
                fresh = type(response)()
            except Exception:  # noqa: BLE001
                fresh = response
            return _refusal(fresh, f"internal error in {name}: {describe(exc)}")

    return guarded


def _abort(node: Any, name: str, goal_handle: Any, result: Any, message: str) -> Any:
    if hasattr(result, "message"):
        result.message = bounded(message)
    try:
        if goal_handle.is_active:
            goal_handle.abort()
    except Exception as inner:  # noqa: BLE001 - already ended: the result still goes
        _log(node, f"action {name} (abort)", inner)
    return result


def guard_execute(
    node: Any,
    name: str,
    execute: Callable[[Any], Any],
    result_type: Callable[[], Any],
    *,
    check: Callable[[Any], str] | None = None,
) -> Callable:
    """`execute(goal_handle)` that aborts the goal with the reason instead of raising;
    `check(goal)` non-empty: aborted at once with "refused: <reason>"."""

    @functools.wraps(execute)
    def guarded(goal_handle: Any) -> Any:
        try:
            problem = check(goal_handle.request) if check is not None else ""
            if problem:
                node.get_logger().warning(f"{name} goal refused: {bounded(problem)}")
                return _abort(node, name, goal_handle, result_type(), f"refused: {problem}")
            return execute(goal_handle)
        except Busy as exc:
            return _abort(node, name, goal_handle, result_type(), f"refused: {exc}")
        except Exception as exc:  # noqa: BLE001 - every goal ends, with its reason
            _log(node, f"action {name}", exc)
            message = f"internal error in {name}: {describe(exc)}"
            return _abort(node, name, goal_handle, result_type(), message)

    return guarded


def guard_goal(node: Any, name: str, callback: Callable[[Any], Any] | None = None) -> Callable:
    """A goal callback (default: accept; goals are vetted by execute, which can say why)."""

    def guarded(goal: Any) -> Any:
        if callback is None:
            return GoalResponse.ACCEPT
        try:
            return callback(goal)
        except Exception as exc:  # noqa: BLE001
            _log(node, f"goal callback of {name}", exc)
            return GoalResponse.REJECT

    return guarded


def guard_cancel(node: Any, name: str, callback: Callable[[Any], Any] | None = None) -> Callable:
    """A cancel callback (default: accept); one that fails still accepts the cancel."""

    def guarded(goal_handle: Any) -> Any:
        if callback is None:
            return CancelResponse.ACCEPT
        try:
            return callback(goal_handle)
        except Exception as exc:  # noqa: BLE001
            _log(node, f"cancel callback of {name}", exc)
            return CancelResponse.ACCEPT

    return guarded


def guard_subscription(
    node: Any, name: str, callback: Callable[[Any], Any], *, log_first: int = 5
) -> Callable:
    """A subscription callback; a message that breaks it is dropped (first few logged)."""
    failures = [0]

    @functools.wraps(callback)
    def guarded(*msg: Any) -> Any:  # (a timer callback takes no message)
        try:
            return callback(*msg)
        except Exception as exc:  # noqa: BLE001 - one bad message must not end the node
            failures[0] += 1
            if failures[0] <= log_first:
                _log(node, f"subscription {name} (message dropped, failure {failures[0]})", exc)
            return None

    guarded.failures = failures  # type: ignore[attr-defined]
    return guarded
