"""Bring up the simulated graph as separate processes (what a launch file does on a ROS install).

`SimGraph` starts sim_stage (publishing a simulated /clock at `time_scale` ×
real time), sim_camera, vision_node and, optionally, calibration_node, each
resolved the way `ros2 run` resolves executables and each with
`use_sim_time:=true`. Used by `self_calib --sim`, the demo, benchmarks and tests.
`error_budget` (a name, `ideal` by default, or a YAML file) and `budget_seed` go to
both sim_stage and sim_camera, so the stage and the camera are one bench
(docs/error_budget.md).

`graph_node` is the one bring-up and teardown of a graph with a spun node of the calling
process (the demo and the benchmarks use it).

Call `xyt_common.ros_domain.claim_domain_id()` before `rclpy.init` in the
process that starts the graph: the graph then has a ROS domain of its own and
can never reach (or be reached by) a real bench or another simulated graph.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterable, Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from types import TracebackType
from typing import Any

from xyt_common.node_runner import PARENT_ENV
from xyt_common.processes import ExecutableNotFound, ros_args, stop_process
from xyt_common.processes import executable_path as _executable_path

#: (node, package, executable) in start order
GRAPH_NODES: tuple[tuple[str, str, str], ...] = (
    ("sim_stage", "xyt_driver", "sim_stage"),
    ("sim_camera", "xyt_vision", "sim_camera"),
    ("vision_node", "xyt_vision", "vision_node"),
    ("calibration_node", "xyt_calibration", "calibration_node"),
)


class GraphError(RuntimeError):
    """The simulated graph could not be started or did not come up."""


class SimGraph:
    """The simulated micropositioner, camera, vision (and calibration) nodes as processes."""

    def __init__(
        self,
        *,
        time_scale: float = 10.0,
        nodes: Iterable[str] = ("sim_stage", "sim_camera", "vision_node", "calibration_node"),
        params: Mapping[str, Mapping[str, Any]] | None = None,
        log_dir: Path | None = None,
        env: Mapping[str, str] | None = None,
        error_budget: str | os.PathLike[str] = "ideal",
        budget_seed: int = 0,
    ) -> None:
        known = {name for name, _, _ in GRAPH_NODES}
        self.nodes = [name for name, _, _ in GRAPH_NODES if name in set(nodes)]
        unknown = set(nodes) - known
        if unknown:
            raise GraphError(f"unknown graph nodes {sorted(unknown)}; known: {sorted(known)}")
        if not time_scale > 0:
            raise GraphError(f"time_scale must be > 0, got {time_scale}")
        self.time_scale = time_scale
        if isinstance(budget_seed, bool) or not isinstance(budget_seed, int):
            raise GraphError(f"budget_seed must be an integer, got {budget_seed!r}")
        budget = Path(error_budget)
        # a file is passed by its absolute path (the nodes may not share our directory)
        self.error_budget = str(budget.resolve()) if budget.is_file() else str(error_budget)
        self.budget_seed = budget_seed
        self.params = {k: dict(v) for k, v in (params or {}).items()}
        self.log_dir = Path(log_dir) if log_dir else Path(tempfile.mkdtemp(prefix="xyt-sim-graph-"))
        self.env = {**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})}
        self.env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        # the nodes end when this process dies, however it dies (node_runner.watch_parent)
        self.env.setdefault(PARENT_ENV, str(os.getpid()))
        self.processes: dict[str, subprocess.Popen[bytes]] = {}
        self._logs: list[Any] = []

    def command(self, name: str) -> list[str]:
        """The command line that starts graph node `name`."""
        package, executable = next((p, e) for n, p, e in GRAPH_NODES if n == name)
        params: dict[str, Any] = {"use_sim_time": True}
        if name == "sim_stage":
            params.update(publish_clock=True, time_scale=self.time_scale)
        if name in ("sim_stage", "sim_camera"):
            params.update(error_budget=self.error_budget, budget_seed=self.budget_seed)
        if name == "vision_node":
            # Fast DDS's default transports lose most best-effort 1024x768 frames
            # (they exceed the 512 kB shared-memory segment); sim_camera publishes
            # reliably, so a reliable subscription gets every frame.
            params["reliable"] = True
        params.update(self.params.get(name, {}))
        try:
            program = _executable_path(package, executable)
        except ExecutableNotFound as exc:
            raise GraphError(str(exc)) from exc
        return [sys.executable, str(program), *ros_args(params)]

    def start(self) -> SimGraph:
        """Start every node (logs in `log_dir/<node>.log`)."""
        self.log_dir.mkdir(parents=True, exist_ok=True)
        try:
            for name in self.nodes:
                log = open(self.log_dir / f"{name}.log", "wb")  # noqa: SIM115 - closed in stop()
                self._logs.append(log)
                self.processes[name] = subprocess.Popen(
                    self.command(name),
                    stdout=log,
                    stderr=subprocess.STDOUT,
                    env=self.env,
                    start_new_session=True,
                )
        except Exception:
            self.stop()
            raise
        return self

    def check_alive(self) -> None:
        """Raise GraphError naming any node that has exited, with the end of its log."""
        for name, proc in self.processes.items():
            if proc.poll() is not None:
                tail = self.log_tail(name)
                raise GraphError(f"{name} exited with code {proc.returncode}: {tail}")

    def log_tail(self, name: str, lines: int = 5) -> str:
        """The last lines a node printed."""
        path = self.log_dir / f"{name}.log"
        try:
            text = path.read_text(errors="replace").strip().splitlines()
        except OSError:
            return ""
        return " | ".join(text[-lines:])

    def wait_ready(self, timeout: float = 60.0) -> None:
        """Wait until joint states, centroids and (if started) the calibration node are up."""
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from sensor_msgs.msg import JointState

        context = Context()
        rclpy.init(context=context)
        node = Node("sim_graph_probe", context=context)
        executor = SingleThreadedExecutor(context=context)  # not the global one: own context
        executor.add_node(node)
        seen: dict[str, threading.Event] = {"joint states": threading.Event()}
        node.create_subscription(
            JointState, "/xyt/joint_states", lambda _m: seen["joint states"].set(), 1
        )
        if "vision_node" in self.nodes:
            from xyt_interfaces.msg import Centroid

            seen["centroids"] = threading.Event()
            node.create_subscription(
                Centroid, "/xyt/centroid", lambda _m: seen["centroids"].set(), 1
            )
        client = None
        if "calibration_node" in self.nodes:
            from xyt_common.rclpy_fixes import SafeActionClient
            from xyt_interfaces.action import SelfCalibrate

            client = SafeActionClient(node, SelfCalibrate, "/xyt_calibration/self_calibrate")
        deadline = time.monotonic() + timeout
        try:
            while True:
                self.check_alive()
                executor.spin_once(timeout_sec=0.1)
                missing = [what for what, event in seen.items() if not event.is_set()]
                if client is not None and not client.server_is_ready():
                    missing.append("calibration node")
                if not missing:
                    return
                if time.monotonic() > deadline:
                    raise GraphError(
                        f"simulated graph not ready after {timeout:.0f} s: no {', '.join(missing)} "
                        f"(logs in {self.log_dir})"
                    )
        finally:
            if client is not None:
                client.destroy()
            executor.shutdown()
            node.destroy_node()
            rclpy.shutdown(context=context)

    def stop(self, timeout: float = 10.0) -> dict[str, int]:
        """Stop every node (SIGINT, then SIGTERM, then SIGKILL); return their exit codes."""
        codes = {
            name: stop_process(self.processes[name], timeout)
            for name in reversed(list(self.processes))
        }
        self.processes.clear()
        for log in self._logs:
            log.close()
        self._logs.clear()
        return codes

    def __enter__(self) -> SimGraph:
        return self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()


@contextmanager
def graph_node(
    graph: SimGraph,
    name: str,
    *,
    ready_timeout: float = 120.0,
    sim_time: bool = True,
    init: Mapping[str, Any] | None = None,
) -> Iterator[Any]:
    """Start `graph`, wait until it is ready, and yield a node `name` of this process spun
    on a background thread (``rclpy_fixes.Spinner``), with use_sim_time unless `sim_time`
    is False. On the way out, also on an error: stop spinning, destroy the node, stop the
    graph, and shut rclpy down if this call initialised it (`init`: rclpy.init's keyword
    arguments then; rclpy already up is used as it is)."""
    import rclpy
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from xyt_common.rclpy_fixes import Spinner

    own = not rclpy.ok()
    if own:
        rclpy.init(**dict(init or {}))
    node = spinner = None
    try:
        graph.start()
        graph.wait_ready(timeout=ready_timeout)
        overrides = [Parameter("use_sim_time", value=True)] if sim_time else []
        node = Node(name, parameter_overrides=overrides)
        spinner = Spinner(node)
        yield node
    finally:
        if spinner is not None:
            spinner.stop()
        if node is not None:
            node.destroy_node()
        graph.stop()
        if own and rclpy.ok():
            rclpy.shutdown()
