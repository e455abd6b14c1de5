"""How every xyt server takes requests: one queue policy, busy refusals, request checks.

The load contract (docs/conventions.md, "Load"):

- Queue. Every service, every action server's goal / result / cancel services and every
  client of them uses `REQUEST_QOS`: reliable, keep-last `REQUEST_QUEUE_DEPTH` (1000)
  requests. rclpy's default (depth 10) let DDS drop the rest of a burst without an answer:
  of 300 concurrent ForwardKinematics calls 14 were answered. `create_service`,
  `create_client` and `rclpy_fixes.SafeActionServer` / `SafeActionClient` apply it.
- Busy. Work that cannot be queued is refused at once, never left to the client's timeout:
  `Admission(what, limit)` admits at most `limit` requests of one kind at a time and
  answers the next with `Busy` ("busy: <n> <what> running (at most <limit>)..."). A long
  action already running refuses another goal with "refused: busy: <what runs>".
- Checks. `request_problem(msg)`: every float field finite (by field name and index),
  every integer count within `MAX_COUNT` (seeds excepted), every array within
  `MAX_ITEMS`, checked once for every goal and request of a node instead of at each
  call site.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

__all__ = [
    "MAX_COUNT",
    "MAX_ITEMS",
    "REQUEST_QOS",
    "REQUEST_QUEUE_DEPTH",
    "Admission",
    "Busy",
    "action_qos",
    "create_client",
    "create_service",
    "request_problem",
]

#: requests a service (or an action's goal, result, cancel service) queues before DDS drops
REQUEST_QUEUE_DEPTH = 1000
#: the QoS of every service and client of the project (both ends: requests and responses)
REQUEST_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=REQUEST_QUEUE_DEPTH,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
#: the largest count (poses, squares, measurements, cycles, ...) a request may ask for
MAX_COUNT = 100_000
#: the longest array a request may carry (test points, target σ lists, ...)
MAX_ITEMS = 100_000
#: integer fields that are not counts (any value is meaningful)
NOT_COUNTS = frozenset({"seed", "error_code", "frame"})


class Busy(Exception):  # noqa: N818 - a refusal, not an error of the node
    """The request is refused because the node is busy; the message says with what."""


class Admission:
    """At most `limit` requests of one kind in progress; the next is refused with Busy."""

    def __init__(self, what: str, limit: int) -> None:
        if limit < 1:
            raise ValueError(f"limit must be >= 1, got {limit}")
        self.what, self.limit = what, int(limit)
        self._lock = threading.Lock()
        self.running = 0
        self.refused = 0  # how many were refused so far (diagnostics, benchmarks)

    @contextmanager
    def admit(self) -> Iterator[None]:
        """Hold one of the `limit` places while the block runs (Busy if none is free)."""
        with self._lock:
            if self.running >= self.limit:
                self.refused += 1
                raise Busy(
                    f"busy: {self.running} {self.what} running (at most {self.limit}); "
                    "ask again when one has ended"
                )
            self.running += 1
        try:
            yield
        finally:
            with self._lock:
                self.running -= 1


def action_qos() -> dict[str, QoSProfile]:
    """ActionServer / ActionClient keyword arguments: the goal, result and cancel services'
    QoS (`REQUEST_QOS`)."""
    return {
        "goal_service_qos_profile": REQUEST_QOS,
        "result_service_qos_profile": REQUEST_QOS,
        "cancel_service_qos_profile": REQUEST_QOS,
    }


def create_service(
    node: Any, srv_type: Any, name: str, callback: Callable[[Any, Any], Any], **kwargs: Any
) -> Any:
    """`node.create_service` with the project's request queue (`REQUEST_QOS`)."""
    kwargs.setdefault("qos_profile", REQUEST_QOS)
    return node.create_service(srv_type, name, callback, **kwargs)


def create_client(node: Any, srv_type: Any, name: str, **kwargs: Any) -> Any:
    """`node.create_client` with the project's request queue (responses of a burst kept)."""
    kwargs.setdefault("qos_profile", REQUEST_QOS)
    return node.create_client(srv_type, name, **kwargs)


def _field_problem(name: str, value: Any, max_count: int, max_items: int) -> str:
    if isinstance(value, bool) or value is None or isinstance(value, str | bytes):
        return ""
    if isinstance(value, float):
        return "" if math.isfinite(value) else f"{name} must be finite, got {value!r}"
    if isinstance(value, int):
        if name in NOT_COUNTS or 0 <= value <= max_count:
            return ""
        return f"{name} = {value} is outside 0..{max_count}: refused"
    if hasattr(value, "get_fields_and_field_types"):
        return request_problem(value, max_count=max_count, max_items=max_items, prefix=name)
    try:
        n = len(value)
    except TypeError:
        return ""
    if n > max_items:
        return f"{name} has {n} items, more than {max_items}: refused"
    for i, item in enumerate(value):
        if isinstance(item, float) and not math.isfinite(item):
            return f"{name}[{i}] must be finite, got {float(item)!r}"
        if hasattr(item, "get_fields_and_field_types"):
            problem = request_problem(
                item, max_count=max_count, max_items=max_items, prefix=f"{name}[{i}]"
            )
            if problem:
                return problem
    return ""


def request_problem(
    msg: Any, *, max_count: int = MAX_COUNT, max_items: int = MAX_ITEMS, prefix: str = ""
) -> str:
    """What makes a request or goal message unusable, or '': a non-finite float (named by
    field and index), an integer count beyond `max_count` (fields of `NOT_COUNTS` excepted),
    an array longer than `max_items`."""
    fields = getattr(msg, "get_fields_and_field_types", None)
    if fields is None:
        return ""
    for field in fields():
        name = f"{prefix}.{field}" if prefix else field
        problem = _field_problem(name, getattr(msg, field, None), max_count, max_items)
        if problem:
            return problem
    return ""
