"""Camera figures: GenICam frame rate and latency, stamp error, reconnect, AOI bench time.

    python benchmarks/camera.py [--quick]

- ``genicam_fps``: frames/s the GenICam backend delivers from the genicam wheel's
  simulated GenTL producer viky.cti at its highest AcquisitionFrameRate (200), full frame
  (800 x 800 Mono8) and an AOI (800 x 100): ``{"full_frame": float, "aoi": float}``.
- ``genicam_latency_ms``: frame handed over by the producer -> its Image published by
  camera_node (in-process, reliable QoS, no subscriber), mean and max:
  ``{"mean": float, "max": float}``.
- ``stamp_error_us``: the simulated camera with its own oscillator (40 ppm drift) and a
  2 ms rms transfer jitter: rms of stamp minus the true exposure mid-point, for device
  stamps mapped by exposure_stamps and for arrival minus latency:
  ``{"device_mapped": float, "arrival": float}``.
- ``reconnect_s``: viky's device handle destroyed under the stream (an unplug) -> first
  frame after the reconnect (CameraStream's back-off starts at 0.5 s): float.
- ``self_bench_s``: predicted bench seconds of the designed self-calibration (at the
  paper protocol's sigma; xyt_core.design with BenchTiming's frame period) when the camera
  runs at the paper's 7.5 frames/s, at the F-125 class CCD's readout limit for the
  1024 x 768 image (37.40 frames/s) and for the 400 x 320 AOI around the fixed image
  point (``aoi_request.aoi_for_target``, 70.8 frames/s; readout.STINGRAY_F125):
  ``{"paper_7_5_hz": float, "full_frame": float, "aoi": float, "aoi_fps": float,
  "full_frame_fps": float}``.

``--quick`` measures for shorter spans and designs on a 2.5 deg candidate grid (1 deg in
full; the same code paths); the last line is the JSON.
"""

from __future__ import annotations

import argparse
import json
import math
import threading
import time

import numpy as np
from xyt_vision.aoi_request import aoi_for_target
from xyt_vision.camera_backend import Aoi
from xyt_vision.camera_stream import CameraStream
from xyt_vision.exposure_stamps import StampMapper
from xyt_vision.genicam_backend import GenICamBackend
from xyt_vision.readout import STINGRAY_F125
from xyt_vision.render import MicroscopeRenderer
from xyt_vision.sim_backend import SimBackend


def genicam_fps(seconds: float) -> dict[str, float]:
    """Frames/s from viky.cti at AcquisitionFrameRate 200, full frame then an AOI."""
    b = GenICamBackend({"device_index": 0, "frame_rate": 200.0})
    b.open()
    b.start()
    out = {}
    try:
        for key, aoi in (("full_frame", Aoi(0, 0, 800, 800)), ("aoi", Aoi(0, 0, 800, 100))):
            b.set_aoi(aoi)
            b.grab(5.0)
            n, t0 = 0, time.monotonic()
            while time.monotonic() - t0 < seconds:
                b.grab(5.0)
                n += 1
            out[key] = n / (time.monotonic() - t0)
        return out
    finally:
        b.close()


def genicam_latency_ms(seconds: float) -> dict[str, float]:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from xyt_common.ros_domain import claim_domain_id
    from xyt_vision.camera_node import CameraNode

    claim_domain_id()
    rclpy.init()
    lat: list[float] = []
    try:
        node = CameraNode(
            parameter_overrides=[
                Parameter("backend", value="genicam"),
                Parameter("device_index", value=1),
                Parameter("frame_rate", value=30.0),
            ]
        )
        publish = node._publish

        def timed(frame, stamp):
            publish(frame, stamp)
            lat.append((node.get_clock().now().nanoseconds - frame.arrival_ns) * 1e-6)

        node.stream.on_frame = timed
        ex = SingleThreadedExecutor()
        ex.add_node(node)
        t0 = time.monotonic()
        while time.monotonic() - t0 < seconds:
            ex.spin_once(timeout_sec=0.1)
        node.destroy_node()
    finally:
        rclpy.try_shutdown()
    return {"mean": float(np.mean(lat)), "max": float(np.max(lat)), "frames": len(lat)}


