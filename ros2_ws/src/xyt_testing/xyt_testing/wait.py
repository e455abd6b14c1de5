"""Waiting on a condition in a test, without ROS: poll cheaply until true or time out."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

DEFAULT_TIMEOUT = 30.0  # [s] generous: tests share a loaded two-core machine


class WaitTimeout(TimeoutError):
    """A test wait ran out of time.

    Not an AssertionError: a test's `except AssertionError` (around a check it expects to
    fail) must not swallow a wait that ran out of time, nor a wait's caller mistake a
    timeout for a failed check. Catch `WaitTimeout` itself where a timeout is expected.
    """


def wait_for(predicate: Callable[[], Any], timeout: float = DEFAULT_TIMEOUT, what: str = "") -> Any:
    """Poll `predicate` (cheaply, every 10 ms) until it is truthy; return its value."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise WaitTimeout(f"timed out after {timeout:.0f} s waiting for {what or predicate}")
        time.sleep(0.01)
