"""The simulated calibration graph with a test client, for this package's DDS tests.

`calibration_graph` starts `SimGraph` (sim_stage, sim_camera, vision_node,
calibration_node as processes), waits until it serves, and gives a sim-time
`RosHarness` and a `CalibrationClient` on its own node and single-threaded spinner
(as self_calib has it), every one of its action clients warmed up (`warm_up` with
`REFUSED_GOALS`), so no test's first goal can lose its response; everything is stopped
on exit, whatever happened.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from statistics import NormalDist
from typing import Any

import rclpy
from action_msgs.msg import GoalStatus
from rclpy.node import Node
from xyt_calibration.self_calib import CalibrationClient
from xyt_calibration.sim_graph import SimGraph
from xyt_common.rclpy_fixes import Spinner
from xyt_testing.ros import RosHarness, wait_future, wait_result
from xyt_testing.wait import WaitTimeout

#: per CalibrationClient action, goal fields the node refuses before anything moves or is
#: collected (accepted, then aborted "refused: ..."), whatever calibration is active
REFUSED_GOALS: dict[str, dict[str, Any]] = {
    "scale": {"width": -1.0},  # rectangle sides must be > 0
    "self": {"poses": 1},  # needs at least 3 poses
    "classical": {"squares": 5, "measurements": 1},  # one measurement per square at least
    "validate": {"model": "warm-up"},  # model must be 'self', 'classical' or empty
    "move": {"frame": "warm-up", "theta": float("nan")},  # finite target, known frame
    "reanchor": {"poses": 1},  # needs at least 3 poses (or a calibration)
    "commission": {"cycles": 1},  # ISO 9283 repeatability needs at least 2 cycles
}


@dataclass
class RunningGraph:
    graph: SimGraph
    ros: RosHarness
    client: CalibrationClient


def data_params(work: Path, **extra: Any) -> dict[str, Any]:
    """calibration_node's data folders under `work`, plus `extra` parameters."""
    return {
        "store_dir": str(work / "calibration"),
        "data_dir": str(work / "sessions"),
        "report_dir": str(work / "reports"),
        **extra,
    }


@contextmanager
def calibration_graph(
    work: Path, name: str, params: dict[str, dict[str, Any]], *, time_scale: float = 4.0,
    **graph_kwargs: Any,
) -> Iterator[RunningGraph]:  # fmt: skip
    """The graph with `params` per node (logs in work/logs), its harness and client."""
    own = not rclpy.ok()
    if own:
        rclpy.init()  # SimGraph.wait_ready spins on the default context's executor
    graph = SimGraph(time_scale=time_scale, params=params, log_dir=work / "logs", **graph_kwargs)
    ros = spinner = client_node = None
    try:
        graph.start()
        graph.wait_ready(timeout=120.0)
        ros = RosHarness(f"{name}_test", use_sim_time=True)
        client_node = Node(f"{name}_test_client", context=ros.context)
        spinner = Spinner(client_node)
        client = CalibrationClient(client_node)
        warm_up_all(client, REFUSED_GOALS)
        yield RunningGraph(graph, ros, client)
    finally:
        if spinner is not None:
            spinner.stop()
        if client_node is not None:
            client_node.destroy_node()
        if ros is not None:
            ros.close()
        graph.stop()
        if own and rclpy.ok():
            rclpy.shutdown()


def warm_up(client: CalibrationClient, kind: str, tries: int = 6, **refused: Any) -> None:
    """Round-trip a goal the node refuses (`refused` fields) until one is answered."""
    warm_up_all(client, {kind: refused}, tries)


def warm_up_all(
    client: CalibrationClient, refused_goals: dict[str, dict[str, Any]], tries: int = 6
) -> None:
    """Round-trip, for every action of `refused_goals`, a goal the node refuses (its
    fields), all at once, until each is answered.

    A fresh action client's first goal response can be lost while the server has not yet
    discovered the client's response reader (docs/development.md), and so can its first
    result (get_result is a service of its own; `wait_result` asks for it again): either is
    waited for with a timeout and another refused goal sent; a goal that must not be sent
    twice (one that moves the stages) goes after this. A refused goal is safe to send
    again. The actions' goals go out together, so their discoveries and round trips
    overlap: the warm-up takes about one round trip, not one per action.
    """
    for kind in refused_goals:
        action = client.clients[kind]
        assert action.wait_for_server(timeout_sec=120.0), f"no {kind} action server"
    pending = dict(refused_goals)
    for _ in range(tries):
        sent = {
            kind: client.clients[kind].send_goal_async(client.goal(kind, **fields))
            for kind, fields in pending.items()
        }
        handles = {}
        for kind, future in sent.items():
            try:
                handles[kind] = wait_future(future, 10.0, f"{kind} warm-up goal response")
            except WaitTimeout:
                continue
            assert handles[kind].accepted, f"{kind} warm-up goal rejected"
        for kind, handle in handles.items():
            try:
                response = wait_result(handle, 20.0, f"{kind} warm-up result")
            except WaitTimeout:
                # the result comes through its own service, whose first response can be
                # lost the same way (a clean-clone run under load lost it): another goal
                continue
            # a warm-up goal that ran would have moved the stages: it must have been refused
            message = response.result.message
            assert response.status == GoalStatus.STATUS_ABORTED, (kind, message)
            assert message.startswith("refused: "), (kind, message)
            del pending[kind]
        if not pending:
            return
    raise AssertionError(f"no answer to {tries} warm-up goals of {sorted(pending)}")


# -- identified parameters against the simulator's truth --------------------------------------

#: Family-wise false-alarm rate of one test's check of all its identified parameters against
#: the simulator's truth. The simulated graph's noise depends on the processes' timing, so
#: runs differ whatever the seeds: at 3 sigma each, a check of k = 3 parameters fails 0.8 %
#: of correct runs, of k = 7 1.9 % (γ at 3.09 sigma failed a clean-clone run). 1e-4 per test
#: keeps the suite's handful of such checks below one false alarm in 1000 runs.
FAMILY_FALSE_ALARM = 1e-4


def sigma_bound(k: int, rate: float = FAMILY_FALSE_ALARM) -> float:
    """Bound on |error| / sigma per parameter for a joint check of `k` parameters at the
    family-wise false-alarm `rate` (Bonferroni: two-sided rate / k each; true for any
    correlation between them): k = 1: 3.89, 3: 4.15, 6: 4.31, 7: 4.34."""
    return NormalDist().inv_cdf(1.0 - rate / (2 * k))


def assert_matches_truth(msg: Any, truth: dict[str, float]) -> dict[str, float]:
    """error / sigma per identified parameter of a Calibration message; asserts each is
    within `sigma_bound(k)` of the truth (k = the message's parameter count).

    What it still catches (k = 3, bound 4.15): a bias of 4.15 sigma in one parameter fails
    half the runs, 5 sigma four in five, 6 sigma 97 %; a wrong sign, a swapped axis or a
    unit error is hundreds of sigma. A sigma that is not finite and > 0 fails at once.
    """
    names = list(msg.parameter_names)
    assert names, "no identified parameters"
    bound = sigma_bound(len(names))
    z = {}
    for i, name in enumerate(names):
        sigma = msg.std_dev[i]
        assert math.isfinite(sigma) and sigma > 0, (name, sigma)
        z[name] = (getattr(msg, name) - truth[name]) / sigma
    bad = {k: round(v, 2) for k, v in z.items() if not abs(v) < bound}
    assert not bad, f"parameters off by more than {bound:.2f} sigma: {bad} (all: {z})"
    return z
