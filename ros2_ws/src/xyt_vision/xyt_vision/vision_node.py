"""vision_node: the microsphere's centroid for every camera frame it processes.

Subscribes to ``/camera/image_raw`` (sensor_msgs/Image: mono8, mono16, bgr8, rgb8;
sensor-data QoS) and publishes ``/xyt/centroid`` (xyt_interfaces/Centroid) with the
image's header. A frame that cannot be used (unsupported encoding, inconsistent size,
no sphere, ...) gives ``found=false`` and the reason; values not measured are NaN.

With the default sensor-data QoS (best effort) large images need a suitable DDS
transport set-up (see config/fastdds_large_images.xml) or ``reliable:=true``.

A camera that reads an area of interest says so in each frame's ``/camera/camera_info``
(``roi``, same header): the centroid is then moved by the roi's offset, so that it is
in the sensor's pixels whatever AOI was read (the ``roi`` parameter below is in the
image's own pixels). A frame that may be an AOI (smaller than the largest seen, or while
the camera reads an offset AOI) waits up to ``AOI_WAIT_S`` for its camera_info; full
frames never wait; without a camera_info the offset is 0.

Frames wait in a bounded queue (``queue_size``) for a worker thread; when the worker
falls behind, the oldest waiting frame is dropped. Drops, rates and processing time
are reported on ``/diagnostics`` once per second of the node's clock (simulated time
under ``use_sim_time``).
"""

from __future__ import annotations

import math
import sys
import threading
import time
from dataclasses import dataclass

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo, Image
from xyt_common.guard import describe, guard_subscription
from xyt_common.node_runner import parameter_help, run_node
from xyt_core.records.errors import ParameterError
from xyt_core.records.text import bounded
from xyt_interfaces.msg import Centroid

from xyt_vision.centroid import (
    DEFAULT_MAX_RADIUS_PX,
    DEFAULT_MIN_RADIUS_PX,
    SphereDetection,
    find_sphere,
)
from xyt_vision.frame_queue import DropOldestQueue
from xyt_vision.image_convert import ImageFormatError, image_to_array

NODE_NAME = "vision_node"
CAMERA_INFO_TOPIC = "/camera/camera_info"
AOI_WAIT_S = 0.5  # [s, wall] longest wait for a frame's camera_info (its AOI offset)
IMAGE_TOPIC = "/camera/image_raw"
CENTROID_TOPIC = "/xyt/centroid"

# name -> (default, description, range); all runtime-settable and validated together
PARAMETERS: dict[str, tuple[object, str]] = {
    "threshold_method": ("otsu", "'otsu' or 'fixed' (then 'threshold' is used)"),
    "threshold": (0.5, "[fraction of full scale] fixed binarisation level, in (0, 1)"),
    "roi": ([0, 0, 0, 0], "[px] x_offset, y_offset, width, height; all 0 = whole image"),
    "min_radius_px": (DEFAULT_MIN_RADIUS_PX, "[px] smallest accepted sphere radius"),
    "max_radius_px": (DEFAULT_MAX_RADIUS_PX, "[px] largest accepted sphere radius"),
    "min_circularity": (0.8, "[1] smallest accepted 4 pi A / P^2 of the outline"),
    "min_contrast": (0.05, "[fraction of full scale] smallest accepted contrast"),
    "refine": ("edge", "sub-pixel refinement: 'edge', 'moments' or 'none' (binary centroid)"),
    "bit_depth": (0, "significant bits of mono16 data (e.g. 12); 0 = 8 or 16 from encoding"),
    "queue_size": (2, "frames waiting for processing; beyond it the oldest is dropped"),
    "fault_processing_delay": (0.0, "[s] fault injection: extra time spent per frame"),
    "reliable": (False, "subscribe with reliable QoS (default: sensor-data, best effort)"),
}
READ_ONLY = {"reliable"}
_RANGES = {
    "threshold": FloatingPointRange(from_value=0.0, to_value=1.0),
    "min_radius_px": FloatingPointRange(from_value=1.0, to_value=5000.0),
    "max_radius_px": FloatingPointRange(from_value=1.0, to_value=5000.0),
    "min_circularity": FloatingPointRange(from_value=0.0, to_value=1.0),
    "min_contrast": FloatingPointRange(from_value=0.0, to_value=1.0),
    "fault_processing_delay": FloatingPointRange(from_value=0.0, to_value=10.0),
    "bit_depth": IntegerRange(from_value=0, to_value=16),
    "queue_size": IntegerRange(from_value=1, to_value=1000),
}


