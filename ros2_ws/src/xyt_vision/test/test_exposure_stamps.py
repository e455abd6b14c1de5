"""Exposure stamps against the simulated camera's known exposure mid-points. No ROS."""

from __future__ import annotations

import math

import numpy as np
from xyt_vision.camera_backend import Aoi, CameraFrame
from xyt_vision.exposure_stamps import StampMapper
from xyt_vision.render import MicroscopeRenderer
from xyt_vision.sim_backend import SimBackend

PERIOD_NS = 50_000_000


def _frames(n, seed=3, exposure=0.01):
    clock = iter(range(0, 10**12, 10**6)).__next__
    b = SimBackend(
        MicroscopeRenderer(width=32, height=24, seed=seed),
        settings={"device_clock": True, "exposure_s": exposure, "transfer_jitter_s": 0.002},
        clock=clock,
        seed=seed,
    )
    b.open()
    return [b.frame_at(1_000_000_000 + k * PERIOD_NS) for k in range(n)]


def test_device_stamps_mapped_beat_arrival_minus_latency():
    frames = _frames(200)
    latency = 0.012  # the transfer latency the simulated camera has (mean, beyond jitter)
    mapped = StampMapper(latency_s=latency)
    errors, sigmas = [], []
    for f in frames:
        s = mapped.stamp(f)
        assert s.source == "device"
        errors.append((s.stamp_ns - f.extra["true_mid_ns"]) * 1e-3)
        sigmas.append(s.sigma_us)
    arrival = [(f.arrival_ns - latency * 1e9 - 5e6 - f.extra["true_mid_ns"]) * 1e-3 for f in frames]
    late, late_sigma = np.array(errors[50:]), np.array(sigmas[50:])
    # arrivals scatter by the 2 ms jitter; the line fitted through 50..200 of them is
    # several times closer, and each stamp within 4.4 of its own sigma (Bonferroni, 150)
    assert np.std(arrival) > 1500
    assert np.sqrt(np.mean(late**2)) < 0.5 * np.std(arrival)
    assert np.all(np.abs(late) < 4.4 * late_sigma), np.max(np.abs(late) / late_sigma)
    assert np.all((late_sigma > 0) & (late_sigma < 1000))


def test_without_device_stamps_arrival_minus_latency_and_unknown_sigma():
    f = CameraFrame(np.zeros((2, 2), np.uint8), "mono8", 8, Aoi(0, 0, 2, 2), arrival_ns=10**9)
    s = StampMapper(latency_s=0.02).stamp(f)
    assert (s.stamp_ns, s.source) == (10**9 - 20_000_000, "arrival") and math.isnan(s.sigma_us)


def test_a_device_clock_that_restarts_restarts_the_fit():
    mapper = StampMapper()
    frames = _frames(10)
    for f in frames:
        mapper.stamp(f)
    early = frames[0]
    restarted = CameraFrame(
        early.image,
        "mono8",
        8,
        early.aoi,
        arrival_ns=frames[-1].arrival_ns + PERIOD_NS,
        device_ns=5,
    )
    s = mapper.stamp(restarted)
    assert s.stamp_ns == restarted.arrival_ns - 5 + 5 and math.isnan(s.sigma_us)
