"""The cameras' per-frame ``/camera/camera_info``: "this frame was taken", without the image.

The camera nodes publish, after each image, a sensor_msgs/CameraInfo with the image's
header, width and height, its area of interest in ``roi`` and its binning (no
intrinsics: the calibration is xyt's own). vision_node adds ``roi``'s offset to the
centroid, so centroids stay in sensor pixels whatever AOI the camera reads. A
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


def frame_info(
    image: Image,
    roi: tuple[int, int, int, int] | None = None,
    binning: tuple[int, int] = (1, 1),
) -> CameraInfo:
    """The CameraInfo of an image: its header, width and height, and, for a frame read from
    an area of interest, ``roi`` (x_offset, y_offset, width, height on the sensor [px], as
    ROS camera drivers fill it: the image's pixel (0, 0) is the sensor's (x_offset,
    y_offset)) and the binning (0 or 1 = none)."""
    info = CameraInfo(header=image.header, width=int(image.width), height=int(image.height))
    info.binning_x, info.binning_y = (int(b) for b in binning)
    if roi is not None:
        info.roi.x_offset, info.roi.y_offset, info.roi.width, info.roi.height = (
            int(q) for q in roi
        )
    return info
