"""Vision benchmark: centroid precision against rendered truth, throughput, latency.

Prints human-readable lines, then as its last line one JSON object:
  rms_px         refined centroid vs truth, rms of the 2-D error, default noise
  bias_px        |mean 2-D error| of the refined centroid
  binary_rms_px  the paper's plain binary-blob centroid on the same frames
  fps            1024 x 768 frames through find_sphere per second of CPU, one core
  latency_ms     image published -> centroid received through the ROS graph, median
                 (null when the ROS workspace is not available)

Usage: python benchmarks/vision.py [--frames N] [--seed S] [--no-ros] [--quick]
(latency needs the workspace: source scripts/env.sh first)
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import signal  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402
from xyt_vision.centroid import find_sphere  # noqa: E402
from xyt_vision.render import MicroscopeRenderer  # noqa: E402


def precision(frames: int, seed: int) -> dict[str, float]:
    renderer = MicroscopeRenderer(seed=seed)
    rng = np.random.default_rng(seed + 1)
    errs: dict[str, list[tuple[float, float]]] = {"edge": [], "moments": [], "binary": []}
    images = []
    for _ in range(frames):
        u, v = rng.uniform(130.0, 1024 - 130.0), rng.uniform(130.0, 768 - 130.0)
        img = renderer.render(u, v)
        images.append(img)
        d = find_sphere(img)
        if not d.found:
            raise RuntimeError(f"sphere not found at ({u:.2f}, {v:.2f}): {d.reason}")
        errs["edge"].append((d.u - u, d.v - v))
        errs["binary"].append((d.u_binary - u, d.v_binary - v))
        m = find_sphere(img, refine="moments")
        errs["moments"].append((m.u - u, m.v - v))
    out = {}
    for name, e in errs.items():
        a = np.asarray(e)
        out[f"{name}_rms"] = float(np.sqrt((a**2).sum(axis=1).mean()))
        out[f"{name}_bias"] = float(np.linalg.norm(a.mean(axis=0)))
        out[f"{name}_max"] = float(np.sqrt((a**2).sum(axis=1)).max())
    out["images"] = images
    return out


def throughput(images: list[np.ndarray], seconds: float = 2.0) -> tuple[float, float]:
    """find_sphere frames per second: (per CPU second of this single-threaded process, wall)."""
    n, t0, c0 = 0, time.perf_counter(), time.process_time()
    while True:
        for img in images:
            find_sphere(img)
            n += 1
        dt = time.perf_counter() - t0
        if dt >= seconds:
            return n / (time.process_time() - c0), n / dt


def render_rate(seconds: float = 1.0) -> tuple[float, float]:
    """Renderer frames per second: (per CPU second, wall)."""
    renderer = MicroscopeRenderer(seed=3)
    n, t0, c0 = 0, time.perf_counter(), time.process_time()
    while time.perf_counter() - t0 < seconds:
        renderer.render(400.0 + 0.37 * n % 200, 380.0)
        n += 1
    return n / (time.process_time() - c0), n / (time.perf_counter() - t0)


def _private_ros_domain() -> None:
    """Claim a ROS domain no other run uses (the project's helper), discovery on localhost."""
    try:
        from xyt_common.ros_domain import claim_domain_id
    except ImportError:
        os.environ.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 101))
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        return
    claim_domain_id()


