"""Request bursts against a server: n requests at once from several client nodes.

- `ClientPool(context, nodes)`: client nodes, each on a single-threaded spinner of its own
  (a planner's threads, several processes' clients).
- `service_burst` / `goal_burst`: `n` requests sent at once, spread over the pool's nodes;
  a `Burst` counts the answers, the busy refusals among them (``BUSY`` in the message:
  ``xyt_common.serving``) and the slowest answer.

Every client is warmed up (one answered request) before a burst: the burst then measures
the server's queue, not the first-response hazard of a fresh client
(ros2/rmw_fastrtps#390, docs/development.md). Used by the load tests and
benchmarks/robustness.py.
"""

from __future__ import annotations

import math
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

#: how a busy refusal reads (``serving.Admission``, a goal while another runs)
BUSY = "busy:"


@dataclass
class Burst:
    """What a burst of requests got."""

    requests: int = 0
    answered: int = 0  # a response or a result came (a refusal included)
    refused_busy: int = 0  # of those, refused because the node was busy
    latencies: list[float] = field(default_factory=list)  # [s] send to answer, per answer
    other: list[str] = field(default_factory=list)  # answers that were neither ok nor busy

    @property
    def max_latency_s(self) -> float:
        """[s] the slowest answer (NaN: none)."""
        return max(self.latencies) if self.latencies else math.nan

    def as_dict(self) -> dict[str, Any]:
        """The benchmark's ``burst`` entry."""
        return {
            "requests": self.requests,
            "answered": self.answered,
            "refused_busy": self.refused_busy,
            "max_latency_s": round(self.max_latency_s, 3),
        }


class ClientPool:
    """`nodes` client nodes in `context`, each spun by a `rclpy_fixes.Spinner` of its own."""

    def __init__(self, context: Any, nodes: int = 4, name: str = "burst_client") -> None:
        from rclpy.node import Node
        from xyt_common.rclpy_fixes import Spinner

        self.nodes = [Node(f"{name}_{i}", context=context) for i in range(nodes)]
        self.spinners = [Spinner(n) for n in self.nodes]

    def close(self) -> None:
        """Stop the spinners and destroy the nodes."""
        for spinner in self.spinners:
            spinner.stop()
        for node in self.nodes:
            node.destroy_node()


def _busy(message: str) -> bool:
    return BUSY in message


def service_burst(
    pool: ClientPool,
    srv_type: Any,
    name: str,
    request: Any,
    n: int,
    timeout: float = 60.0,
    warm_up: Any = None,
) -> Burst:
    """`n` calls of service `name` sent at once from the pool's nodes (round robin); each
    client first gets one answered `warm_up` request (default: `request`, re-sent if its
    answer is lost)."""
    from xyt_common import requests
    from xyt_common.serving import create_client

    clients = [create_client(node, srv_type, name) for node in pool.nodes]
    for client in clients:
        requests.call_service(
            client, warm_up or request, timeout=timeout, what=name, resend_after=5.0
        )
    burst, lock, done = Burst(requests=n), threading.Lock(), threading.Event()
    left = [n]

    def answered(sent: float, future: Any) -> None:
        latency = time.monotonic() - sent
        response = future.result()
        with lock:
            burst.answered += 1
            burst.latencies.append(latency)
            message = getattr(response, "message", "")
            if _busy(message):
                burst.refused_busy += 1
            elif not getattr(response, "success", True):
                burst.other.append(message[:120])
            left[0] -= 1
            if left[0] == 0:
                done.set()

    for i in range(n):
        sent = time.monotonic()
        future = clients[i % len(clients)].call_async(request)
        future.add_done_callback(lambda f, t=sent: answered(t, f))
    done.wait(timeout)
    for node, client in zip(pool.nodes, clients, strict=True):
        node.destroy_client(client)
    return burst


def goal_burst(
    pool: ClientPool,
    action_type: Any,
    name: str,
    goal: Any,
    n: int,
    timeout: float = 120.0,
    warm_up: Any = None,
) -> Burst:
    """`n` goals of action `name` sent at once from the pool's nodes (round robin), each
    result waited for (`requests.wait_result`); each client first round-trips `warm_up`
    (a goal the node refuses, re-sent if lost)."""
    from xyt_common import requests
    from xyt_common.rclpy_fixes import SafeActionClient

    clients = [SafeActionClient(node, action_type, name) for node in pool.nodes]
    if warm_up is not None:
        for client in clients:
            _round_trip(client, warm_up, timeout, name)
    burst, lock = Burst(requests=n), threading.Lock()
    start = threading.Barrier(n)

    def one(i: int) -> None:
        client = clients[i % len(clients)]
        start.wait(timeout)
        sent = time.monotonic()
        try:
            handle = requests.wait_future(client.send_goal_async(goal), timeout, "goal response")
            message = ""
            if handle.accepted:
                left = max(1.0, timeout - (time.monotonic() - sent))
                message = requests.wait_result(handle, left, "result").result.message
        except requests.RequestTimeout:
            return
        with lock:
            burst.answered += 1
            burst.latencies.append(time.monotonic() - sent)
            if _busy(message):
                burst.refused_busy += 1
            elif message.startswith("refused"):
                burst.other.append(message[:120])

    with ThreadPoolExecutor(max_workers=n) as workers:
        list(workers.map(one, range(n)))
    for client in clients:
        client.destroy()
    return burst


def _round_trip(client: Any, goal: Any, timeout: float, what: str) -> None:
    """One goal and its result; the goal is sent again if its response or result is lost
    (only for goals the node refuses: nothing runs twice)."""
    from xyt_common import requests

    deadline = time.monotonic() + timeout
    if not client.wait_for_server(timeout_sec=timeout):
        raise requests.RequestTimeout(f"{what} is not available")
    while True:
        try:
            handle = requests.wait_future(client.send_goal_async(goal), 5.0, "warm-up goal")
            requests.wait_result(handle, 10.0, "warm-up result")
            return
        except requests.RequestTimeout:
            if time.monotonic() > deadline:
                raise
