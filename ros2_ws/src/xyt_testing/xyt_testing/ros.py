"""rclpy helpers for tests: an in-process node spun in a background thread, and
nodes started as separate processes (the way `ros2 run` starts them).

Every wait takes a timeout and waits on an event, never on a fixed sleep, so
tests stay correct on a loaded two-core machine.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import rclpy
from rclpy.context import Context
from rclpy.executors import MultiThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
from xyt_common import requests
from xyt_common.node_runner import PARENT_ENV
from xyt_common.processes import executable_path, ros_args, stop_process
from xyt_common.rclpy_fixes import SafeActionClient, SideNode
from xyt_common.ros_domain import claim_domain_id
from xyt_common.serving import create_client

from xyt_testing.wait import DEFAULT_TIMEOUT, WaitTimeout, wait_for

__all__ = ["DEFAULT_TIMEOUT", "WaitTimeout", "wait_for"]  # re-exported for the ROS tests


def wait_future(future: Any, timeout: float = DEFAULT_TIMEOUT, what: str = "future") -> Any:
    """Wait for an rclpy Future completed by the harness's executor thread."""
    try:
        return requests.wait_future(future, timeout, what)
    except requests.RequestTimeout as exc:
        raise WaitTimeout(f"timed out after {timeout:.0f} s waiting for {what}") from exc


def wait_result(goal_handle: Any, timeout: float = DEFAULT_TIMEOUT, what: str = "result") -> Any:
    """An accepted goal's result response (`.status`, `.result`), a lost response asked for
    again (`xyt_common.requests.wait_result`); WaitTimeout after `timeout` s."""
    try:
        return requests.wait_result(goal_handle, timeout, what)
    except requests.RequestTimeout as exc:
        raise WaitTimeout(f"timed out after {timeout:.0f} s waiting for {what}") from exc


