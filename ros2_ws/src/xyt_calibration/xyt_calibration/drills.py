"""Drills of calibration_node against a crash and bad input (its tests, benchmarks/robustness.py).

- `kill9_session(work)`: kill -9 of calibration_node mid-session, and what survived.
- `killed_bag(sessions, dataset)`: a session bag cut as a kill -9 leaves it.
- `bad_input_node(files)`: calibration_node on the hostile data roots of
  `xyt_testing.bad_input.make_bad_files`, with a HOME of its own.

`kill9_session(work)` brings up the simulated graph, starts a short
self-calibration (12 poses, 30° apart, session recorded), sends SIGKILL to
calibration_node once `kill_at` samples were published, then reads what the
killed node left: the dataset CSV and the session bag (recovered record by
record). Returns

- ``csv_samples_lost``: samples published on ``/xyt_calibration/measurements``
  that are not in the CSV (the CSV row is written before the message is sent);
- ``bag_seconds_lost``: wall seconds between the kill and the last message the
  recovered bag holds (receive times are on the simulated clock, divided by
  the time scale);
- ``bag_measurements_lost``: CSV samples missing from the bag.
"""

from __future__ import annotations

import math
import os
import signal
from pathlib import Path
from typing import Any

from xyt_testing.ros import NodeProcess


def killed_bag(sessions: Path, dataset: Any) -> Path:
    """A session bag of `dataset` cut at 60 % of its bytes (what a kill -9 leaves)."""
    from xyt_bags.bag_dataset import write_session_bag

    full = write_session_bag(sessions / ".full-bag", dataset, custom_data={"self.seed": "3"})
    data = next(full.glob("*.mcap")).read_bytes()
    killed = sessions / "killed-bag"
    killed.mkdir()
    (killed / "killed-bag_0.mcap").write_bytes(data[: int(len(data) * 0.6)])
    return killed


def bad_input_node(files: Any, **params: Any) -> NodeProcess:
    """calibration_node on `files`' data roots (`xyt_testing.bad_input.BadFiles`)."""
    return NodeProcess(
        "xyt_calibration",
        "calibration_node",
        params={
            "store_dir": str(files.store),
            "data_dir": str(files.sessions),
            "report_dir": str(files.reports),
            "record_sessions": False,
            "service_timeout": 0.5,
            "identify_timeout": 60.0,
            **params,
        },
        # HOME of its own, so a request for ~/x is seen; ROS's and the caches' files elsewhere
        env={
            "HOME": str(files.home),
            "ROS_HOME": str(files.work / "ros_home"),
            "XDG_CACHE_HOME": str(files.work / "cache"),
            "XDG_CONFIG_HOME": str(files.work / "config"),
            "MPLCONFIGDIR": str(files.work / "mpl"),
        },
    )


def kill9_session(
    work: Path, *, time_scale: float = 4.0, poses: int = 12, kill_at: int = 6
) -> dict[str, Any]:
    """Run, kill and inspect one session (see the module docstring)."""
    import rclpy
    from rclpy.node import Node
    from xyt_bags.bag_reader import BagReader
    from xyt_common.rclpy_fixes import SafeActionClient, Spinner
    from xyt_common.requests import send_goal
    from xyt_core.records.dataset import read_dataset
    from xyt_interfaces.action import SelfCalibrate
    from xyt_interfaces.msg import Measurement
    from xyt_testing.ros import RosHarness, wait_for

    from xyt_calibration.sim_graph import SimGraph

    work = Path(work)
    sessions = work / "sessions"
    params = {
        "calibration_node": {
            "store_dir": str(work / "calibration"),
            "data_dir": str(sessions),
            "report_dir": str(work / "reports"),
            "record_sessions": True,
            "vision_timeout": 4.0,
            "move_timeout": 30.0,
        }
    }
    own = not rclpy.ok()
    if own:
        rclpy.init()
    graph = SimGraph(time_scale=time_scale, params=params, log_dir=work / "logs")
    ros = spinner = None
    try:
        graph.start()
        graph.wait_ready(timeout=120.0)
        ros = RosHarness("kill9_check", use_sim_time=True)
        published = ros.collect(Measurement, "/xyt_calibration/measurements", 100)
        # the goal from a node on a single-threaded spinner of its own, as self_calib does
        client_node = Node("kill9_check_client", context=ros.context)
        spinner = Spinner(client_node)
        client = SafeActionClient(client_node, SelfCalibrate, "/xyt_calibration/self_calibrate")
        goal = SelfCalibrate.Goal(poses=poses, theta_step=math.radians(30.0), seed=1, apply=False)
        send_goal(client, goal, timeout=60.0, what="calibration_node's self_calibrate")

        def sent() -> int:
            return sum(1 for m in list(published) if m.sequence == "self")

        wait_for(lambda: sent() >= kill_at, 300.0, f"{kill_at} self-calibration samples")
        proc = graph.processes["calibration_node"]
        kill_ns = ros.node.get_clock().now().nanoseconds
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30.0)
        n_published = sent()
    finally:
        if spinner is not None:
            spinner.stop()
            client_node.destroy_node()
        if ros is not None:
            ros.close()
        graph.stop()
        if own and rclpy.ok():
            rclpy.shutdown()
    csvs = sorted(sessions.glob("*-self.csv"))
    bags = sorted(p for p in sessions.glob("*-selfcalibrate-bag") if p.is_dir())
    if not csvs or not bags:
        raise RuntimeError(
            f"no CSV or bag of the session in {sessions}: {sorted(sessions.iterdir())}"
        )
    data = read_dataset(csvs[-1])
    last_ns, bag_meas = 0, 0
    with BagReader(bags[-1], recover=True) as reader:
        recovery = reader.recovery.summary() if reader.recovery is not None else "complete"
        for m in reader.messages(decode=False):
            last_ns = max(last_ns, m.timestamp_ns)
            bag_meas += m.topic == "/xyt_calibration/measurements"
    return {
        "published": n_published,
        "csv_samples": len(data),
        "csv_samples_lost": max(0, n_published - len(data)),
        "bag_measurements": bag_meas,
        "bag_measurements_lost": max(0, len(data) - bag_meas),
        "bag_seconds_lost": round(max(0.0, (kill_ns - last_ns) * 1e-9 / time_scale), 3),
        "bag_recovery": recovery,
    }
