"""driver_node on the controller emulators: rate, gaps, latencies, reconnect, fault recovery.

The emulators (`emulate_controllers`) and `driver_node` run as their own
processes, resolved like `ros2 run`; this process commands over DDS and injects
faults through the emulators' control socket. Emulated M-111.1DG at 1.5 mm/s.
Joint states are received on a side node with an executor of its own
(`rclpy_fixes.SideNode`), so that their arrival times are not delayed by this
process's own action and service traffic.

* joint_state_hz: joint states received over a few seconds, from their stamps.
* joint_state_max_gap_ms: the largest gap between the stamps of two consecutive
  joint states, from the rate window to the end of the cancels (no fault injected).
* move_latency_ms: goal accepted (goal response received here) → first joint
  state received that shows motion; median of several moves. The node starts
  the move before its goal response reaches us, so this can be near 0;
  move_latency_from_send_ms (median) and move_latency_from_send_p95_ms count
  from the goal request instead; move_latency_to_stamp_ms (median) from the goal
  request to the stamp of that joint state (the node's sampling time: the node's
  share, without the joint state's delivery here).
* cancel_stop_ms: cancel request sent → the stage stopped, i.e. the stamp of the
  first joint state from which on X stays where the canceled goal's result says
  it stopped (within STOPPED_M; stamps are the node's sampling times, one poll
  period of resolution); median. Also the node's own figure
  (cancel_stop_command_ms: cancel callback → stop commands acknowledged by the
  controllers). A cancel whose response does not list the goal came after the
  move had ended: that repetition is done again (at most 3 times).
* reconnect_s: the port comes back (reconnect sent to the emulator) → the node
  operational again (controller_info connected and joint states with the joint).
* silent_controller_stall_s: Θ stops answering for good: the longest gap in
  the joint states (of X and Y) until the node drops the silent port.
* faults: for each injectable fault, "recovered" when the goal it hit ended in
  an abort naming the fault and the next move succeeded; otherwise what happened.

    source scripts/env.sh && python benchmarks/driver.py [--repeats N] [--quick] [--runs N]

`--runs N` runs the whole measurement N times, each in a fresh process (emulators,
driver_node and this benchmark's own ROS context all new), prints every run's line and
then the worst run's figures over the runs (lowest rate, highest gap, latencies,
cancel and reconnect); it exits 1 unless every run completed with every fault
recovered. `--quick`: 2 moves, 2 cancels, a 1 s rate window (the same code paths).

Last line: one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time

from xyt_common.ros_domain import claim_domain_id

claim_domain_id()  # a private ROS domain, localhost discovery

from action_msgs.msg import GoalStatus  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from xyt_common.rclpy_fixes import SideNode  # noqa: E402
from xyt_driver.emulators.faults import send_control  # noqa: E402
from xyt_interfaces.action import MoveJoints, Reference  # noqa: E402
from xyt_interfaces.srv import GetControllerInfo  # noqa: E402
from xyt_testing.ros import NodeProcess, RosHarness, wait_for, wait_future  # noqa: E402

VELOCITY = 1.5e-3
#: [m] a joint state this close to the canceled goal's final X counts as stopped there
#: (the emulated encoder's resolution is far below; the stage moves 30 µm per poll)
STOPPED_M = 1e-7
#: keys of the JSON line and how the worst of several runs is taken
WORST = {
    "joint_state_hz": min,
    "joint_state_max_gap_ms": max,
    "move_latency_ms": max,
    "move_latency_from_send_ms": max,
    "move_latency_from_send_p95_ms": max,
    "move_latency_to_stamp_ms": max,
    "cancel_stop_ms": max,
    "cancel_stop_command_ms": max,
    "reconnect_s": max,
    "silent_controller_stall_s": max,
}


def stamp(msg: JointState) -> float:
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


def p95(values: list[float]) -> float:
    """95th percentile (linear interpolation between order statistics)."""
    s = sorted(values)
    k = 0.95 * (len(s) - 1)
    lo = int(k)
    hi = min(lo + 1, len(s) - 1)
    return s[lo] + (s[hi] - s[lo]) * (k - lo)


class Bench:
    def __init__(self, ros: RosHarness, control: str) -> None:
        self.ros = ros
        self.control = control
        self.arrivals: list[tuple[float, JointState]] = []
        self._lock = threading.Lock()
        self.side = SideNode(ros.node, "_joints")
        self.side.node.create_subscription(JointState, "/xyt/joint_states", self._on_joints, 50)
        self.side.start()
        self.move_client = ros.action_client(MoveJoints, "/xyt/move_joints")
        self.ref_client = ros.action_client(Reference, "/xyt/reference")

    def _on_joints(self, msg: JointState) -> None:
        arrived = time.time()
        with self._lock:
            self.arrivals.append((arrived, msg))

    def since(self, index: int) -> list[tuple[float, JointState]]:
        with self._lock:
            return self.arrivals[index:]

    def latest(self) -> JointState:
        n = len(self.arrivals)
        wait_for(lambda: len(self.arrivals) > n, 10, "a joint state")
        return self.arrivals[-1][1]

    def position(self) -> tuple[float, ...]:
        def complete() -> JointState | None:
            msg = self.latest()
            return msg if len(msg.name) == 3 else None

        return tuple(wait_for(complete, 30, "all three joints").position)

    def send(self, target: tuple[float, float, float], timeout: float = 0.0):
        x, y, theta = target
        return self.ros.send_goal(
            self.move_client, MoveJoints.Goal(x=x, y=y, theta=theta, timeout=timeout)
        )

    def move(self, target: tuple[float, float, float], timeout: float = 0.0):
        return self.ros.result(self.send(target, timeout), timeout=60)

    def inject(self, target: str, kind: str, **options) -> None:
        send_control(self.control, {"op": "inject", "target": target, "kind": kind, **options})

    def control_op(self, op: str, target: str) -> None:
        send_control(self.control, {"op": op, "target": target})

    def info(self) -> GetControllerInfo.Response:
        return self.ros.call(GetControllerInfo, "/xyt/controller_info", GetControllerInfo.Request())

    def wait_motion(self, start: tuple[float, ...], index: int) -> tuple[float, float]:
        """(arrival time, stamp) of the first joint state, from `index` on, away from `start`."""

        def moved() -> tuple[float, float] | None:
            for arrived, msg in self.since(index):
                if len(msg.name) == 3:
                    if max(abs(p - s) for p, s in zip(msg.position, start, strict=True)) > 1e-7:
                        return arrived, stamp(msg)
            return None

        return wait_for(moved, 30, "motion")

    def close(self) -> None:
        self.side.stop()


def far(start: tuple[float, ...], distance: float) -> tuple[float, float, float]:
    x = start[0] - distance if start[0] > 0 else start[0] + distance
    return (x, start[1], start[2])


def measure_rate(bench: Bench, seconds: float) -> float:
    first = len(bench.arrivals)
    bench.latest()
    time.sleep(seconds)  # a measurement window, not a wait for an event
    msgs = [m for _, m in bench.since(first)]
    return (len(msgs) - 1) / (stamp(msgs[-1]) - stamp(msgs[0]))


def measure_move_latency(bench: Bench, repeats: int) -> tuple[float, float, float, float]:
    """Medians (accepted → motion, sent → motion), sent → motion p95, and sent → the stamp
    of the joint state that shows motion (the node's sampling time, without the delivery
    of the joint state to this process) median [ms]."""
    from_accept, from_send, to_stamp = [], [], []
    for _ in range(repeats):
        start = bench.position()
        index = len(bench.arrivals)
        sent = time.time()
        handle = bench.send(far(start, 3e-4))
        accepted = time.time()
        assert handle.accepted
        moved, sampled = bench.wait_motion(start, index)
        from_accept.append(max(0.0, moved - accepted) * 1e3)  # motion may show before the reply
        from_send.append((moved - sent) * 1e3)
        to_stamp.append((sampled - sent) * 1e3)
        res = bench.ros.result(handle, timeout=60)
        assert res.status == GoalStatus.STATUS_SUCCEEDED, res.result.message
    return (
        statistics.median(from_accept),
        statistics.median(from_send),
        p95(from_send),
        statistics.median(to_stamp),
    )


def stopped_at(msgs: list[JointState], final: float) -> JointState:
    """The first message from which on X stays within STOPPED_M of `final`."""
    stopped = None
    for m in msgs:
        if abs(m.position[0] - final) <= STOPPED_M:
            stopped = stopped or m
        else:
            stopped = None
    if stopped is None:
        raise RuntimeError(f"X never settled at the stop position {final!r} in the joint states")
    return stopped


def measure_cancel(bench: Bench, repeats: int) -> tuple[float, float]:
    seen, reported = [], []
    tries = 0
    while len(seen) < repeats:
        tries += 1
        if tries > repeats + 3:
            raise RuntimeError(f"{tries - 1} cancels, {tries - 1 - len(seen)} after the move ended")
        start = bench.position()
        index = len(bench.arrivals)
        handle = bench.send(far(start, 4.5e-3))  # 3 s at 1.5 mm/s
        bench.wait_motion(start, index)
        time.sleep(0.2)  # well into the move
        sent = time.time()
        response = wait_future(handle.cancel_goal_async())
        res = bench.ros.result(handle, timeout=60)
        if not response.goals_canceling:  # the move had ended: not a cancel to time
            print(f"  cancel after the move ended ({res.result.message}); again", flush=True)
            continue
        assert res.status == GoalStatus.STATUS_CANCELED, res.result.message
        final = res.result.x
        for _ in range(5):
            bench.latest()  # a few joint states after the cancel
        after = [m for _, m in bench.since(index) if stamp(m) > sent - 0.5 and len(m.name) == 3]
        seen.append((stamp(stopped_at(after, final)) - sent) * 1e3)
        reported.append(float(res.result.message.split("stopped ")[1].split(" ms")[0]))
    return statistics.median(seen), statistics.median(reported)


def max_gap_ms(bench: Bench, first: int) -> float:
    """Largest gap between consecutive joint-state stamps from arrival `first` on [ms]."""
    stamps = sorted(stamp(m) for _, m in bench.since(first))
    return max(b - a for a, b in zip(stamps, stamps[1:], strict=False)) * 1e3


def measure_reconnect(bench: Bench) -> float:
    bench.inject("pi_y", "disconnect")  # stays away until told
    wait_for(lambda: not bench.info().connected[1], 30, "the node to see the loss")
    back = time.time()
    bench.control_op("reconnect", "pi_y")

    def operational() -> bool:
        return all(bench.info().connected) and any(
            arrived > back and "stage_y_joint" in m.name for arrived, m in bench.arrivals[-20:]
        )

    wait_for(operational, 30, "the node operational again")
    return time.time() - back


def measure_silent_stall(bench: Bench) -> float:
    """Θ stops answering for good: the longest gap in the joint states until it is dropped."""
    first = len(bench.arrivals)
    bench.inject("mcs", "no_reply", count=-1)
    wait_for(lambda: not bench.info().connected[2], 30, "the silent controller dropped")
    for _ in range(5):
        bench.latest()
    stamps = [stamp(m) for _, m in bench.since(first)]
    bench.control_op("clear", "mcs")
    wait_for(lambda: all(bench.info().connected), 30, "Theta back")
    return max(b - a for a, b in zip(stamps, stamps[1:], strict=False))


FAULTS = {
    "no_reply": ("pi_x", {}, "no reply", "during"),
    "garbled": ("pi_y", {}, "garbled reply", "during"),
    "truncated": ("mcs", {}, "truncated reply", "during"),
    "delay": ("pi_x", {"seconds": 0.7}, "slow reply", "during"),
    "error": ("pi_x", {"code": 1024}, "motion error", "before"),
    "stuck": ("mcs", {"count": -1}, "timeout", "before"),
    "disconnect": ("pi_y", {"seconds": 1.0}, "disconnected", "during"),
}


def try_fault(bench: Bench, kind: str) -> str:
    target, options, words, when = FAULTS[kind]
    start = bench.position()
    # 3 s at 1.5 mm/s: the fault is injected well before the move ends (a 1.3 s move ended
    # on target before a 0.7 s delay came into play at load 90)
    goal = (start[0], start[1], start[2] + 0.3) if kind == "stuck" else far(start, 4.5e-3)
    if when == "before":
        bench.inject(target, kind, **options)
    index = len(bench.arrivals)
    handle = bench.send(goal, 1.0 if kind == "stuck" else 0.0)
    if when == "during":
        bench.wait_motion(start, index)
        bench.inject(target, kind, **options)
    res = bench.ros.result(handle, timeout=60)
    if kind == "stuck":
        bench.control_op("clear", target)
    if res.status != GoalStatus.STATUS_ABORTED:
        return f"goal ended with status {res.status}: {res.result.message}"
    if words not in res.result.message:
        return f"aborted without naming it: {res.result.message}"
    wait_for(lambda: all(bench.info().connected), 30, "all controllers connected")
    again = bench.move(far(bench.position(), 1e-4))
    if again.status != GoalStatus.STATUS_SUCCEEDED:
        return f"aborted naming it, but the next move failed: {again.result.message}"
    return "recovered"


def measure(repeats: int, cancels: int, window: float) -> dict:
    """One whole measurement on fresh emulators and a fresh driver_node."""
    link_dir = tempfile.mkdtemp(prefix="xyt-bench-")
    os.rmdir(link_dir)  # the emulators create it (and remove it on exit)
    emulators = NodeProcess("xyt_driver", "emulate_controllers", ["--link-dir", link_dir])
    node = ros = bench = None
    try:
        control = os.path.join(link_dir, "control.sock")
        wait_for(lambda: os.path.exists(control), 60, "the emulators")
        params = {
            "x_port": os.path.join(link_dir, "pi_x"),
            "y_port": os.path.join(link_dir, "pi_y"),
            "theta_port": os.path.join(link_dir, "mcs"),
            "x_velocity": VELOCITY,
            "y_velocity": VELOCITY,
            "theta_velocity": 1.0,
            "reconnect_period": 0.2,
        }
        node = NodeProcess("xyt_driver", "driver_node", params=params)
        ros = RosHarness("driver_benchmark")
        bench = Bench(ros, control)
        ref = ros.result(
            ros.send_goal(bench.ref_client, Reference.Goal(x=True, y=True, theta=True)), 60
        )
        assert ref.status == GoalStatus.STATUS_SUCCEEDED, ref.result.message

        first = len(bench.arrivals)
        hz = measure_rate(bench, window)
        print(f"joint states: {hz:.1f} Hz (target 50)", flush=True)
        latency, latency_sent, latency_p95, latency_stamp = measure_move_latency(bench, repeats)
        print(
            f"move latency -> motion in joint states: {latency:.0f} ms from goal accepted, "
            f"{latency_sent:.0f} ms from goal sent (medians; p95 {latency_p95:.0f} ms); "
            f"sampled by the node {latency_stamp:.0f} ms after the goal was sent (median)",
            flush=True,
        )
        cancel_seen, cancel_node = measure_cancel(bench, cancels)
        print(
            f"cancel -> stopped: {cancel_seen:.0f} ms seen in joint states (median), "
            f"{cancel_node:.0f} ms cancel callback -> stop acknowledged (node)",
            flush=True,
        )
        gap = max_gap_ms(bench, first)
        print(f"largest gap between joint states before any fault: {gap:.0f} ms", flush=True)
        reconnect = measure_reconnect(bench)
        print(f"port back -> node operational: {reconnect:.2f} s", flush=True)
        stall = measure_silent_stall(bench)
        print(f"a controller falls silent: joint states of the others stall {stall:.2f} s at most")
        faults = {}
        for kind in FAULTS:
            faults[kind] = try_fault(bench, kind)
            print(f"fault {kind}: {faults[kind]}", flush=True)
        alive = node.returncode is None
        print(f"driver_node still running: {alive}")
    finally:
        try:
            if bench is not None:
                bench.close()
            if ros is not None:
                ros.close()
            if node is not None:
                node.stop()
        finally:
            emulators.stop()
    return {
        "joint_state_hz": round(hz, 2),
        "joint_state_max_gap_ms": round(gap, 1),
        "move_latency_ms": round(latency, 1),
        "move_latency_from_send_ms": round(latency_sent, 1),
        "move_latency_from_send_p95_ms": round(latency_p95, 1),
        "move_latency_to_stamp_ms": round(latency_stamp, 1),
        "cancel_stop_ms": round(cancel_seen, 1),
        "cancel_stop_command_ms": round(cancel_node, 1),
        "reconnect_s": round(reconnect, 3),
        "silent_controller_stall_s": round(stall, 2),
        "faults": faults,
        "node_alive": alive,
    }


def complete(run: dict) -> bool:
    """A run that ended with its figures, every fault recovered and the node alive."""
    return (
        bool(run.get("node_alive"))
        and set(run.get("faults", {})) == set(FAULTS)
        and all(v == "recovered" for v in run["faults"].values())
    )


def several(n: int, argv: list[str]) -> int:
    """`n` measurements, each in a fresh process; the worst figures over them."""
    runs: list[dict] = []
    failures: list[str] = []
    for k in range(1, n + 1):
        proc = subprocess.run(
            [sys.executable, __file__, *argv, "--runs", "1"],
            capture_output=True,
            text=True,
            timeout=900,
            check=False,
        )
        lines = proc.stdout.strip().splitlines()
        try:
            run = json.loads(lines[-1])
        except (IndexError, json.JSONDecodeError):
            tail = (proc.stderr.strip().splitlines() or ["no output"])[-1]
            failures.append(f"run {k}: exit {proc.returncode}: {tail}")
            print(f"run {k}: FAILED (exit {proc.returncode}): {tail}", flush=True)
            continue
        runs.append(run)
        if not complete(run):
            failures.append(f"run {k}: {run.get('faults')} alive={run.get('node_alive')}")
        figures = ", ".join(f"{key} {run[key]}" for key in WORST)
        print(f"run {k}: {figures}", flush=True)
    out: dict = {key: (WORST[key](r[key] for r in runs) if runs else None) for key in WORST}
    out.update(
        runs=n,
        completed=sum(complete(r) for r in runs),
        faults_recovered_in_every_run=len(runs) == n and all(complete(r) for r in runs),
        failures=failures,
    )
    print(f"worst of {n} runs ({out['completed']} complete): " + ", ".join(
        f"{key} {out[key]}" for key in WORST))  # fmt: skip
    print(json.dumps(out))
    return 0 if out["faults_recovered_in_every_run"] else 1


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=None, help="moves timed (default 20)")
    parser.add_argument("--quick", action="store_true", help="2 moves, 2 cancels, 1 s of rate")
    parser.add_argument("--runs", type=int, default=1, help="whole measurements, fresh processes")
    args = parser.parse_args()
    if args.runs > 1:
        passed = ["--quick"] if args.quick else []
        if args.repeats is not None:
            passed += ["--repeats", str(args.repeats)]
        return several(args.runs, passed)
    repeats = args.repeats or (2 if args.quick else 20)
    run = measure(repeats, 2 if args.quick else 5, 1.0 if args.quick else 3.0)
    print(json.dumps(run))
    return 0 if complete(run) else 1


if __name__ == "__main__":
    sys.exit(main())
