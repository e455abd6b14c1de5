"""Record a session through DDS, replay it into a fresh graph, re-identify offline.

The session is a synthetic self-calibration (science core `synthetic.py`)
published through real DDS the way the calibration node publishes a sequence:
one Measurement per pose, then the identified calibration, latched. Recording,
replay and the second recording are the `record_session` / `replay_session`
executables, each its own process.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from rclpy.duration import Duration  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile  # noqa: E402
from xyt_bags.bag_dataset import (  # noqa: E402
    calibration_from_bag,
    measurements_from_bag,
    read_session,
    reidentify_from_bag,
)
from xyt_core.identification.solver import identify_self_calibration  # noqa: E402
from xyt_core.protocol.synthetic import self_calibration_dataset  # noqa: E402
from xyt_interfaces.msg import Calibration, Measurement  # noqa: E402
from xyt_testing.ros import NodeProcess, wait_for  # noqa: E402

pytestmark = pytest.mark.ros

SEED = 20240611
LATCHED = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
RELIABLE = QoSProfile(depth=200)
TOPICS = ["/xyt_calibration/measurements", "/xyt_calibration/calibration"]


def measurement_messages(syn) -> list[Measurement]:
    out = []
    for n in range(len(syn)):
        m = Measurement()
        m.header.stamp.sec, m.header.stamp.nanosec = 1_700_000_000 + 2 * n, 250_000_000
        m.sequence, m.index, m.pose, m.cycle = "self", n, n, 0
        m.x, m.y, m.theta = float(syn.x[n]), float(syn.y[n]), float(syn.theta[n])
        m.has_centroid = True
        m.u, m.v, m.servo_error = float(syn.u[n]), float(syn.v[n]), float(syn.servo_error[n])
        out.append(m)
    return out


def calibration_message(result, scale: float) -> Calibration:
    c = Calibration()
    c.header.stamp.sec = 1_700_000_200
    c.method = "self"
    c.gamma, c.length, c.tau = (float(v) for v in result.values)
    c.scale, c.zeta, c.u0, c.v0 = scale, math.nan, math.nan, math.nan
    c.parameter_names = list(result.names)
    c.std_dev = [float(s) for s in result.std_dev]
    c.covariance = [float(v) for v in np.asarray(result.covariance).ravel()]
    c.residual_rms_m, c.residual_rms_px = float(result.residual_rms_m), math.nan
    c.measurement_count = result.n_measurements
    c.identifiability = result.identifiability
    return c


def recorder(path, tmp_path, *extra: str) -> NodeProcess:
    return NodeProcess(
        "xyt_bags",
        "record_session",
        ["-o", str(path), *extra],
        log_dir=tmp_path,
    )


def test_record_replay_reidentify_gives_the_live_result(ros, tmp_path):
    syn = self_calibration_dataset(seed=11)
    live = identify_self_calibration(syn.x, syn.y, syn.theta, seed=SEED)

    # -- the live session, recorded ---------------------------------------------------
    bag_a = tmp_path / "live"
    rec_a = recorder(bag_a, tmp_path, "--custom-data", f"self.seed={SEED}")
    m_pub = ros.node.create_publisher(Measurement, TOPICS[0], RELIABLE)
    c_pub = ros.node.create_publisher(Calibration, TOPICS[1], LATCHED)
    try:
        wait_for(lambda: m_pub.get_subscription_count() and c_pub.get_subscription_count(), 60)
        for m in measurement_messages(syn):
            m_pub.publish(m)
        c_pub.publish(calibration_message(live, float(syn.camera.scale)))
        assert m_pub.wait_for_all_acked(Duration(seconds=20))
        assert c_pub.wait_for_all_acked(Duration(seconds=20))
    finally:
        assert rec_a.stop() == 0, rec_a.output()
        ros.node.destroy_publisher(m_pub)  # the live graph is gone: nothing but the
        ros.node.destroy_publisher(c_pub)  # replay publishes from here on
    assert "72/72 written" in rec_a.output(), rec_a.output()

    # -- replayed into a fresh graph, recorded again ----------------------------------
    bag_b = tmp_path / "replayed"
    rec_b = recorder(bag_b, tmp_path, "--topics", *TOPICS)
    try:
        wait_for(lambda: "recording" in rec_b.output(), 60, "second recorder up")
        play = NodeProcess(
            "xyt_bags",
            "replay_session",
            [str(bag_a), "--rate", "50", "--clock", "--wait-for-subscribers", "60"],
            log_dir=tmp_path,
        )
        try:
            assert play.wait(120) == 0, play.output()
        finally:
            play.stop()
    finally:
        assert rec_b.stop() == 0, rec_b.output()
    assert "published 73 messages" in play.output(), play.output()

    # -- offline ---------------------------------------------------------------------
    recorded = calibration_from_bag(bag_a)
    seed = read_session(bag_a).seed("self")
    assert seed == SEED and recorded.extra["seed"] == SEED
    a = measurements_from_bag(bag_a)
    b = measurements_from_bag(bag_b)
    for name in ("x", "y", "theta", "u", "v", "servo_error", "stamp", "index"):
        np.testing.assert_array_equal(getattr(b, name), getattr(a, name), err_msg=name)
    np.testing.assert_array_equal(a.x, syn.x)
    again_a = reidentify_from_bag(bag_a)  # seed and method from the bag
    again_b = reidentify_from_bag(bag_b, seed=seed)
    replayed_live = calibration_from_bag(bag_b)
    want = (recorded.gamma, recorded.length, recorded.tau)
    assert want == tuple(float(v) for v in live.values)
    assert tuple(float(v) for v in again_a.values) == want  # bit for bit
    assert tuple(float(v) for v in again_b.values) == want
    assert (replayed_live.gamma, replayed_live.length, replayed_live.tau) == want
    np.testing.assert_array_equal(again_b.std_dev, live.std_dev)
