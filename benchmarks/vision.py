"""Vision benchmark: centroid precision against rendered truth, throughput, latency.

Prints human-readable lines, then as its last line one JSON object:
  rms_px         refined centroid vs truth, rms of the 2-D error, default noise
  bias_px        |mean 2-D error| of the refined centroid
  binary_rms_px  the paper's plain binary-blob centroid on the same frames
  fps            1024 x 768 frames through find_sphere per second, one core
  latency_ms     image published -> centroid received through the ROS graph, median
                 (null when the ROS workspace is not available)

Usage: python benchmarks/vision.py [--frames N] [--seed S] [--no-ros]
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "ros2_ws" / "src" / "xyt_vision"))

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


def throughput(images: list[np.ndarray], seconds: float = 2.0) -> float:
    n, t0 = 0, time.perf_counter()
    while True:
        for img in images:
            find_sphere(img)
            n += 1
        dt = time.perf_counter() - t0
        if dt >= seconds:
            return n / dt


def render_rate(seconds: float = 1.0) -> float:
    renderer = MicroscopeRenderer(seed=3)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        renderer.render(400.0 + 0.37 * n % 200, 380.0)
        n += 1
    return n / (time.perf_counter() - t0)


def ros_latency_ms(frames: int) -> float | None:
    """Median publish -> centroid latency through a running vision_node (phase 2)."""
    return None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--seed", type=int, default=2024)
    ap.add_argument("--no-ros", action="store_true", help="skip the ROS latency measurement")
    args = ap.parse_args(argv)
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
    fps = throughput(p["images"])
    print(f"find_sphere: {fps:.0f} frames/s on one core ({1e3 / fps:.2f} ms/frame)")
    rfps = render_rate()
    print(f"renderer: {rfps:.0f} frames/s on one core")
    latency = None if args.no_ros else ros_latency_ms(50)
    print(f"latency through ROS: {'n/a' if latency is None else f'{latency:.1f} ms'}")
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
