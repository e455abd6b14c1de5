"""The callback guards: an exception becomes a failed response / aborted goal, logged."""

from __future__ import annotations

import pytest

pytest.importorskip("rclpy")

from rclpy.action import CancelResponse, GoalResponse  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402
from xyt_common.guard import (  # noqa: E402
    describe,
    guard_cancel,
    guard_execute,
    guard_goal,
    guard_service,
    guard_subscription,
)
from xyt_core.records.text import MESSAGE_LIMIT  # noqa: E402


class _Logger:
    def __init__(self) -> None:
        self.errors: list[str] = []

    def error(self, text: str) -> None:
        self.errors.append(text)


class _Node:
    def __init__(self) -> None:
        self.logger = _Logger()

    def get_logger(self) -> _Logger:
        return self.logger


class _Handle:
    def __init__(self) -> None:
        self.is_active = True
        self.aborted = False

    def abort(self) -> None:
        self.aborted, self.is_active = True, False


class _Result:
    def __init__(self) -> None:
        self.message = ""


def test_a_failing_service_answers_failed_with_a_bounded_reason_and_logs_the_traceback():
    node = _Node()

    def boom(_req, _resp):
        raise OverflowError("x" * 5000)

    response = guard_service(node, "load", boom)(Trigger.Request(), Trigger.Response())
    assert response.success is False
    assert response.message.startswith("internal error in load: OverflowError")
    assert len(response.message) <= MESSAGE_LIMIT
    assert "Traceback" in node.logger.errors[0] and "boom" in node.logger.errors[0]


def test_a_working_service_is_untouched():
    def ok(_req, resp):
        resp.success, resp.message = True, "fine"
        return resp

    response = guard_service(_Node(), "s", ok)(Trigger.Request(), Trigger.Response())
    assert response.success and response.message == "fine"


def test_a_failing_execute_aborts_the_goal_with_the_reason():
    node, handle = _Node(), _Handle()

    def boom(_h):
        raise MemoryError

    result = guard_execute(node, "identify", boom, _Result)(handle)
    assert handle.aborted
    assert result.message == "internal error in identify: " + describe(MemoryError())
    assert "out of memory" in result.message


def test_an_execute_that_already_ended_its_goal_is_not_aborted_twice():
    handle = _Handle()
    handle.is_active = False

    def boom(_h):
        raise RuntimeError("after succeed")

    result = guard_execute(_Node(), "a", boom, _Result)(handle)
    assert not handle.aborted and "after succeed" in result.message


def test_goal_and_cancel_callbacks():
    node = _Node()
    assert guard_goal(node, "a")(object()) == GoalResponse.ACCEPT
    assert guard_goal(node, "a", lambda g: 1 / 0)(object()) == GoalResponse.REJECT
    assert guard_cancel(node, "a")(object()) == CancelResponse.ACCEPT
    assert guard_cancel(node, "a", lambda g: 1 / 0)(object()) == CancelResponse.ACCEPT
    assert len(node.logger.errors) == 2


def test_a_failing_subscription_drops_the_message_and_logs_only_the_first_few():
    node = _Node()
    seen = []

    def cb(msg):
        if msg < 0:
            raise ValueError("negative")
        seen.append(msg)

    guarded = guard_subscription(node, "t", cb, log_first=2)
    for m in (1, -1, -2, -3, 2):
        guarded(m)
    assert seen == [1, 2] and len(node.logger.errors) == 2 and guarded.failures == [3]
    assert guard_subscription(node, "timer", lambda: 7)() == 7