class RosHarness:
    """A context, a node and a multi-threaded executor spinning in a thread."""

    def __init__(self, name: str = "xyt_test", *, use_sim_time: bool = False) -> None:
        claim_domain_id()
        self.context = Context()
        rclpy.init(context=self.context)
        self.node = Node(
            name,
            context=self.context,
            parameter_overrides=[Parameter("use_sim_time", value=use_sim_time)],
        )
        # With sim time, /clock (200 Hz from sim_stage) is followed by a side node on an
        # executor of its own: on this MultiThreadedExecutor it delayed action answers
        # by up to 1.5 s (rclpy_fixes.SideNode explains why).
        self._clock: SideNode | None = None
        if use_sim_time:
            self._clock = SideNode(self.node, "_clock")
            self._clock.follow_clock()
            self._clock.start()
        self.executor = MultiThreadedExecutor(num_threads=4, context=self.context)
        self.executor.add_node(self.node)
        self._clients_lock = threading.Lock()
        self._clients: dict[tuple[str, type, str], Any] = {}
        self._thread = threading.Thread(target=self._spin, name="ros-harness", daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        """Spin until close(); an exception from a callback is printed, not fatal."""
        from xyt_common.rclpy_fixes import keep_spinning

        def report(exc: BaseException) -> None:
            print(f"RosHarness: callback raised {exc!r}; spinning on", file=sys.stderr)

        keep_spinning(self.executor, on_error=report)

    # -- topics ----------------------------------------------------------------
    def collect(self, msg_type: type, topic: str, qos: QoSProfile | int = 10) -> list[Any]:
        """Subscribe to `topic` and return the (growing) list of messages received."""
        received: list[Any] = []
        self.node.create_subscription(msg_type, topic, received.append, qos)
        return received

    def wait_for_message(
        self,
        msg_type: type,
        topic: str,
        predicate: Callable[[Any], bool] = lambda _m: True,
        timeout: float = DEFAULT_TIMEOUT,
        qos: QoSProfile | int = 10,
    ) -> Any:
        """Return the first message on `topic` that satisfies `predicate`."""
        got: list[Any] = []
        event = threading.Event()

        def callback(msg: Any) -> None:
            if not event.is_set() and predicate(msg):
                got.append(msg)
                event.set()

        sub = self.node.create_subscription(msg_type, topic, callback, qos)
        try:
            if not event.wait(timeout):
                raise WaitTimeout(f"no matching message on {topic} within {timeout:.0f} s")
            return got[0]
        finally:
            self.node.destroy_subscription(sub)

    # -- services and actions ---------------------------------------------------
    def call(
        self,
        srv_type: type,
        name: str,
        request: Any,
        timeout: float = DEFAULT_TIMEOUT,
        resend_after: float | None = 5.0,
    ) -> Any:
        """Call a service (waiting for it to appear) and return the response.

        A client's first response can be lost: the server sends it once it has waited
        100 ms (rmw_fastrtps) for the client's response reader, which a loaded machine
        may not have discovered by then. So clients are kept (see `_client`), and a
        request unanswered after `resend_after` s is sent again; pass None for a request
        that must not run twice.
        """
        client = self._client("service", srv_type, name)
        try:
            return requests.call_service(
                client, request, timeout=timeout, what=f"service {name}", resend_after=resend_after
            )
        except requests.RequestTimeout as exc:
            raise WaitTimeout(f"timed out after {timeout:.0f} s: {exc}") from exc

    def _client(self, kind: str, interface: type, name: str) -> Any:
        """The harness's one service or action client for `interface` on `name`.

        Kept for the harness's life: a fresh client per request would grow the node's
        wait set with every call, and expose each first response to the discovery race
        that `call` describes.
        """
        with self._clients_lock:
            client = self._clients.get((kind, interface, name))
            if client is None:
                if kind == "service":
                    client = create_client(self.node, interface, name)
                else:
                    client = SafeActionClient(self.node, interface, name)
                self._clients[(kind, interface, name)] = client
            return client

    def action_client(
        self, action_type: type, name: str, timeout: float = DEFAULT_TIMEOUT
    ) -> SafeActionClient:
        """An action client whose server is known to be up (one per action, see `_client`)."""
        client = self._client("action", action_type, name)
        if not client.wait_for_server(timeout_sec=timeout):
            raise WaitTimeout(f"action server {name} not available within {timeout:.0f} s")
        return client

    def send_goal(
        self,
        client: SafeActionClient,
        goal: Any,
        timeout: float = DEFAULT_TIMEOUT,
        feedback: Callable[[Any], None] | None = None,
    ) -> Any:
        """Send a goal; return its goal handle (check `.accepted`)."""
        return wait_future(
            client.send_goal_async(goal, feedback_callback=feedback), timeout, "goal response"
        )

    def result(self, goal_handle: Any, timeout: float = DEFAULT_TIMEOUT) -> Any:
        """Wait for an accepted goal's result (`.status`, `.result`); a lost result
        response is asked for again (`requests.wait_result`)."""
        return wait_result(goal_handle, timeout, "action result")

    def close(self) -> None:
        """Stop spinning and shut the context down."""
        try:
            if self._clock is not None:
                self._clock.stop()
            self.executor.shutdown(timeout_sec=5.0)
        finally:
            self.node.destroy_node()
            if self.context.ok():
                rclpy.shutdown(context=self.context)
            self._thread.join(timeout=5.0)


class NodeProcess:
    """An executable of a package running as its own process, logs in a file."""

    def __init__(
        self,
        package: str,
        executable: str,
        args: Iterable[str] = (),
        *,
        params: dict[str, Any] | None = None,
        log_dir: Path | None = None,
        env: dict[str, str] | None = None,
        script: Path | None = None,
    ) -> None:
        claim_domain_id()
        program = script if script is not None else executable_path(package, executable)
        cmd = [sys.executable, str(program), *args]
        cmd += ros_args(params or {})
        default_log_dir = Path(tempfile.gettempdir()) / "xyt-test-logs"
        log_dir = log_dir or Path(os.environ.get("XYT_TEST_LOG_DIR", default_log_dir))
        log_dir.mkdir(parents=True, exist_ok=True)
        self.log_path = log_dir / f"{executable}-{os.getpid()}-{time.monotonic_ns()}.log"
        self._log = open(self.log_path, "wb")  # noqa: SIM115 - closed in stop()
        self.cmd = cmd
        self.proc = subprocess.Popen(
            cmd,
            stdout=self._log,
            stderr=subprocess.STDOUT,
            # the node ends if this test process dies (node_runner.watch_parent)
            env={
                **os.environ,
                "PYTHONUNBUFFERED": "1",
                PARENT_ENV: str(os.getpid()),
                **(env or {}),
            },  # fmt: skip
            start_new_session=True,
        )

    @property
    def returncode(self) -> int | None:
        return self.proc.poll()

    def output(self) -> str:
        """Everything the process printed so far."""
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text(errors="replace")

    def wait(self, timeout: float = DEFAULT_TIMEOUT) -> int:
        """Wait for the process to exit by itself; return its exit code."""
        try:
            return self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired as exc:
            raise WaitTimeout(f"{self.cmd[1]} still running after {timeout:.0f} s") from exc

    def stop(self, timeout: float = 10.0) -> int:
        """SIGINT (clean shutdown), then SIGTERM, then SIGKILL; return the exit code."""
        code = stop_process(self.proc, timeout)
        self._log.close()
        return code
