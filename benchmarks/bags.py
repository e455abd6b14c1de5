"""Session bags: image recording throughput and loss, replay timing, offline re-identification.

Every stream is offered reliably by `replay_session` (its own process, from a bag
written here) and recorded by `SessionRecorder` in this process (raw subscription,
check of every message, writer thread, MCAP), started once the player is on the
graph so that it requests the reliable QoS offered. Per stream: offered, received,
written, `dropped` (the recorder's queue full) and `lost_in_transport` (gaps in the
publisher's sequence numbers and the middleware's message_lost count).

* record_mb_s: 1024 x 768 mono8 frames (786 kB) as fast as the player publishes them
  (rate 1000): MB written per second of wall time, first frame received -> bag
  closed; `record_*` its counts, `record_fps` the frames received per second;
  `writer_mb_s` is the storage alone (BagWriter.write_raw of the same frames).
* loss_free_fps: the same frames at 7.5, 15, 30, 60, 120 fps of bag time, played at
  rate 1.0 (`rate_sweep`: counts per rate and the rate the player achieved): the
  highest rate at which every frame was recorded (the player's, when it fell behind).
* live_session: a session's streams together, the camera at 30 fps and joint states
  at 50 Hz for 10 s: counts per topic and whether nothing was lost.
  (A camera that publishes best effort loses large frames in DDS itself under load,
  whatever the recorder does; docs/development.md. sim_camera publishes reliably.)
* replay_timing_error_ms: a session-like stream (joint states at 50 Hz with
  jitter, measurements every ~0.4 s) replayed at rate 1.0 by `replay_session`
  and received by a subscriber in this process: median |Δt received − Δt recorded|
  over consecutive messages, and the 95th percentile.
* reidentify_s: `reidentify_from_bag` on a 1081-measurement classical session
  (paper design, synthetic.classical_dataset), reading the bag included; median of 3.

    source scripts/env.sh && python benchmarks/bags.py [--frames N] [--quick]

`--quick`: 12 frames, two rates, a 2 s live session, 50 replayed messages, one
re-identification. Last line: one JSON object.
"""

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import re  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from xyt_common.processes import executable_path  # noqa: E402
from xyt_common.ros_domain import claim_domain_id  # noqa: E402

claim_domain_id()  # a private ROS domain, localhost discovery

import rclpy  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.qos import QoSProfile  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from xyt_bags.bag_dataset import reidentify_from_bag, write_session_bag  # noqa: E402
from xyt_bags.bag_format import offered_qos  # noqa: E402
from xyt_bags.bag_typestore import default_message, ns_to_stamp, session_typestore  # noqa: E402
from xyt_bags.bag_writer import BagWriter  # noqa: E402
from xyt_bags.record_session import SessionRecorder  # noqa: E402
from xyt_core.protocol.synthetic import classical_dataset  # noqa: E402
from xyt_core.records.calibration import Calibration  # noqa: E402
from xyt_core.records.dataset import read_dataset  # noqa: E402
from xyt_interfaces.msg import Measurement  # noqa: E402

START = 1_700_000_000_000_000_000
IMAGE_TOPIC = "/camera/image_raw"
IMAGE_TYPE = "sensor_msgs/msg/Image"


class Graph:
    """A context, node and executor spinning in a thread (this process's side)."""

    def __init__(self, name: str) -> None:
        self.context = Context()
        rclpy.init(context=self.context)
        self.node = Node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        try:
            self.executor.spin()
        except Exception:  # noqa: BLE001 - shutdown
            pass

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=5.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
        self.thread.join(5.0)


