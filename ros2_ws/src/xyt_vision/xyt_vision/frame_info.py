"""The cameras' per-frame ``/camera/camera_info``: "this frame was taken", without the image.

sim_camera and image_publisher publish, after each image, a sensor_msgs/CameraInfo with
the image's header, width and height (no intrinsics: the calibration is xyt's own). A
client that only needs to know that a frame stamped after some instant exists (the
calibration node's pipelined rig, which moves on once the frame is taken) subscribes to
it instead of to the images.
A real camera driver (e.g. camera_ros, usb_cam) publishes the same topic with each image.
"""

from __future__ import annotations

from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, Image

CAMERA_INFO_TOPIC = "/camera/camera_info"
CAMERA_INFO_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
"""Small and reliable: compatible with best-effort and reliable readers."""


def frame_info(image: Image) -> CameraInfo:
    """The CameraInfo of an image: its header, width and height."""
    return CameraInfo(header=image.header, width=int(image.width), height=int(image.height))
