"""camera_node: any camera backend on ``/camera/image_raw`` and ``/camera/camera_info``.

``camera_node --ros-args -p backend:=genicam --params-file my_camera.yaml`` serves a
`CameraBackend` (``genicam``: harvesters over a vendor's GenTL producer; ``v4l2``: a
``/dev/videoN`` or a video file through OpenCV; ``recorded``: a folder or video; ``sim``:
the simulated camera showing a sphere at rest) the way ROS camera drivers do: each frame
as sensor_msgs/Image (mono8, mono16 with the significant bits in the diagnostics, bgr8),
followed by a CameraInfo with the same header, the AOI in ``roi`` and the binning
(``frame_id`` a parameter). The stamp is the exposure's mid-point
(``exposure_stamps``: device time mapped by a fitted offset and drift, else arrival minus
``latency_s``). The backend's settings are ROS parameters of the same names; a bad value
is refused by name and value (SetParameters' reason) while the stream goes on. Faults
(producer, no device, busy, unplugged: reconnect with back-off; dropped and incomplete
frames; exposure longer than the frame period) are reported on ``/diagnostics`` at 1 Hz.
The grab loop runs on its own thread (``camera_stream``); the executor only serves
parameters and diagnostics, so it is single-threaded (docs/development.md, CPU).
"""

from __future__ import annotations

import math
import sys
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo, Image
from xyt_common.node_runner import parameter_help, run_node

from xyt_vision.camera_backend import Aoi, CameraBackend, CameraFrame, ParameterRefused
from xyt_vision.camera_stream import CameraStream
from xyt_vision.exposure_stamps import ExposureStamp, StampMapper
from xyt_vision.frame_info import CAMERA_INFO_QOS, CAMERA_INFO_TOPIC, frame_info
from xyt_vision.image_convert import array_to_image_fields

NODE_NAME = "camera_node"
IMAGE_TOPIC = "/camera/image_raw"
BACKENDS = ("genicam", "v4l2", "recorded", "sim")
AOI_KEYS = ("aoi_x", "aoi_y", "aoi_width", "aoi_height")
NODE_PARAMETERS: dict[str, tuple[Any, str]] = {
    "backend": ("genicam", "genicam | v4l2 | recorded | sim"),
    "frame_id": ("camera", "frame_id of the images and camera_info"),
    "latency_s": (0.0, "[s] end of exposure to arrival (readout + transfer), for the stamps"),
    "reliable": (True, "reliable image QoS (false: sensor-data, best effort)"),
    "grab_timeout_s": (2.0, "[s] wait for one frame before counting a timeout"),
}


def make_backend(kind: str, settings: dict[str, Any], clock: Any) -> CameraBackend:
    """The backend of that kind with those settings (ParameterRefused naming a bad one)."""
    if kind == "genicam":
        from xyt_vision.genicam_backend import GenICamBackend

        return GenICamBackend(settings, clock=clock)
    if kind == "v4l2":
        from xyt_vision.v4l2_backend import V4L2Backend

        return V4L2Backend(settings, clock=clock)
    if kind == "recorded":
        from xyt_vision.recorded_backend import RecordedBackend

        return RecordedBackend(settings, clock=clock)
    if kind == "sim":
        from xyt_vision.sim_backend import SimBackend

        return SimBackend(settings=settings, clock=clock)
    raise ParameterRefused("backend", kind, f"not one of {', '.join(BACKENDS)}")


def backend_specs(kind: str) -> dict:
    """The settings of a backend kind (name -> ParameterSpec)."""
    if kind == "genicam":
        from xyt_vision.genicam_backend import GENICAM_PARAMETERS as specs
    elif kind == "v4l2":
        from xyt_vision.v4l2_backend import V4L2_PARAMETERS as specs
    elif kind == "recorded":
        from xyt_vision.recorded_backend import RECORDED_PARAMETERS as specs
    elif kind == "sim":
        from xyt_vision.sim_backend import SIM_PARAMETERS as specs
    else:
        raise ParameterRefused("backend", kind, f"not one of {', '.join(BACKENDS)}")
    return dict(specs)


def frame_messages(frame: CameraFrame, stamp_ns: int, frame_id: str) -> tuple[Image, CameraInfo]:
    """The Image of a frame, stamped, and its CameraInfo (same header, the AOI in roi)."""
    msg = Image(**array_to_image_fields(frame.image, frame.encoding))
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(stamp_ns), 1_000_000_000)
    msg.header.frame_id = frame_id
    a = frame.aoi
    return msg, frame_info(msg, (a.x, a.y, a.width, a.height), frame.binning)


