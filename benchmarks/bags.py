"""Session bags: image recording throughput, replay timing, offline re-identification.

* record_mb_s: 1024 x 768 mono8 frames (786 kB) offered, reliable, as fast as
  `replay_session` (its own process) publishes them, recorded by
  `SessionRecorder` (raw subscription, check of every frame, writer thread,
  MCAP): MB written per second of wall time, first frame received -> bag
  closed. Frames not recorded are reported (`record_dropped`: queue full;
  `record_lost_in_transport`: the middleware's message_lost count);
  `writer_mb_s` is the storage alone (BagWriter.write_raw of the same frames).
  (A camera publishes best effort: under load DDS itself loses large frames
  then, which the recorder reports as lost in transport.)
* replay_timing_error_ms: a session-like stream (joint states at 50 Hz with
  jitter, measurements every ~0.4 s) replayed at rate 1.0 by `replay_session`
  and received by a subscriber in this process: median |Δt received − Δt recorded|
  over consecutive messages, and the 95th percentile.
* reidentify_s: `reidentify_from_bag` on a 1081-measurement classical session
  (paper design, synthetic.classical_dataset), reading the bag included; median of 3.

    source scripts/env.sh && python benchmarks/bags.py [--frames N]

Last line: one JSON object.
"""

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "ros2_ws/src/xyt_bags"))

from xyt_common.ros_domain import claim_domain_id  # noqa: E402

claim_domain_id()  # a private ROS domain, localhost discovery

import rclpy  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.qos import QoSProfile  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from xyt_bags.bag import (  # noqa: E402
    BagWriter,
    default_message,
    ns_to_stamp,
    offered_qos,
    session_typestore,
)
from xyt_bags.bag_dataset import reidentify_from_bag, write_session_bag  # noqa: E402
from xyt_bags.record_session import SessionRecorder  # noqa: E402
from xyt_core.protocol.synthetic import classical_dataset  # noqa: E402
from xyt_core.records.calibration import Calibration  # noqa: E402
from xyt_core.records.dataset import read_dataset  # noqa: E402
from xyt_interfaces.msg import Measurement  # noqa: E402

START = 1_700_000_000_000_000_000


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
    exe = ROOT / "ros2_ws/install/xyt_bags/lib/xyt_bags/replay_session"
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


def bench_record(tmp: Path, n: int) -> dict:
    blobs = frames(min(n, 8))
    # storage alone
    t = time.perf_counter()
    with BagWriter(tmp / "writer_only") as w:
        w.add_topic("/camera/image_raw", "sensor_msgs/msg/Image")
        for k in range(n):
            w.write_raw("/camera/image_raw", blobs[k % len(blobs)], START + k * 133_333_333)
    writer_s = time.perf_counter() - t
    writer_mb = n * len(blobs[0]) / 1e6
    # through DDS: a reliable image stream offered by replay_session, as fast as it can
    source = tmp / "images"
    with BagWriter(source) as w:  # offered reliable, so the recorder requests reliable
        w.add_topic("/camera/image_raw", "sensor_msgs/msg/Image", qos=offered_qos())
        for k in range(n):
            w.write_raw("/camera/image_raw", blobs[k % len(blobs)], START + k * 133_333_333)
    graph = Graph("bench_recorder")
    try:
        # the player keeps every frame until acknowledged (depth >= frames), and the
        # recorder starts once the player is on the graph, so that it requests the
        # reliable QoS offered: what is measured is the recorder, not best-effort loss
        proc = replay(
            source,
            "--rate",
            "1000",
            "--wait-for-subscribers",
            "60",
            "--delay",
            "1",
            "--depth",
            str(n + 10),
        )
        deadline = time.monotonic() + 60
        while graph.node.count_publishers("/camera/image_raw") == 0:
            if time.monotonic() > deadline or proc.poll() is not None:
                raise RuntimeError("replay_session did not come up")
            time.sleep(0.01)
        rec = SessionRecorder(graph.node, tmp / "recorded", topics=["/camera/image_raw"])
        rec.start()
        first = None
        deadline = time.monotonic() + 120
        while proc.poll() is None and time.monotonic() < deadline:
            if first is None and rec.report().topics["/camera/image_raw"].received:
                first = time.monotonic()
            time.sleep(0.001)
        out = proc.communicate(timeout=30)[0]
        report = rec.stop(quiet=0.3)
        closed = time.monotonic() - 0.3  # the quiet wait is not recording work
    finally:
        graph.close()
    stats = report.topics["/camera/image_raw"]
    seconds = closed - (first or closed)
    return {
        "record_mb_s": stats.bytes / 1e6 / seconds if seconds > 0 else 0.0,
        "record_frames": stats.written,
        "record_dropped": stats.dropped,
        "record_lost_in_transport": stats.lost,
        "record_received": stats.received,
        "record_offered": n,
        "writer_mb_s": writer_mb / writer_s,
        "replay_output": out.strip().splitlines()[-1] if out.strip() else "",
    }