def ros_latency_ms(frames: int, rate_hz: float = 10.0) -> tuple[float, int] | None:
    """Median image-published -> centroid-received latency through a vision_node process.

    The benchmark publishes rendered 1024 x 768 mono8 frames (sensor-data QoS, as a
    camera driver does) to vision_node started as its own process, the way ros2 run
    starts it, and times each frame until its Centroid comes back. Returns (median ms,
    frames answered), or None when the ROS workspace is not available.
    """
    try:
        import rclpy
        from ament_index_python.packages import get_package_prefix
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rclpy.qos import qos_profile_sensor_data
        from sensor_msgs.msg import Image
        from xyt_interfaces.msg import Centroid
        from xyt_vision.image_convert import array_to_image_fields
    except ImportError as exc:
        print(f"latency: ROS workspace not available ({exc}); source scripts/env.sh")
        return None
    _private_ros_domain()
    exe = Path(get_package_prefix("xyt_vision")) / "lib" / "xyt_vision" / "vision_node"
    log = open(os.devnull, "wb")  # noqa: SIM115 - closed below
    proc = subprocess.Popen([sys.executable, str(exe)], stdout=log, stderr=subprocess.STDOUT)
    ctx = Context()
    rclpy.init(context=ctx)
    node = Node("vision_latency_benchmark", context=ctx)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    sent: dict[int, float] = {}
    latencies: list[float] = []

    def on_centroid(msg: Centroid) -> None:
        key = msg.header.stamp.nanosec
        if key in sent:
            latencies.append(1e3 * (time.perf_counter() - sent.pop(key)))

    try:
        pub = node.create_publisher(Image, "/camera/image_raw", qos_profile_sensor_data)
        node.create_subscription(Centroid, "/xyt/centroid", on_centroid, 50)
        renderer = MicroscopeRenderer(seed=17)
        rng = np.random.default_rng(18)
        msgs = []
        for k in range(frames + 1):
            img = renderer.render(rng.uniform(150, 870), rng.uniform(150, 610))
            msg = Image(**array_to_image_fields(img, "mono8"))
            msg.header.stamp.sec, msg.header.stamp.nanosec = 1, k + 1
            msgs.append(msg)
        # warm-up: until the node answers at all (start-up, discovery)
        deadline = time.monotonic() + 120.0
        while not latencies:
            if time.monotonic() > deadline or proc.poll() is not None:
                raise RuntimeError("vision_node did not answer within 120 s")
            sent[msgs[0].header.stamp.nanosec] = time.perf_counter()
            pub.publish(msgs[0])
            executor.spin_once(timeout_sec=0.3)
        latencies.clear()
        sent.clear()
        period = 1.0 / rate_hz
        t_next = time.monotonic()
        for msg in msgs[1:]:
            sent[msg.header.stamp.nanosec] = time.perf_counter()
            pub.publish(msg)
            t_next += period
            while (left := t_next - time.monotonic()) > 0:
                executor.spin_once(timeout_sec=left)
        t_end = time.monotonic() + 2.0
        while time.monotonic() < t_end and sent and len(latencies) < frames:
            executor.spin_once(timeout_sec=0.1)
    finally:
        executor.shutdown(timeout_sec=2.0)
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)
        log.close()
    if not latencies:
        return None
    return float(np.median(latencies)), len(latencies)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--seed", type=int, default=2024)
    ap.add_argument("--no-ros", action="store_true", help="skip the ROS latency measurement")
    ap.add_argument("--latency-frames", type=int, default=50)
    ap.add_argument("--quick", action="store_true", help="20 frames, 5 through ROS, short rates")
    args = ap.parse_args(argv)
    if args.quick:
        args.frames, args.latency_frames = 20, 5
    cv2.setNumThreads(1)

    p = precision(args.frames, args.seed)
    print(f"frames: {args.frames} rendered 1024x768 mono8, default noise, random poses")
    for name, label in (
        ("edge", "refined (edge fit)"),
        ("moments", "grey moments"),
        ("binary", "binary (paper)"),
    ):
        print(
            f"{label:20s} rms {p[name + '_rms']:.4f} px  bias {p[name + '_bias']:.4f} px"
            f"  max {p[name + '_max']:.4f} px"
        )
    print(f"refined / binary precision gain: {p['binary_rms'] / p['edge_rms']:.1f}x")
    # one core: OpenCV and BLAS single-threaded; rates per CPU second of this process, so
    # that other work on a shared machine does not count (wall-clock rate shown beside)
    fps, fps_wall = throughput(p["images"], 0.5 if args.quick else 2.0)
    print(
        f"find_sphere: {fps:.0f} frames/s on one core ({1e3 / fps:.2f} ms CPU/frame; "
        f"{fps_wall:.0f} frames/s wall clock)"
    )
    rfps, rfps_wall = render_rate(0.3 if args.quick else 1.0)
    print(f"renderer: {rfps:.0f} frames/s on one core ({rfps_wall:.0f} frames/s wall clock)")
    measured = None if args.no_ros else ros_latency_ms(args.latency_frames)
    latency = None
    if measured is None:
        print("latency through ROS: n/a")
    else:
        latency, answered = measured
        print(
            f"latency through ROS (publish -> centroid, vision_node process, 10 Hz): median "
            f"{latency:.1f} ms over {answered} of {args.latency_frames} frames answered "
            "(best-effort images: the others were lost by DDS, see "
            "xyt_vision/config/fastdds_large_images.xml)"
        )
    result = {
        "rms_px": round(p["edge_rms"], 5),
        "bias_px": round(p["edge_bias"], 5),
        "binary_rms_px": round(p["binary_rms"], 5),
        "fps": round(fps, 1),
        "latency_ms": None if latency is None else round(latency, 2),
        "moments_rms_px": round(p["moments_rms"], 5),
        "render_fps": round(rfps, 1),
        "frames": args.frames,
    }
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