class CameraNode(Node):
    """Serves one camera backend (see the module text)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        for name, (default, text) in NODE_PARAMETERS.items():
            read_only = name in ("backend", "reliable")
            self.declare_parameter(
                name, default, ParameterDescriptor(description=text, read_only=read_only)
            )
        self.kind = str(self.get_parameter("backend").value)
        self.specs = backend_specs(self.kind)
        for name, spec in self.specs.items():
            desc = ParameterDescriptor(description=spec.description, read_only=spec.read_only)
            # strings may be written as numbers in YAML (serial_number: 40012345)
            desc.dynamic_typing = isinstance(spec.default, (list, str))
            self.declare_parameter(name, spec.default, desc)
        settings = {name: self._value(name, self.get_parameter(name).value) for name in self.specs}
        if self.kind == "genicam":  # a missing or wrong producer ends start-up with the reason
            from xyt_vision.genicam_backend import check_producer, default_cti

            check_producer(str(settings["cti_file"] or default_cti()))
        self.frame_id = str(self.get_parameter("frame_id").value)
        clock = lambda: self.get_clock().now().nanoseconds  # noqa: E731
        self.backend = make_backend(self.kind, settings, clock)
        self.mapper = StampMapper(latency_s=float(self.get_parameter("latency_s").value))
        qos = (
            QoSProfile(depth=2, reliability=ReliabilityPolicy.RELIABLE)
            if bool(self.get_parameter("reliable").value)
            else qos_profile_sensor_data
        )
        self.image_pub = self.create_publisher(Image, IMAGE_TOPIC, qos)
        self.info_pub = self.create_publisher(CameraInfo, CAMERA_INFO_TOPIC, CAMERA_INFO_QOS)
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.last: tuple[CameraFrame, ExposureStamp] | None = None
        self.stream = CameraStream(
            self.backend,
            self._publish,
            mapper=self.mapper,
            grab_timeout_s=float(self.get_parameter("grab_timeout_s").value),
            log=lambda text: self.get_logger().warning(text),
        )
        self.add_on_set_parameters_callback(self._on_set)
        self.create_timer(1.0, self._diagnostics)
        self.stream.start()

    def _value(self, name: str, value: Any) -> Any:
        """A setting's value, strings given as numbers taken as their text."""
        if isinstance(self.specs[name].default, str) and not isinstance(value, str):
            return "" if value is None else str(value)
        return value

    def _publish(self, frame: CameraFrame, stamp: ExposureStamp) -> None:
        msg, info = frame_messages(frame, stamp.stamp_ns, self.frame_id)
        self.image_pub.publish(msg)
        self.info_pub.publish(info)
        self.last = (frame, stamp)

    def _on_set(self, params: list) -> SetParametersResult:
        aoi = {p.name: p.value for p in params if p.name in AOI_KEYS}
        if len(aoi) > 1 and hasattr(self.backend, "set_aoi"):  # together: any order can fail
            try:
                merged = [aoi.get(k, self.backend.get_parameter(k)) for k in AOI_KEYS]
                self.backend.set_aoi(Aoi(*(int(v) for v in merged)))
            except (ParameterRefused, TypeError, ValueError) as exc:
                self.get_logger().warning(str(exc))
                return SetParametersResult(successful=False, reason=str(exc))
            params = [p for p in params if p.name not in AOI_KEYS]
        for p in params:
            try:
                if p.name == "frame_id":
                    if not str(p.value):
                        raise ParameterRefused("frame_id", p.value, "empty")
                    self.frame_id = str(p.value)
                elif p.name == "latency_s":
                    v = p.value
                    if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                        raise ParameterRefused("latency_s", v, "not a number >= 0")
                    self.mapper.latency_s = float(v)
                elif p.name in self.specs:
                    self.backend.set_parameter(p.name, self._value(p.name, p.value))
            except ParameterRefused as exc:
                self.get_logger().warning(str(exc))
                return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _diagnostics(self) -> None:
        c = self.stream.counts
        streaming = self.stream.state == "streaming"
        warnings = list(getattr(self.backend, "warnings", []))
        level = DiagnosticStatus.OK if streaming and not warnings else DiagnosticStatus.WARN
        if not streaming and c.delivered == 0 and c.failures:
            level = DiagnosticStatus.ERROR
        status = DiagnosticStatus(
            level=level,
            name=f"{self.get_name()}: camera",
            hardware_id=self.kind,
            message=self.stream.state
            if not warnings
            else "; ".join([self.stream.state, *warnings]),
        )
        values = {
            "backend": self.kind,
            "frames_published": c.delivered,
            "frames_dropped": c.dropped,
            "frames_incomplete": c.incomplete,
            "grab_timeouts": c.timeouts,
            "reconnects": c.reconnects,
            "failures": c.failures,
        }
        if self.last is not None:
            frame, stamp = self.last
            values.update(
                encoding=frame.encoding,
                significant_bits=frame.bit_depth,
                stamp_source=stamp.source,
                stamp_sigma_us=f"{stamp.sigma_us:.1f}",
                aoi=f"{frame.aoi.x},{frame.aoi.y},{frame.aoi.width},{frame.aoi.height}",
            )
        if self.stream.last_gap_s is not None:
            values["last_gap_s"] = f"{self.stream.last_gap_s:.3f}"
        values.update(self.backend.status() if streaming else {})
        status.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        arr.status.append(status)
        self.diag_pub.publish(arr)

    def destroy_node(self) -> None:
        self.stream.stop()
        super().destroy_node()


def all_parameters() -> dict[str, tuple[Any, str]]:
    """Every parameter the node may declare: its own, then each backend's (named by it)."""
    out = dict(NODE_PARAMETERS)
    for kind in BACKENDS:
        for name, spec in backend_specs(kind).items():
            if name in out:
                out[name] = (out[name][0], f"{out[name][1]}; {kind}: {spec.description}")
            else:
                out[name] = (spec.default, f"{kind}: {spec.description}")
    return out


def main(argv: list[str] | None = None) -> int:
    """Run the camera node (parameters: NODE_PARAMETERS and the backend's settings)."""
    return run_node(
        NODE_NAME,
        f"One camera backend on {IMAGE_TOPIC} and {CAMERA_INFO_TOPIC}. "
        + parameter_help(all_parameters()),
        CameraNode,
        argv,
        single_threaded=True,
    )


if __name__ == "__main__":
    sys.exit(main())