@dataclass(frozen=True)
class VisionSettings:
    """Validated parameters."""

    threshold: str | float
    roi: tuple[int, int, int, int] | None
    min_radius_px: float
    max_radius_px: float
    min_circularity: float
    min_contrast: float
    refine: str
    bit_depth: int
    queue_size: int
    fault_processing_delay: float


def validate(p: dict[str, object]) -> VisionSettings:
    """VisionSettings from raw parameter values; ParameterError naming the first bad one."""
    method = p["threshold_method"]
    if method not in ("otsu", "fixed"):
        raise ParameterError(f"threshold_method must be 'otsu' or 'fixed', got {method!r}")
    thr = _number("threshold", p["threshold"])
    if not 0.0 < thr < 1.0:
        raise ParameterError(f"threshold must be in (0, 1) (fraction of full scale), got {thr}")
    roi_raw = list(p["roi"] or [])
    if len(roi_raw) != 4 or not all(isinstance(q, int) and q >= 0 for q in roi_raw):
        raise ParameterError(
            "roi must be 4 non-negative integers [x_offset, y_offset, width, height], "
            f"got {roi_raw}"
        )
    roi = None if roi_raw == [0, 0, 0, 0] else tuple(roi_raw)
    if roi is not None and (roi[2] == 0 or roi[3] == 0):
        raise ParameterError(f"roi width and height must be > 0 (or all four 0), got {roi_raw}")
    rmin = _number("min_radius_px", p["min_radius_px"])
    rmax = _number("max_radius_px", p["max_radius_px"])
    if not 0.0 < rmin:
        raise ParameterError(f"min_radius_px must be > 0, got {rmin}")
    if not rmin <= rmax:
        raise ParameterError(f"max_radius_px ({rmax}) must be >= min_radius_px ({rmin})")
    circ = _number("min_circularity", p["min_circularity"])
    if not 0.0 <= circ <= 1.0:
        raise ParameterError(f"min_circularity must be in [0, 1], got {circ}")
    contrast = _number("min_contrast", p["min_contrast"])
    if not 0.0 <= contrast < 1.0:
        raise ParameterError(f"min_contrast must be in [0, 1), got {contrast}")
    refine = p["refine"]
    if refine not in ("edge", "moments", "none"):
        raise ParameterError(f"refine must be 'edge', 'moments' or 'none', got {refine!r}")
    bits = p["bit_depth"]
    if not isinstance(bits, int) or not 0 <= bits <= 16:
        raise ParameterError(f"bit_depth must be an integer in 0..16, got {bits!r}")
    queue = p["queue_size"]
    if not isinstance(queue, int) or queue < 1:
        raise ParameterError(f"queue_size must be an integer >= 1, got {queue!r}")
    if not isinstance(p["reliable"], bool):
        raise ParameterError(f"reliable must be true or false, got {p['reliable']!r}")
    delay = _number("fault_processing_delay", p["fault_processing_delay"])
    if delay < 0.0:
        raise ParameterError(f"fault_processing_delay must be >= 0, got {delay}")
    return VisionSettings(
        "otsu" if method == "otsu" else thr,
        roi,
        rmin,
        rmax,
        circ,
        contrast,
        str(refine),
        bits,
        queue,
        delay,
    )