def stamp_error_us(frames: int) -> dict[str, float]:
    clock = iter(range(0, 10**13, 10**6)).__next__
    b = SimBackend(
        MicroscopeRenderer(width=32, height=24, seed=5),
        settings={"device_clock": True, "exposure_s": 0.01},
        clock=clock,
        seed=5,
    )
    b.open()
    mapper = StampMapper(latency_s=0.012)
    mapped, arrival = [], []
    for k in range(frames):
        f = b.frame_at(10**9 + k * 50_000_000)
        truth = f.extra["true_mid_ns"]
        mapped.append((mapper.stamp(f).stamp_ns - truth) * 1e-3)
        arrival.append((f.arrival_ns - 0.012e9 - 0.005e9 - truth) * 1e-3)
    skip = min(50, frames // 4)  # the fit's first frames
    rms = lambda xs: float(math.sqrt(np.mean(np.square(xs[skip:]))))  # noqa: E731
    return {"device_mapped": rms(mapped), "arrival": rms(arrival)}


def reconnect_s() -> float:
    b = GenICamBackend({"device_index": 2, "frame_rate": 50.0})
    got = threading.Event()
    stream = CameraStream(b, lambda f, s: got.set())
    stream.start()
    try:
        if not got.wait(30):
            raise RuntimeError("no frame from viky")
        stream.connected.wait(5)
        b.unplug()
        t0 = time.monotonic()
        while stream.last_gap_s is None:
            if time.monotonic() - t0 > 60:
                raise RuntimeError(f"no reconnect: {stream.state}")
            time.sleep(0.01)
        return float(stream.last_gap_s)
    finally:
        stream.stop()


def self_bench_s(step_deg: float = 1.0) -> dict[str, float]:
    from xyt_core.design.bench_time import BenchTiming
    from xyt_core.design.optimal import design_self_calibration, paper_self_calibration_design
    from xyt_core.model.kinematics import JointLimits
    from xyt_core.model.paper import PAPER_CAMERA, PAPER_SELF_CALIBRATION

    limits = JointLimits(-7.5e-3, 7.5e-3, -7.5e-3, 7.5e-3, -2 * math.pi, 2 * math.pi)
    full_fps = STINGRAY_F125.max_frame_rate(768)
    from xyt_core.model.paper import IMAGE_CENTRE_PX

    aoi = aoi_for_target(*IMAGE_CENTRE_PX, (1024, 768))
    print(f"self-calibration AOI around {IMAGE_CENTRE_PX}: {aoi}")
    aoi_fps = STINGRAY_F125.max_frame_rate(aoi.height)
    out: dict[str, float] = {"full_frame_fps": full_fps, "aoi_fps": aoi_fps}
    preset = paper_self_calibration_design(PAPER_SELF_CALIBRATION, PAPER_CAMERA)
    for key, fps in (("paper_7_5_hz", 7.5), ("full_frame", full_fps), ("aoi", aoi_fps)):
        timing = BenchTiming(frame_period_s=1.0 / fps)
        design = design_self_calibration(
            PAPER_SELF_CALIBRATION,
            PAPER_CAMERA,
            target_sigma=preset.sigma,
            limits=limits,
            timing=timing,
            step=math.radians(step_deg),
        )
        out[key] = float(design.bench_s)
        print(
            f"self-calibration at {fps:6.2f} frames/s: {len(design.x)} poses, "
            f"{design.bench_s:.2f} bench s"
        )
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="short spans, same code paths")
    args = parser.parse_args()
    span = 0.5 if args.quick else 5.0
    out: dict = {}
    out["genicam_fps"] = genicam_fps(span)
    print(f"viky.cti frames/s: {out['genicam_fps']}")
    out["genicam_latency_ms"] = genicam_latency_ms(1.0 if args.quick else 10.0)
    print(f"frame ready -> published [ms]: {out['genicam_latency_ms']}")
    out["stamp_error_us"] = stamp_error_us(200 if args.quick else 2000)
    print(f"stamp minus true exposure mid-point, rms [us]: {out['stamp_error_us']}")
    out["reconnect_s"] = reconnect_s()
    print(f"unplug -> first frame again [s]: {out['reconnect_s']:.3f}")
    out["self_bench_s"] = self_bench_s(2.5 if args.quick else 1.0)  # candidate grid [deg]
    print(json.dumps(out))


if __name__ == "__main__":
    main()
