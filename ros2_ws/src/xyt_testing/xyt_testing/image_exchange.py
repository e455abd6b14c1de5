"""Images to a vision node and their centroids back, matched by stamp (tests, benchmarks).

`Exchange(ros)` publishes `sensor_msgs/Image` frames on a `RosHarness` node and collects
the `xyt_interfaces/Centroid` answers; `ask(msg)` re-publishes a frame every 0.3 s until the
centroid with its stamp came back. Reliable by default: frames of 786 kB and more are
lost between processes on a loaded machine when best effort (docs/development.md).
"""

from __future__ import annotations

import threading

from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import Image
from xyt_interfaces.msg import Centroid

from xyt_testing.wait import wait_for


class Exchange:
    """Publishes images and matches the centroids that come back by stamp."""

    def __init__(
        self,
        ros,
        image_topic="/camera/image_raw",
        centroid_topic="/xyt/centroid",
        reliable=True,
    ):
        self.ros = ros
        qos = (
            QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE)
            if reliable
            else qos_profile_sensor_data
        )
        self.pub = ros.node.create_publisher(Image, image_topic, qos)
        self.lock = threading.Lock()
        self.centroids: list[Centroid] = []
        self.event = threading.Event()
        ros.node.create_subscription(Centroid, centroid_topic, self._on_centroid, 50)
        self._stamp = 0

    def _on_centroid(self, msg):
        with self.lock:
            self.centroids.append(msg)
        self.event.set()

    def next_stamp(self):
        self._stamp += 1
        return self._stamp

    def image(self, fields, frame_id="camera"):
        msg = Image(**fields)
        msg.header.stamp.sec = 1000
        msg.header.stamp.nanosec = self.next_stamp()
        msg.header.frame_id = frame_id
        return msg

    def find(self, nanosec):
        with self.lock:
            return next((c for c in self.centroids if c.header.stamp.nanosec == nanosec), None)

    def ask(self, msg, timeout=60.0):
        """Publish msg (again every 0.3 s) until its centroid arrives; return it."""
        wait_for(lambda: self.pub.get_subscription_count() > 0, what="vision_node's subscription")
        stamp = msg.header.stamp.nanosec

        def answered():
            self.event.clear()
            got = self.find(stamp)
            if got is None:
                self.pub.publish(msg)
                self.event.wait(0.3)
                got = self.find(stamp)
            return got

        return wait_for(answered, timeout, f"the centroid of frame {stamp}")
