"""image_publisher: replay a folder of images or a video file on ``/camera/image_raw``.

``image_publisher PATH [--rate HZ] [--loop] [--frame-id ID]`` (or the ROS parameters
``path``, ``rate``, ``loop``, ``frame_id``; ``wait_for_subscriber`` holds the first
frame until a subscriber has matched, and each next one until the reliable subscribers
have acknowledged the last, for at most ``ACK_WAIT`` s, so that they get every frame).
The camera node's recorded-images backend (``recorded_backend``), paced by this node's
timer. Frames are published at ``rate`` per second of the node's clock (simulated time under
``use_sim_time``), stamped with that clock, as mono8, mono16 or bgr8 as read, each
followed by a ``/camera/camera_info`` with its header (``frame_info``). Without
``loop`` the node exits (code 0) after the last frame; an unusable source ends it with
code 2 and the reason.
"""

from __future__ import annotations

import argparse
import sys
import time

import rclpy
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, Image
from xyt_common.guard import guard_subscription

from xyt_vision.camera_backend import CameraError, DeviceNotFound
from xyt_vision.camera_node import frame_messages
from xyt_vision.frame_info import CAMERA_INFO_QOS, CAMERA_INFO_TOPIC
from xyt_vision.recorded_backend import EndOfRecording, RecordedBackend

NODE_NAME = "image_publisher"
IMAGE_TOPIC = "/camera/image_raw"
IMAGE_QOS = QoSProfile(depth=2, reliability=ReliabilityPolicy.RELIABLE)
"""Images go out reliably: compatible with best-effort (sensor-data) and reliable readers."""
ACK_WAIT = 5.0  # [s, wall] longest hold of a frame for the acknowledgement of the last


class ImagePublisher(Node):
    """Publishes the frames of an image source at a fixed rate."""

    def __init__(self, **kwargs: object) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self.declare_parameter(
            "path", "", ParameterDescriptor(description="folder of images or video file")
        )
        self.declare_parameter(
            "rate",
            7.5,
            ParameterDescriptor(
                description="[Hz, node clock] frames per second",
                floating_point_range=[FloatingPointRange(from_value=0.001, to_value=1000.0)],
            ),
        )
        self.declare_parameter("loop", False, ParameterDescriptor(description="start again"))
        self.declare_parameter("frame_id", "camera", ParameterDescriptor(description="frame_id"))
        self.declare_parameter(
            "wait_for_subscriber",
            False,
            ParameterDescriptor(
                description="hold the first frame until someone subscribes, and each next "
                "until the last is acknowledged (at most 5 s): every frame reaches them"
            ),
        )
        path = str(self.get_parameter("path").value)
        if not path:
            raise DeviceNotFound("no image source: give PATH or -p path:=<folder or video>")
        self.rate = float(self.get_parameter("rate").value)
        self.frame_id = str(self.get_parameter("frame_id").value)
        # the recorded-images camera backend, paced here by the node's timer (simulated
        # time under use_sim_time) instead of its own wall-clock grab
        self.backend = RecordedBackend(
            {"path": path, "loop": bool(self.get_parameter("loop").value), "frame_rate": self.rate},
            clock=lambda: self.get_clock().now().nanoseconds,
        )
        self.backend.open()
        self.backend.start()
        self.published = 0
        self._hold = bool(self.get_parameter("wait_for_subscriber").value)
        self._paced = self._hold  # each frame waits for the acknowledgement of the last
        self._unacked_since: float | None = None
        self.finished = False
        self.error: str | None = None
        self.pub = self.create_publisher(Image, IMAGE_TOPIC, IMAGE_QOS)
        self.info_pub = self.create_publisher(CameraInfo, CAMERA_INFO_TOPIC, CAMERA_INFO_QOS)
        self.create_timer(1.0 / self.rate, guard_subscription(self, "frame timer", self._on_timer))
        self.get_logger().info(f"publishing {path} on {IMAGE_TOPIC} at {self.rate:g} Hz")

    def _on_timer(self) -> None:
        if self.finished:
            return
        if self._hold and self.pub.get_subscription_count() == 0:
            return
        self._hold = False
        if self._paced and self.published and not self._last_acked():
            return
        try:
            frame = self.backend.next_frame()
        except EndOfRecording:
            self.finished = True
            self.get_logger().info(f"end of source after {self.published} frame(s)")
            return
        except CameraError as exc:
            self.finished = True
            self.error = str(exc)
            self.get_logger().error(self.error)
            return
        msg, info = frame_messages(frame, frame.arrival_ns, self.frame_id)
        self.pub.publish(msg)
        self.info_pub.publish(info)
        self.published += 1

    def _last_acked(self) -> bool:
        """The reliable subscribers have the last frame (or ACK_WAIT s went by)."""
        if self.pub.wait_for_all_acked(Duration(seconds=0)):
            self._unacked_since = None
            return True
        now = time.monotonic()
        if self._unacked_since is None:
            self._unacked_since = now
        if now - self._unacked_since < ACK_WAIT:
            return False
        self.get_logger().warning(
            f"frame {self.published} not acknowledged within {ACK_WAIT:g} s: going on"
        )
        self._unacked_since = None
        return True


def main(argv: list[str] | None = None) -> int:
    """Publish a folder or video (see the module docstring)."""
    argv = sys.argv if argv is None else argv
    parser = argparse.ArgumentParser(
        prog=NODE_NAME,
        description=f"Publish a folder of images (png, tif, jpg, bmp; name order) or a video "
        f"file on {IMAGE_TOPIC}. ROS parameters: path, rate, loop, frame_id, "
        "wait_for_subscriber.",
    )
    parser.add_argument("path", nargs="?", help="folder of images or video file")
    parser.add_argument("--rate", type=float, help="frames per second [Hz] (default 7.5)")
    parser.add_argument("--loop", action="store_true", help="start again at the end")
    parser.add_argument("--frame-id", help="frame_id of the images (default camera)")
    args = parser.parse_args(rclpy.utilities.remove_ros_args(argv)[1:])
    if args.rate is not None and not args.rate > 0:
        parser.error(f"--rate must be > 0, got {args.rate}")
    overrides = []
    if args.path is not None:
        overrides.append(Parameter("path", value=args.path))
    if args.rate is not None:
        overrides.append(Parameter("rate", value=float(args.rate)))
    if args.loop:
        overrides.append(Parameter("loop", value=True))
    if args.frame_id is not None:
        overrides.append(Parameter("frame_id", value=args.frame_id))
    rclpy.init(args=argv)
    try:
        node = ImagePublisher(parameter_overrides=overrides)
    except Exception as exc:  # noqa: BLE001 - bad source / parameters end start-up with the reason
        print(f"{NODE_NAME}: {exc}", file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        while rclpy.ok() and not node.finished:
            executor.spin_once(timeout_sec=0.5)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node.finished and node.published and rclpy.ok():
            # let reliable subscribers have the last frame before leaving
            node.pub.wait_for_all_acked(Duration(seconds=2.0))
        node.destroy_node()
        rclpy.try_shutdown()
    if node.error:
        print(f"{NODE_NAME}: {node.error}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
