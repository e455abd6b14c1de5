"""Ask a camera node for an area of interest through its parameters (the AOI bench lever).

A CCD reads an AOI of fewer rows faster (``readout``), and the self-calibration keeps
the sphere at one image point, so around that point an AOI a little larger than the
sphere is all the sequence needs. `aoi_for_target` is that AOI; `request_aoi` sets it on a
camera node (camera_node, sim_camera: the parameters ``aoi_x``, ``aoi_y``,
``aoi_width``, ``aoi_height``, all at once) and returns the refusal's reason, if any;
`full_frame` is the AOI that gives the sensor back (zeros).
"""

from __future__ import annotations

import time

from rcl_interfaces.srv import SetParametersAtomically
from rclpy.node import Node
from rclpy.parameter import Parameter

from xyt_vision.camera_backend import Aoi, aoi_around

#: [px] half sizes of the self-calibration's AOI: the paper's sphere (107 px radius at
#: 0.9379 um/px) plus a margin for the servo's first move of each pose
SELF_AOI_HALF_PX = (200, 160)
FULL_FRAME = Aoi(0, 0, 0, 0)


def aoi_for_target(
    u: float, v: float, sensor: tuple[int, int], half: tuple[int, int] = SELF_AOI_HALF_PX
) -> Aoi:
    """The AOI (4 px aligned, on the sensor) around the image point (u, v) [px]."""
    return aoi_around(u, v, half[0], half[1], sensor)


def request_aoi(node: Node, camera: str, aoi: Aoi, timeout_s: float = 10.0) -> str | None:
    """Set `aoi` on camera node `camera` (e.g. "/sim_camera") in one atomic request; None
    when it took it, else the reason (refused by name and value, or no answer within
    timeout_s). `node` must be spinning on another thread."""
    service = f"{camera.rstrip('/')}/set_parameters_atomically"
    client = node.create_client(SetParametersAtomically, service)
    try:
        if not client.wait_for_service(timeout_sec=timeout_s):
            return f"camera node {camera} has no set_parameters service (not running?)"
        values = {"aoi_x": aoi.x, "aoi_y": aoi.y, "aoi_width": aoi.width, "aoi_height": aoi.height}
        request = SetParametersAtomically.Request(
            parameters=[Parameter(k, value=int(v)).to_parameter_msg() for k, v in values.items()]
        )
        future = client.call_async(request)
        deadline = time.monotonic() + timeout_s
        while not future.done() and time.monotonic() < deadline:
            time.sleep(0.01)
        if not future.done() or future.result() is None:
            return f"camera node {camera} did not answer within {timeout_s:g} s"
        result = future.result().result
        return None if result.successful else result.reason
    finally:
        node.destroy_client(client)


def sensor_size(node: Node, timeout_s: float = 10.0) -> tuple[int, int] | None:
    """The camera's full image size [px] from a /camera/camera_info whose roi is the whole
    image (zero offsets), or None when none came within timeout_s. `node` must spin."""
    from sensor_msgs.msg import CameraInfo

    from xyt_vision.frame_info import CAMERA_INFO_QOS, CAMERA_INFO_TOPIC

    seen: list[tuple[int, int]] = []

    def on_info(msg: CameraInfo) -> None:
        if msg.roi.x_offset == 0 and msg.roi.y_offset == 0 and msg.width and msg.height:
            seen.append((int(msg.width), int(msg.height)))

    sub = node.create_subscription(CameraInfo, CAMERA_INFO_TOPIC, on_info, CAMERA_INFO_QOS)
    try:
        deadline = time.monotonic() + timeout_s
        while not seen and time.monotonic() < deadline:
            time.sleep(0.01)
        return seen[-1] if seen else None
    finally:
        node.destroy_subscription(sub)


def request_aoi_around(
    node: Node,
    camera: str,
    u: float,
    v: float,
    half: tuple[int, int] = SELF_AOI_HALF_PX,
    timeout_s: float = 10.0,
) -> tuple[Aoi | None, str | None]:
    """Give camera node `camera` the full frame, read its size, then ask for the AOI around
    (u, v) [px]: (the AOI, None) or (None, the reason). `node` must spin on another thread."""
    reason = request_aoi(node, camera, FULL_FRAME, timeout_s)
    if reason:
        return None, reason
    size = sensor_size(node, timeout_s)
    if size is None:
        return None, f"no full-frame /camera/camera_info within {timeout_s:g} s"
    aoi = aoi_for_target(u, v, size, half)
    reason = request_aoi(node, camera, aoi, timeout_s)
    return (None, reason) if reason else (aoi, None)