def replay(bag: Path, *args: str) -> subprocess.Popen:
    """`replay_session` as its own process, resolved as `ros2 run` does."""
    exe = executable_path("xyt_bags", "replay_session")
    return subprocess.Popen(
        [sys.executable, str(exe), str(bag), *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


def frames(n: int) -> list[bytes]:
    store = session_typestore()
    rng = np.random.default_rng(0)
    base = rng.integers(0, 256, size=768 * 1024, dtype=np.uint8)
    out = []
    for k in range(n):
        msg = default_message(
            "sensor_msgs/msg/Image",
            header=default_message("std_msgs/msg/Header", stamp=ns_to_stamp(START + k)),
            height=768,
            width=1024,
            encoding="mono8",
            step=1024,
            data=np.roll(base, k),
        )
        out.append(bytes(store.serialize_cdr(msg, "sensor_msgs/msg/Image")))
    return out


def joint_state_blob() -> bytes:
    msg = default_message(
        "sensor_msgs/msg/JointState",
        header=default_message("std_msgs/msg/Header", stamp=ns_to_stamp(START)),
        name=["stage_x_joint", "stage_y_joint", "stage_theta_joint"],
        position=np.array([1e-3, -2e-3, 0.5]),
        velocity=np.zeros(3),
        effort=np.zeros(0),
    )
    return bytes(session_typestore().serialize_cdr(msg, "sensor_msgs/msg/JointState"))


def record_stream(
    graph: Graph, tmp: Path, name: str, streams: dict[str, tuple[str, list[bytes], float]],
    seconds: float, rate: float = 1.0,
) -> dict:  # fmt: skip
    """Offer `streams` (topic -> (type, blobs cycled, period s)) for `seconds` of bag time,
    reliably, from `replay_session` at `rate`, and record them with a SessionRecorder in
    this process; per topic what was offered, received, written, dropped, lost."""
    source = tmp / f"{name}-source"
    offered: dict[str, int] = {}
    with BagWriter(source) as w:  # offered reliable, so the recorder requests reliable
        events = []
        for topic, (msgtype, blobs, period) in streams.items():
            w.add_topic(topic, msgtype, qos=offered_qos())
            n = max(1, round(seconds / period))
            offered[topic] = n
            events += [(START + round(k * period * 1e9), topic, blobs[k % len(blobs)])
                       for k in range(n)]  # fmt: skip
        for stamp_ns, topic, blob in sorted(events, key=lambda e: e[0]):
            w.write_raw(topic, blob, stamp_ns)
    try:
        # the recorder starts once the player is on the graph, so that it requests the
        # reliable QoS offered; the player keeps every message until acknowledged
        depth = str(sum(offered.values()) + 10)
        proc = replay(source, "--rate", str(rate), "--wait-for-subscribers", "60", "--delay", "1",
                      "--depth", depth)  # fmt: skip
        deadline = time.monotonic() + 60
        while any(graph.node.count_publishers(t) == 0 for t in streams):
            if time.monotonic() > deadline or proc.poll() is not None:
                raise RuntimeError(f"replay_session did not come up: {proc.communicate()[0]}")
            time.sleep(0.01)
        rec = SessionRecorder(graph.node, tmp / f"{name}-recorded", topics=list(streams))
        rec.start()
        first = None
        deadline = time.monotonic() + 120 + seconds / rate
        while proc.poll() is None and time.monotonic() < deadline:
            if first is None and any(s.received for s in rec.report().topics.values()):
                first = time.monotonic()
            time.sleep(0.001)
        out = proc.communicate(timeout=30)[0]
        report = rec.stop(quiet=0.3)
        closed = time.monotonic() - 0.3  # the quiet wait is not recording work
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    topics = {
        topic: {
            "offered": offered[topic],
            "received": s.received,
            "written": s.written,
            "dropped": s.dropped,
            "lost_in_transport": s.lost,
            "missing": offered[topic] - s.written,
            "bytes": s.bytes,
        }
        for topic, s in report.topics.items()
    }
    return {
        "topics": topics,
        "seconds": closed - (first or closed),
        "player": out.strip().splitlines()[-1] if out.strip() else "",
        "player_output": out,
        "error": report.error,
    }


def lossless(run: dict) -> bool:
    """Every offered message written: none dropped, none lost."""
    return not run["error"] and all(
        t["missing"] == 0 and t["dropped"] == 0 and t["lost_in_transport"] == 0
        for t in run["topics"].values()
    )


def bench_record(graph: Graph, tmp: Path, n: int) -> dict:
    blobs = frames(min(n, 8))
    # storage alone
    t = time.perf_counter()
    with BagWriter(tmp / "writer_only") as w:
        w.add_topic(IMAGE_TOPIC, "sensor_msgs/msg/Image")
        for k in range(n):
            w.write_raw(IMAGE_TOPIC, blobs[k % len(blobs)], START + k * 133_333_333)
    writer_s = time.perf_counter() - t
    writer_mb = n * len(blobs[0]) / 1e6
    # through DDS: a reliable image stream offered by replay_session, as fast as it can
    stream = {IMAGE_TOPIC: (IMAGE_TYPE, blobs, 0.1333)}
    burst = record_stream(graph, tmp, "burst", stream, n * 0.1333, rate=1000.0)
    stats = burst["topics"][IMAGE_TOPIC]
    seconds = burst["seconds"]
    return {
        "record_mb_s": stats["bytes"] / 1e6 / seconds if seconds > 0 else 0.0,
        "record_frames": stats["written"],
        "record_dropped": stats["dropped"],
        "record_lost_in_transport": stats["lost_in_transport"],
        "record_received": stats["received"],
        "record_offered": stats["offered"],
        "record_fps": stats["received"] / seconds if seconds > 0 else 0.0,
        "writer_mb_s": writer_mb / writer_s,
        "replay_output": burst["player"],
    }


def bench_rates(
    graph: Graph, tmp: Path, rates: list[float], seconds: float, max_frames: int
) -> dict:
    """The image stream at each frame rate (bag time, played at rate 1.0): losses per rate,
    and the highest rate recorded without loss (`loss_free_fps`, the rate the player achieved)."""
    blobs = frames(8)
    sweep, best = {}, 0.0
    for fps in rates:
        span = min(seconds, max_frames / fps)
        stream = {IMAGE_TOPIC: (IMAGE_TYPE, blobs, 1.0 / fps)}
        run = record_stream(graph, tmp, f"rate-{fps:g}", stream, span)
        stats = run["topics"][IMAGE_TOPIC]
        # the rate the player achieved: its "published N messages in S s" (N - 1 periods)
        got = re.search(r"published (\d+) messages in ([\d.]+) s", run["player_output"])
        n_pub, span_s = (int(got.group(1)), float(got.group(2))) if got else (0, 0.0)
        received_fps = (n_pub - 1) / span_s if n_pub > 1 and span_s > 0 else fps
        sweep[f"{fps:g}"] = {**stats, "published_fps": received_fps, "lossless": lossless(run)}
        print(
            f"  {fps:g} fps offered: {stats['written']}/{stats['offered']} written, "
            f"{stats['lost_in_transport']} lost in transport, {stats['dropped']} dropped "
            f"({received_fps:.1f} fps published)",
            flush=True,
        )
        if lossless(run):
            best = max(best, min(fps, received_fps))
    return {"loss_free_fps": best, "rate_sweep": sweep}


def bench_live(graph: Graph, tmp: Path, fps: float, seconds: float) -> dict:
    """A live session's streams together: camera at `fps` and joint states at 50 Hz."""
    run = record_stream(
        graph,
        tmp,
        "live",
        {
            IMAGE_TOPIC: (IMAGE_TYPE, frames(4), 1.0 / fps),
            "/xyt/joint_states": ("sensor_msgs/msg/JointState", [joint_state_blob()], 0.02),
        },
        seconds,
    )
    return {"fps": fps, "seconds": seconds, "lossless": lossless(run), "topics": run["topics"]}


def bench_replay(graph: Graph, tmp: Path, count: int = 200) -> dict:
    rng = np.random.default_rng(3)
    path = tmp / "session"
    stamps: list[tuple[str, int]] = []
    with BagWriter(path) as w:
        w.add_topic("/xyt/joint_states", "sensor_msgs/msg/JointState")
        w.add_topic("/xyt_calibration/measurements", "xyt_interfaces/msg/Measurement")
        t = START
        for i in range(count):  # joint states at 50 Hz with jitter, measurements ~2.5 Hz
            t += int(20e6 + rng.normal(0, 2e6))
            w.write(
                "/xyt/joint_states",
                default_message("sensor_msgs/msg/JointState", name=["a", "b", "c"]),
                t,
            )
            stamps.append(("/xyt/joint_states", t))
            if i % 20 == 10:
                w.write(
                    "/xyt_calibration/measurements",
                    default_message("xyt_interfaces/msg/Measurement", index=i),
                    t + 3_000_000,
                )
                stamps.append(("/xyt_calibration/measurements", t + 3_000_000))
    received: list[int] = []
    lock = threading.Lock()

    def cb(_msg: object) -> None:
        now = time.monotonic_ns()
        with lock:
            received.append(now)

    qos = QoSProfile(depth=100)
    subs = [
        graph.node.create_subscription(JointState, "/xyt/joint_states", cb, qos),
        graph.node.create_subscription(Measurement, "/xyt_calibration/measurements", cb, qos),
    ]
    try:
        proc = replay(path, "--rate", "1.0", "--wait-for-subscribers", "60", "--delay", "0.5")
        out = proc.communicate(timeout=120)[0]
        deadline = time.monotonic() + 10
        while len(received) < len(stamps) and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        for sub in subs:
            graph.node.destroy_subscription(sub)
    recv = sorted(received)
    want = sorted(s for _, s in stamps)
    if len(recv) != len(want):
        raise RuntimeError(f"received {len(recv)} of {len(want)} messages:\n{out}")
    errors = np.abs(np.diff(np.asarray(recv, float)) - np.diff(np.asarray(want, float))) / 1e6
    return {
        "replay_timing_error_ms": float(np.median(errors)),
        "replay_timing_error_p95_ms": float(np.percentile(errors, 95)),
        "replay_messages": len(recv),
    }


def bench_reidentify(tmp: Path, repeats: int = 3) -> dict:
    syn = classical_dataset(seed=7)
    csv = read_dataset(syn.write_csv(tmp / "classical.csv"))
    p, c = syn.params, syn.camera
    # the calibration the session published after its measurements: a classical result
    # determines every parameter (the record refuses one without them); the truth stands in
    cal = Calibration(method="classical", gamma=p.gamma, length=p.length, tau=p.tau,
                      scale=float(c.scale), zeta=c.zeta, u0=c.u0, v0=c.v0)  # fmt: skip
    path = write_session_bag(tmp / "classical", csv, cal, custom_data={"classical.seed": "3"})
    times = []
    result = None
    for _ in range(repeats):
        t = time.perf_counter()
        result = reidentify_from_bag(path)
        times.append(time.perf_counter() - t)
    assert result is not None
    truth = [p.gamma, p.length, p.tau, c.zeta, c.u0, c.v0]
    return {
        "reidentify_s": statistics.median(times),
        "reidentify_measurements": result.n_measurements,
        "reidentify_error": {
            n: float(v - t) for n, v, t in zip(result.names, result.values, truth, strict=True)
        },
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=150, help="images in the burst run")
    parser.add_argument("--quick", action="store_true", help="small sizes, the same code paths")
    args = parser.parse_args()
    n = 12 if args.quick else args.frames
    rates = [7.5, 30.0] if args.quick else [7.5, 15.0, 30.0, 60.0, 120.0]
    # one node records every stream (a participant of its own per stream took minutes
    # to discover the player on a loaded machine)
    graph = Graph("bench_bags")
    with tempfile.TemporaryDirectory(prefix="xyt-bench-bags-") as d:
        try:
            summary = _run_all(graph, Path(d), args, n, rates)
        finally:
            graph.close()
    print(json.dumps(summary))
    return 0


def _run_all(graph: Graph, tmp: Path, args: argparse.Namespace, n: int, rates: list) -> dict:
    rec = bench_record(graph, tmp, n)
    print(
        f"recording: {rec['record_mb_s']:.1f} MB/s through DDS "
        f"({rec['record_frames']}/{rec['record_offered']} frames written, "
        f"{rec['record_dropped']} dropped by the recorder, "
        f"{rec['record_lost_in_transport']} lost in transport, "
        f"{rec['record_fps']:.0f} frames/s received); "
        f"storage alone {rec['writer_mb_s']:.0f} MB/s",
        flush=True,
    )
    print("1024 x 768 mono8 at a frame rate, reliable, played at rate 1.0:", flush=True)
    sweep = bench_rates(graph, tmp, rates, 1.0 if args.quick else 3.0, 12 if args.quick else 150)
    print(f"highest frame rate recorded without loss: {sweep['loss_free_fps']:.1f} fps")
    live = bench_live(graph, tmp, 30.0, 2.0 if args.quick else 10.0)
    print(
        "live session (camera 30 fps + joint states 50 Hz): "
        + "; ".join(
            f"{topic} {t['written']}/{t['offered']} written, {t['lost_in_transport']} lost, "
            f"{t['dropped']} dropped"
            for topic, t in live["topics"].items()
        ),
        flush=True,
    )
    rep = bench_replay(graph, tmp, 50 if args.quick else 200)
    print(
        f"replay at rate 1.0: median |Δt error| {rep['replay_timing_error_ms']:.3f} ms, "
        f"p95 {rep['replay_timing_error_p95_ms']:.3f} ms over {rep['replay_messages']} messages"
    )
    ident = bench_reidentify(tmp, 1 if args.quick else 3)
    print(
        f"offline re-identification of {ident['reidentify_measurements']} measurements: "
        f"{ident['reidentify_s']:.2f} s"
    )
    summary = {**rec, **sweep, "live_session": live, **rep, **ident}
    summary.pop("replay_output", None)
    return summary


if __name__ == "__main__":
    sys.exit(main())