def bench_replay(tmp: Path) -> dict:
    rng = np.random.default_rng(3)
    path = tmp / "session"
    stamps: list[tuple[str, int]] = []
    with BagWriter(path) as w:
        w.add_topic("/xyt/joint_states", "sensor_msgs/msg/JointState")
        w.add_topic("/xyt_calibration/measurements", "xyt_interfaces/msg/Measurement")
        t = START
        for i in range(200):  # 4 s: joint states at 50 Hz with jitter, measurements ~2.5 Hz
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
    graph = Graph("bench_player_sink")
    received: list[int] = []
    lock = threading.Lock()

    def cb(_msg: object) -> None:
        now = time.monotonic_ns()
        with lock:
            received.append(now)

    try:
        qos = QoSProfile(depth=100)
        graph.node.create_subscription(JointState, "/xyt/joint_states", cb, qos)
        graph.node.create_subscription(Measurement, "/xyt_calibration/measurements", cb, qos)
        proc = replay(path, "--rate", "1.0", "--wait-for-subscribers", "60", "--delay", "0.5")
        out = proc.communicate(timeout=120)[0]
        deadline = time.monotonic() + 10
        while len(received) < len(stamps) and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        graph.close()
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


def bench_reidentify(tmp: Path) -> dict:
    syn = classical_dataset(seed=7)
    csv = read_dataset(syn.write_csv(tmp / "classical.csv"))
    cal = Calibration(method="classical", scale=float(syn.camera.scale))
    path = write_session_bag(tmp / "classical", csv, cal, custom_data={"classical.seed": "3"})
    times = []
    result = None
    for _ in range(3):
        t = time.perf_counter()
        result = reidentify_from_bag(path)
        times.append(time.perf_counter() - t)
    assert result is not None
    p, c = syn.params, syn.camera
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
    parser.add_argument("--frames", type=int, default=150, help="images in the recording run")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="xyt-bench-bags-") as d:
        tmp = Path(d)
        rec = bench_record(tmp, args.frames)
        print(
            f"recording: {rec['record_mb_s']:.1f} MB/s through DDS "
            f"({rec['record_frames']}/{rec['record_offered']} frames written, "
            f"{rec['record_dropped']} dropped by the recorder, "
            f"{rec['record_lost_in_transport']} lost in transport); "
            f"storage alone {rec['writer_mb_s']:.0f} MB/s"
        )
        rep = bench_replay(tmp)
        print(
            f"replay at rate 1.0: median |Δt error| {rep['replay_timing_error_ms']:.3f} ms, "
            f"p95 {rep['replay_timing_error_p95_ms']:.3f} ms over {rep['replay_messages']} messages"
        )
        ident = bench_reidentify(tmp)
        print(
            f"offline re-identification of {ident['reidentify_measurements']} measurements: "
            f"{ident['reidentify_s']:.2f} s"
        )
    summary = {**rec, **rep, **ident}
    summary.pop("replay_output", None)
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