def _number(name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ParameterError(f"{name} must be a number, got {value!r}")
    out = float(value)
    if not math.isfinite(out):
        raise ParameterError(f"{name} must be finite, got {value!r}")
    return out


def detect(msg: Image, settings: VisionSettings) -> SphereDetection:
    """find_sphere on an Image message; never raises (bad input gives found=False + reason)."""
    try:
        image = image_to_array(
            msg.height, msg.width, msg.encoding, msg.step, msg.data, msg.is_bigendian
        )
    except ImageFormatError as exc:  # (bounded: the error may quote a giant field)
        return SphereDetection.not_found(bounded(f"bad image: {exc}"))
    bit_depth = settings.bit_depth or None
    if bit_depth is not None and image.dtype.itemsize == 1 and bit_depth > 8:
        bit_depth = None  # bit_depth describes mono16 data only
    try:
        return find_sphere(
            image,
            threshold=settings.threshold,
            roi=settings.roi,
            min_radius_px=settings.min_radius_px,
            max_radius_px=settings.max_radius_px,
            min_circularity=settings.min_circularity,
            min_contrast=settings.min_contrast,
            refine=settings.refine,
            bit_depth=bit_depth,
        )
    except (ValueError, TypeError) as exc:  # e.g. an ROI outside this image
        return SphereDetection.not_found(bounded(f"bad image: {exc}"))


def to_message(msg: Image, d: SphereDetection, offset: tuple[int, int] = (0, 0)) -> Centroid:
    """The Centroid message of a detection, with the image's header; `offset` [px] is the
    AOI's on the sensor (CameraInfo.roi), added so that the centroid is in sensor pixels."""
    out = Centroid()
    out.header = msg.header
    out.found = bool(d.found)
    ox, oy = float(offset[0]), float(offset[1])
    out.u, out.v = float(d.u) + ox, float(d.v) + oy
    out.u_binary, out.v_binary = float(d.u_binary) + ox, float(d.v_binary) + oy
    out.radius = float(d.radius)
    out.circularity = float(d.circularity)
    out.contrast = float(d.contrast)
    out.reason = d.reason
    return out


class VisionNode(Node):
    """Centroid finder node (thin wrapper of xyt_vision.centroid)."""

    def __init__(self, **kwargs: object) -> None:
        super().__init__(NODE_NAME, **kwargs)
        for name, (default, text) in PARAMETERS.items():
            desc = ParameterDescriptor(description=text, read_only=name in READ_ONLY)
            rng = _RANGES.get(name)
            if isinstance(rng, FloatingPointRange):
                desc.floating_point_range = [rng]
            elif isinstance(rng, IntegerRange):
                desc.integer_range = [rng]
            self.declare_parameter(name, default, desc)
        self.settings = validate({n: self.get_parameter(n).value for n in PARAMETERS})
        image_qos = qos_profile_sensor_data
        if self.get_parameter("reliable").value:
            image_qos = QoSProfile(
                depth=qos_profile_sensor_data.depth, reliability=ReliabilityPolicy.RELIABLE
            )
        self.add_on_set_parameters_callback(self._on_set_parameters)

        self._lock = threading.Lock()
        self.queue: DropOldestQueue[Image] = DropOldestQueue(self.settings.queue_size)
        self.processed = 0
        self.found = 0
        self._busy_s = 0.0
        self._last_reason = ""
        self._window = (0, 0, 0, 0.0)  # received, processed, dropped, busy at last report

        self.centroid_pub = self.create_publisher(Centroid, CENTROID_TOPIC, 10)
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.create_subscription(
            Image,
            IMAGE_TOPIC,
            guard_subscription(self, "image", self._on_image),
            image_qos,
            callback_group=MutuallyExclusiveCallbackGroup(),
        )
        self._offsets: dict[int, tuple[int, int]] = {}  # stamp [ns] -> AOI offset [px]
        self._infos = threading.Condition()
        self._largest = 0  # [px^2] the largest image seen (smaller ones may be an AOI)
        self.create_subscription(
            CameraInfo,
            CAMERA_INFO_TOPIC,
            guard_subscription(self, "camera_info", self._on_info),
            QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE),
            callback_group=MutuallyExclusiveCallbackGroup(),
        )
        self.create_timer(
            1.0, self._publish_diagnostics, callback_group=MutuallyExclusiveCallbackGroup()
        )
        self._worker = threading.Thread(target=self._work, name="vision-worker", daemon=True)
        self._worker.start()

    # -- parameters -------------------------------------------------------------------
    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        values = {n: self.get_parameter(n).value for n in PARAMETERS}
        for p in params:
            if p.name in values:
                values[p.name] = p.value
        try:
            settings = validate(values)
        except ParameterError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        self.settings = settings
        self.queue.resize(settings.queue_size)
        return SetParametersResult(successful=True)

    # -- frames -----------------------------------------------------------------------
    def _on_image(self, msg: Image) -> None:
        self.queue.put(msg)

    def _on_info(self, msg: CameraInfo) -> None:
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        with self._infos:
            self._offsets[stamp] = (int(msg.roi.x_offset), int(msg.roi.y_offset))
            while len(self._offsets) > 64:
                del self._offsets[next(iter(self._offsets))]
            self._infos.notify_all()

    def _offset(self, msg: Image) -> tuple[int, int]:
        """The AOI offset of this frame from its camera_info. It waits (up to AOI_WAIT_S)
        only for a frame that may be an AOI: smaller than the largest seen, or while the
        camera's last camera_info had an offset; full frames never wait."""
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        area = int(msg.width) * int(msg.height)
        with self._infos:
            self._largest = max(self._largest, area)
            if not self._offsets:
                return (0, 0)  # a camera without camera_info
            last = self._offsets[next(reversed(self._offsets))]
            if area < self._largest or last != (0, 0):
                self._infos.wait_for(lambda: stamp in self._offsets, AOI_WAIT_S)
            return self._offsets.get(stamp, (0, 0))

    def _work(self) -> None:
        while not self.queue.closed:
            msg = self.queue.get(timeout=0.5)
            if msg is None:
                continue
            settings = self.settings
            t0 = time.perf_counter()
            if settings.fault_processing_delay > 0.0:
                threading.Event().wait(settings.fault_processing_delay)
            try:
                d = detect(msg, settings)
                out = to_message(msg, d, self._offset(msg) if d.found else (0, 0))
            except Exception as exc:  # noqa: BLE001 - backstop: detect() never raises by design
                self.get_logger().error(f"frame not processed: {describe(exc)}")
                d = SphereDetection.not_found(f"bad image: {describe(exc)}")
                out = to_message(msg, d)
            busy = time.perf_counter() - t0
            try:
                self.centroid_pub.publish(out)
            except Exception as exc:  # noqa: BLE001 - only at shutdown
                if not self.queue.closed:
                    self.get_logger().error(f"publishing the centroid failed: {exc}")

            with self._lock:
                self.processed += 1
                self.found += int(d.found)
                self._busy_s += busy
                self._last_reason = d.reason

    def stop(self) -> None:
        """Stop the worker thread (waits up to 5 s)."""
        self.queue.close()
        self._worker.join(timeout=5.0)

    # -- diagnostics ------------------------------------------------------------------
    def _publish_diagnostics(self) -> None:
        with self._lock:
            received, _taken, dropped, queued = self.queue.counts()
            counts = (received, self.processed, dropped, self._busy_s)
            found, reason = self.found, self._last_reason
        r0, p0, d0, b0 = self._window
        self._window = counts
        received, processed, dropped, busy = counts
        new_drops = dropped - d0
        new_processed = processed - p0
        ms = 1e3 * (busy - b0) / new_processed if new_processed else 0.0
        level, message = _centroid_health(new_drops, received == r0, new_processed, reason)
        status = DiagnosticStatus(
            level=level,
            name=f"{self.get_name()}: centroid",
            hardware_id=self.get_name(),
            message=message,
        )
        status.values = [
            KeyValue(key="frames_received", value=str(received)),
            KeyValue(key="frames_processed", value=str(processed)),
            KeyValue(key="frames_found", value=str(found)),
            KeyValue(key="frames_dropped", value=str(dropped)),
            KeyValue(key="frames_dropped_last_period", value=str(new_drops)),
            KeyValue(key="frames_queued", value=str(queued)),
            KeyValue(key="queue_size", value=str(self.settings.queue_size)),
            KeyValue(key="processing_ms_mean", value=f"{ms:.2f}"),
            KeyValue(key="last_reason", value=reason),
        ]
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        arr.status.append(status)
        self.diag_pub.publish(arr)


def _centroid_health(
    new_drops: int, no_frames: bool, new_processed: int, reason: str
) -> tuple[int, str]:
    """Level and message of the centroid status for the last diagnostics period."""
    if new_drops:
        return (
            DiagnosticStatus.WARN,
            f"{new_drops} frame(s) dropped in the last period (processing too slow)",
        )
    if no_frames:
        return DiagnosticStatus.OK, "no frames"
    last = f", last: {reason}" if reason else ""
    return DiagnosticStatus.OK, f"{new_processed} frame(s) processed{last}"


def main(argv: list[str] | None = None) -> int:
    """Run the vision node (parameters: see PARAMETERS or config/vision_node.yaml)."""
    return run_node(
        NODE_NAME,
        f"Microsphere centroid finder: {IMAGE_TOPIC} -> {CENTROID_TOPIC}. "
        + parameter_help(PARAMETERS),
        VisionNode,
        argv,
        single_threaded=True,  # frames are processed on the worker thread
        on_exit=lambda node: node.stop(),
    )


if __name__ == "__main__":
    sys.exit(main())
