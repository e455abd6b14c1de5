"""Replaying a session's raw images through a fresh vision_node reproduces its centroids.

The camera here publishes reliably and vision_node subscribes with ``reliable:=true``
(the bag keeps the offered QoS, so the replay is reliable too): best-effort 786 kB
frames are lost by Fast DDS's default transports often enough on a loaded machine
to starve a test (see xyt_vision/config/fastdds_large_images.xml).
"""

from __future__ import annotations

import math
import threading
import time

import pytest

rclpy = pytest.importorskip("rclpy")

from rclpy.node import Node  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import Image  # noqa: E402
from xyt_bags.bag_reader import BagReader  # noqa: E402
from xyt_bags.bag_typestore import stamp_to_ns  # noqa: E402
from xyt_bags.record_session import SessionRecorder  # noqa: E402
from xyt_bags.replay_session import SessionPlayer  # noqa: E402
from xyt_interfaces.msg import Centroid  # noqa: E402
from xyt_testing.ros import NodeProcess, WaitTimeout, wait_for  # noqa: E402
from xyt_vision.image_convert import array_to_image_fields  # noqa: E402
from xyt_vision.render import MicroscopeRenderer  # noqa: E402

pytestmark = pytest.mark.ros

FRAMES = 6
RELIABLE = {"reliable": True}  # vision_node's image subscription
FIELDS = ("found", "u", "v", "u_binary", "v_binary", "radius", "circularity", "contrast")


def publish_until(pub, msg, seen, timeout: float = 30.0) -> None:
    """Publish a frame, again every 0.5 s, until `seen()` (a camera's frames published
    while discovery is still matching the subscriber are lost)."""
    deadline = time.monotonic() + timeout
    while True:
        pub.publish(msg)
        try:
            wait_for(seen, 0.5)
            return
        except WaitTimeout:
            if time.monotonic() > deadline:
                raise


def test_replayed_images_give_the_recorded_centroids(ros, tmp_path):
    renderer = MicroscopeRenderer(seed=4)
    camera_qos = QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE)
    image_pub = ros.node.create_publisher(Image, "/camera/image_raw", camera_qos)
    live = ros.collect(Centroid, "/xyt/centroid", 100)
    rec_node = Node("recorder", context=ros.context)
    ros.executor.add_node(rec_node)
    path = tmp_path / "session"
    vision = NodeProcess("xyt_vision", "vision_node", params=RELIABLE, log_dir=tmp_path)
    try:
        wait_for(lambda: image_pub.get_subscription_count() >= 1, 60, "vision_node subscribed")
        wait_for(lambda: rec_node.count_publishers("/xyt/centroid") >= 1, 60, "vision_node up")
        recorder = SessionRecorder(rec_node, path, topics=["/xyt/centroid"], images=True)
        recorder.start()
        wait_for(lambda: image_pub.get_subscription_count() >= 2, 20, "recorder subscribed")
        for k in range(FRAMES):  # a sphere moving across the field, one frame at a time
            u, v = 300.0 + 41.3 * k, 250.0 + 17.9 * k
            msg = Image(**array_to_image_fields(renderer.render(u, v), "mono8"))
            msg.header.stamp.sec, msg.header.stamp.nanosec = 100 + k, 500
            msg.header.frame_id = "camera"
            publish_until(
                image_pub, msg, lambda k=k: any(c.header.stamp.sec == 100 + k for c in live)
            )
        wait_for(
            lambda: recorder.report().topics["/xyt/centroid"].written >= len(live),
            30,
            "every centroid recorded",
        )
        report = recorder.stop()
    finally:
        vision.stop()
        ros.executor.remove_node(rec_node)
        rec_node.destroy_node()
    images = report.topics["/camera/image_raw"]
    assert images.written >= FRAMES and images.dropped == 0, report.summary()
    with BagReader(path) as reader:
        recorded = {
            stamp_to_ns(m.message.header.stamp): m.message
            for m in reader.messages(["/xyt/centroid"])
        }
        assert reader.topics["/camera/image_raw"].message_count == images.written
    assert len(recorded) == FRAMES  # (a frame sent twice gives the same centroid twice)
    assert all(c.found for c in recorded.values())

    replayed = ros.collect(Centroid, "/xyt/centroid", 100)
    fresh = NodeProcess(  # a fresh graph
        "xyt_vision", "vision_node", params=RELIABLE, log_dir=tmp_path
    )
    player_node = Node("player", context=ros.context)
    try:
        with SessionPlayer(
            player_node, path, topics=["/camera/image_raw"], rate=2.0, loop=True
        ) as player:
            assert player.wait_for_subscribers(60)
            stop = threading.Event()
            thread = threading.Thread(target=player.play, args=(stop,))
            thread.start()  # looped, so that a frame lost while matching comes again
            try:
                wait_for(
                    lambda: set(recorded) <= {stamp_to_ns(c.header.stamp) for c in replayed},
                    60,
                    "a replayed centroid for every recorded one",
                )
            finally:
                stop.set()
                thread.join(30)
    finally:
        fresh.stop()
        player_node.destroy_node()
    by_stamp = {stamp_to_ns(c.header.stamp): c for c in replayed}
    for stamp, want in recorded.items():
        got = by_stamp[stamp]
        assert got.header.frame_id == "camera"
        for name in FIELDS:
            a, b = getattr(got, name), getattr(want, name)
            assert a == b or (math.isnan(a) and math.isnan(b)), (stamp, name, a, b)
