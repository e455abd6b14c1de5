"""sim_camera: the simulated microscope camera, looking at the simulated tool tip.

The camera node's contract over the simulator backend (``sim_backend.SimBackend``: the
render, the area of interest, the frame rate a CCD would deliver for it), paced by a timer
on the node's clock, so that under ``use_sim_time`` frames follow simulated time; the
executor is single-threaded (docs/development.md, CPU: this node is on the graph's
critical path). The AOI (``aoi_x``, ``aoi_y``, ``aoi_width``, ``aoi_height``), the
``exposure_s`` and the ``readout_model`` (``stingray_f125``: frame rate against AOI
height, ``readout``) may be changed while it runs, refused by name and value; every
frame's ``/camera/camera_info`` carries its AOI in ``roi``.

Subscribes to the simulated stage's true tool tip (``/xyt/sim/ground_truth/tool_tip``,
geometry_msgs/PointStamped, robot frame, m), projects it into the image with the
bench's own camera model (``xyt_sim.optics.image_point``: eq. 8 with the true
parameters ``scale``, ``zeta``, ``u0``, ``v0``, read-only ROS parameters so tests can
read the truth, plus the error budget's lens distortion, scale gradient and thermal
camera drift; never the code under test) and publishes the rendered microscope
image (``xyt_vision.render``) on ``/camera/image_raw`` at ``frame_rate`` frames per
second of the node's clock (simulated seconds under ``use_sim_time``), and after each
image a small ``/camera/camera_info`` with the same header (``frame_info``: a client
learns that a frame was taken without receiving the image). Each frame
shows the newest tool-tip sample stamped at or before the frame's time (the
exposure) and carries that sample's
stamp. Nothing is published before the first tool-tip sample.

The error budget (``error_budget``, ``budget_seed``: the same as sim_stage's, so the
camera and the stage are one bench) also gives the render figures: ``blur_sigma_px``,
``full_well_e``, ``read_noise_e`` default to the budget's (a value given explicitly
overrides it) and photon noise is on when both ``photon_noise`` and the budget say so.
The camera drifts with the bench temperature at the frame's simulated time since
power-on; power-on is the ``power_on_time_s`` sim_stage publishes on
``/xyt/sim/ground_truth/errors`` (latched), so with a budget whose camera drifts no
frame is published before that message arrived.
"""

from __future__ import annotations

import collections
import math
import sys
import threading
from collections.abc import Sequence
from typing import TypeVar

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PointStamped
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo, Image
from xyt_common.guard import guard_subscription
from xyt_common.node_runner import parameter_help, run_node
from xyt_core.model.paper import PAPER_CAMERA
from xyt_core.records.errors import ParameterError
from xyt_sim.budget import ErrorBudget, budget_from_parameters
from xyt_sim.errors import realise
from xyt_sim.optics import Camera, renderer_arguments
from xyt_sim.optics import image_point as bench_image_point

from xyt_vision.camera_backend import Aoi, ParameterRefused
from xyt_vision.camera_node import frame_messages
from xyt_vision.frame_info import CAMERA_INFO_QOS, CAMERA_INFO_TOPIC
from xyt_vision.render import (
    PAPER_SPHERE_DIAMETER_M,
    Dust,
    Illumination,
    MicroscopeRenderer,
    Particle,
)
from xyt_vision.sim_backend import SIM_PARAMETERS, SimBackend

NODE_NAME = "sim_camera"
TOOL_TIP_TOPIC = "/xyt/sim/ground_truth/tool_tip"
IMAGE_TOPIC = "/camera/image_raw"
IMAGE_QOS = QoSProfile(depth=2, reliability=ReliabilityPolicy.RELIABLE)
"""Images go out reliably: compatible with best-effort (sensor-data) and reliable readers."""
ERROR_TERMS_TOPIC = "/xyt/sim/ground_truth/errors"
ERROR_TERMS_QOS = QoSProfile(
    depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
)
"""sim_stage's latched error terms (DiagnosticArray): the power-on time comes from there."""
BUDGET_DEFAULT = "(default: the error budget's)"
#: render parameters whose defaults are the error budget's (xyt_sim.optics.renderer_arguments)
BUDGET_RENDER = ("blur_sigma_px", "full_well_e", "read_noise_e")

# name -> (default, description); all read-only (they define the simulated truth)
PARAMETERS: dict[str, tuple[object, str]] = {
    "error_budget": ("ideal", "error budget: a name (ideal, bench) or a YAML file (as sim_stage)"),
    "budget_seed": (0, "which bench of the budget's make (as sim_stage's budget_seed)"),
    "frame_rate": (7.5, "[Hz, node clock] frames per second"),
    "scale": (float(PAPER_CAMERA.scale), "[m/px] true lambda (eq. 7, 8)"),
    "zeta": (float(PAPER_CAMERA.zeta), "[rad] true image rotation zeta (eq. 8)"),
    "u0": (float(PAPER_CAMERA.u0), "[px] true image column of the robot origin (eq. 8)"),
    "v0": (float(PAPER_CAMERA.v0), "[px] true image row of the robot origin (eq. 8)"),
    "width": (1024, "[px] image width"),
    "height": (768, "[px] image height"),
    "frame_id": ("camera", "frame_id of the images"),
    "sphere_diameter": (PAPER_SPHERE_DIAMETER_M, "[m] diameter of the glass microsphere"),
    "blur_sigma_px": (1.2, f"[px] Gaussian optical blur {BUDGET_DEFAULT}"),
    "illumination": (0.75, "[fraction of full scale] background level at the image centre"),
    "vignetting": (0.12, "[1] fractional fall-off of the illumination at the corners"),
    "gradient_u": (0.06, "[1] fractional illumination change left to right"),
    "gradient_v": (-0.04, "[1] fractional illumination change top to bottom"),
    "photon_noise": (True, "photon (shot) noise on (and the budget's camera.photon_noise)"),
    "full_well_e": (10000.0, f"[e-] electrons at full scale (shot noise) {BUDGET_DEFAULT}"),
    "read_noise_e": (12.0, f"[e-] read noise, rms {BUDGET_DEFAULT}"),
    "bit_depth": (8, "8 -> mono8; 9..16 -> mono16 with that many significant bits"),
    "dust": ([], "dust specks, flat list u, v, radius_px, opacity, u, v, ... (px, px, px, 1)"),
    "second_particle": ([], "[px] u, v of a second, static sphere in view; empty = none"),
    "seed": (0, "random seed of the noise"),
}
#: the camera settings a client may change while the camera runs (sim_backend's): the
#: area of interest, the exposure, and the CCD readout model that makes the AOI pay
CAMERA_SETTINGS = ("aoi_x", "aoi_y", "aoi_width", "aoi_height", "exposure_s", "readout_model")


T = TypeVar("T")


def _floats(name: str, value: object) -> list[float]:
    if value is None:
        return []
    vals = list(value)
    if not all(isinstance(q, (int, float)) and not isinstance(q, bool) for q in vals):
        raise ParameterError(f"{name} must be a list of numbers, got {vals!r}")
    return [float(q) for q in vals]


def renderer_from_parameters(p: dict[str, object]) -> MicroscopeRenderer:
    """The MicroscopeRenderer the parameters describe; ParameterError naming a bad one."""
    if not float(p["frame_rate"]) > 0.0:
        raise ParameterError(f"frame_rate must be > 0, got {p['frame_rate']}")
    if not float(p["scale"]) > 0.0:
        raise ParameterError(f"scale must be > 0 (m/px), got {p['scale']}")
    dust = _floats("dust", p["dust"])
    if len(dust) % 4:
        raise ParameterError(
            f"dust must hold groups of 4 numbers (u, v, radius_px, opacity), got {len(dust)}"
        )
    particle = _floats("second_particle", p["second_particle"])
    if len(particle) not in (0, 2):
        raise ParameterError(f"second_particle must be [] or [u, v], got {particle}")
    bit_depth = int(p["bit_depth"])
    if not 8 <= bit_depth <= 16:
        raise ParameterError(f"bit_depth must be in 8..16, got {bit_depth}")
    try:
        specks = [Dust(*dust[i : i + 4]) for i in range(0, len(dust), 4)]
        return MicroscopeRenderer(
            width=int(p["width"]),
            height=int(p["height"]),
            sphere_diameter_m=float(p["sphere_diameter"]),
            scale_m_per_px=float(p["scale"]),
            blur_sigma_px=float(p["blur_sigma_px"]),
            illumination=Illumination(
                level=float(p["illumination"]),
                vignetting=float(p["vignetting"]),
                gradient=(float(p["gradient_u"]), float(p["gradient_v"])),
            ),
            photon_noise=bool(p["photon_noise"]),
            full_well_e=float(p["full_well_e"]),
            read_noise_e=float(p["read_noise_e"]),
            bit_depth=bit_depth,
            dust=specks,
            second_particle=Particle(*particle, float(p["sphere_diameter"])) if particle else None,
            seed=int(p["seed"]),
        )
    except ValueError as exc:
        raise ParameterError(str(exc)) from exc


def load_error_budget(name_or_path: object, seed: object) -> ErrorBudget:
    """The budget the `error_budget` / `budget_seed` parameters select (sim_stage's rule,
    `xyt_sim.budget.budget_from_parameters`); ParameterError naming the bad key."""
    try:
        return budget_from_parameters(name_or_path, seed)
    except ValueError as exc:
        raise ParameterError(str(exc)) from None


def camera_drifts(budget: ErrorBudget) -> bool:
    """Whether the budget moves the camera with temperature (then power-on time matters)."""
    th = budget.thermal
    return th.camera_drift_m_per_k != 0.0 and (th.warmup_k != 0.0 or th.room_amplitude_k != 0.0)


def sample_at(samples: Sequence[tuple[int, T]], now_ns: int) -> T | None:
    """The newest sample stamped at or before now (the exposure), else the newest of all.

    ``samples``: (stamp [ns], sample) in arrival order. The fallback covers a stage whose
    stamps run on another clock than the camera's.
    """
    best: tuple[int, T] | None = None
    for stamp, sample in samples:
        if stamp <= now_ns and (best is None or stamp >= best[0]):
            best = (stamp, sample)
    if best is not None:
        return best[1]
    return samples[-1][1] if samples else None


class SimCamera(Node):
    """Renders the sphere at the true tool tip, at frame_rate on the node's clock."""

    def __init__(self, **kwargs: object) -> None:
        super().__init__(NODE_NAME, **kwargs)
        for name in ("error_budget", "budget_seed"):
            default, text = PARAMETERS[name]
            self.declare_parameter(
                name, default, ParameterDescriptor(description=text, read_only=True)
            )
        self.budget = load_error_budget(
            self.get_parameter("error_budget").value, self.get_parameter("budget_seed").value
        )
        budget_render = renderer_arguments(self.budget)
        for name, (default, text) in PARAMETERS.items():
            if name in ("error_budget", "budget_seed"):
                continue
            desc = ParameterDescriptor(description=text, read_only=True)
            if isinstance(default, list):
                desc.dynamic_typing = True
            if name in BUDGET_RENDER:
                default = float(budget_render[name])
            self.declare_parameter(name, default, desc)
        p = {name: self.get_parameter(name).value for name in PARAMETERS}
        p["photon_noise"] = bool(p["photon_noise"]) and bool(budget_render["photon_noise"])
        self.renderer = renderer_from_parameters(p)
        self.p = p
        try:
            self.camera = Camera(
                scale_m_per_px=float(p["scale"]),
                zeta=float(p["zeta"]),
                u0=float(p["u0"]),
                v0=float(p["v0"]),
                width=int(p["width"]),
                height=int(p["height"]),
            )
        except ValueError as exc:
            raise ParameterError(str(exc)) from exc
        for name in CAMERA_SETTINGS:
            spec = SIM_PARAMETERS[name]
            self.declare_parameter(
                name, spec.default, ParameterDescriptor(description=spec.description)
            )
        self.backend = SimBackend(
            self.renderer,
            scene=self._scene,
            settings={
                "frame_rate": float(p["frame_rate"]),
                **{name: self.get_parameter(name).value for name in CAMERA_SETTINGS},
            },
            clock=lambda: self.get_clock().now().nanoseconds,
        )
        self.backend.open()
        self.backend.start()
        self.errors = realise(self.budget, int(p["budget_seed"]))
        self._needs_power_on = camera_drifts(self.budget)
        self.power_on_time_s: float | None = None
        self.encoding = "mono8" if self.renderer.bit_depth <= 8 else "mono16"
        self._lock = threading.Lock()
        self._tips: collections.deque[tuple[int, PointStamped]] = collections.deque(maxlen=64)
        self.frames = 0
        self.samples = 0
        self._last_uv = (math.nan, math.nan)
        self._window = (0, None)

        self.image_pub = self.create_publisher(Image, IMAGE_TOPIC, IMAGE_QOS)
        self.info_pub = self.create_publisher(CameraInfo, CAMERA_INFO_TOPIC, CAMERA_INFO_QOS)
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        tip_qos = QoSProfile(
            depth=50,  # 250 ms at 200 Hz: samples wait in the queue while a frame renders
            reliability=qos_profile_sensor_data.reliability,
            durability=qos_profile_sensor_data.durability,
        )
        # own callback group: samples must not queue behind /clock (default group)
        self.create_subscription(
            PointStamped,
            TOOL_TIP_TOPIC,
            guard_subscription(self, "tool_tip", self._on_tip),
            tip_qos,
            callback_group=MutuallyExclusiveCallbackGroup(),
        )
        self.create_subscription(
            DiagnosticArray,
            ERROR_TERMS_TOPIC,
            self._on_error_terms,
            ERROR_TERMS_QOS,
            callback_group=MutuallyExclusiveCallbackGroup(),
        )
        self._frame_group = MutuallyExclusiveCallbackGroup()
        self._period_s = self.backend.frame_period_s
        self._frame_timer = self.create_timer(
            self._period_s,
            guard_subscription(self, "frame timer", self._on_frame),
            callback_group=self._frame_group,
        )
        self.create_timer(
            1.0, self._publish_diagnostics, callback_group=MutuallyExclusiveCallbackGroup()
        )
        self.add_on_set_parameters_callback(self._on_set)

    def _on_set(self, params: list) -> SetParametersResult:
        """AOI, exposure and readout model go to the backend (refused by name and value);
        a new frame period re-times the frames; everything else is read-only truth."""
        aoi = {prm.name: prm.value for prm in params if prm.name.startswith("aoi_")}
        try:
            if aoi:  # the four together: a moved AOI may not fit with the old size
                s = self.backend.settings
                merged = {
                    k: aoi.get(k, s[k]) for k in ("aoi_x", "aoi_y", "aoi_width", "aoi_height")
                }
                self.backend.set_aoi(Aoi(*(int(v) for v in merged.values())))
            for prm in params:
                if prm.name in CAMERA_SETTINGS and prm.name not in aoi:
                    self.backend.set_parameter(prm.name, prm.value)
        except (ParameterRefused, TypeError, ValueError) as exc:
            self.get_logger().warning(str(exc))
            return SetParametersResult(successful=False, reason=str(exc))
        period = self.backend.frame_period_s
        if abs(period - self._period_s) > 1e-9:
            self._period_s = period
            self._frame_timer.cancel()
            self.destroy_timer(self._frame_timer)
            self._frame_timer = self.create_timer(
                period,
                guard_subscription(self, "frame timer", self._on_frame),
                callback_group=self._frame_group,
            )
        for warning in self.backend.warnings:
            self.get_logger().warning(warning)
        return SetParametersResult(successful=True)

    def _on_tip(self, msg: PointStamped) -> None:
        stamp_ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        with self._lock:
            self._tips.append((stamp_ns, msg))
            self.samples += 1

    def _on_error_terms(self, msg: DiagnosticArray) -> None:
        """sim_stage's error terms: take its power-on time; warn if its budget is not ours."""
        for status in msg.status:
            values = {kv.key: kv.value for kv in status.values}
            if "power_on_time_s" not in values:
                continue
            try:
                power_on = float(values["power_on_time_s"])
            except ValueError:
                continue
            theirs = (values.get("budget", ""), values.get("budget_seed", ""))
            ours = (self.budget.name, str(int(self.p["budget_seed"])))
            first = self.power_on_time_s is None
            if first and theirs != ours:
                self.get_logger().warning(
                    f"sim_stage runs error budget {theirs[0]!r} seed {theirs[1]}, this camera "
                    f"{ours[0]!r} seed {ours[1]}: the camera and the stage are not one bench"
                )
            self.power_on_time_s = power_on

    def image_point(self, x: float, y: float, stamp_s: float = 0.0) -> tuple[float, float]:
        """Image position [px] of a robot-frame point [m] seen at simulated time stamp_s [s]:
        eq. 8 plus the budget's lens and thermal camera drift (xyt_sim.optics)."""
        t_s = stamp_s - (self.power_on_time_s or 0.0)
        w = bench_image_point(np.array([x, y]), self.camera, self.errors, t_s)
        return float(w[0]), float(w[1])

    def _scene(self, now_ns: int) -> tuple[float, float, int] | None:
        """The backend's scene: where the sphere is at the exposure instant now_ns, and the
        stamp of the tool-tip sample shown (the exposure), or None (nothing to show yet)."""
        with self._lock:
            tip = sample_at(self._tips, now_ns)
        if tip is None:
            return None
        if self._needs_power_on and self.power_on_time_s is None:
            return None  # the camera drifts: wait for sim_stage's power-on time
        stamp_ns = tip.header.stamp.sec * 1_000_000_000 + tip.header.stamp.nanosec
        u, v = self.image_point(tip.point.x, tip.point.y, stamp_ns * 1e-9)
        if not (math.isfinite(u) and math.isfinite(v)):
            self.get_logger().warning(f"tool tip ({tip.point.x}, {tip.point.y}) is not finite")
            return None
        return u, v, stamp_ns

    def _on_frame(self) -> None:
        frame = self.backend.frame_at(self.get_clock().now().nanoseconds)
        if frame is None:
            return
        msg, info = frame_messages(frame, int(frame.exposure_mid_ns), str(self.p["frame_id"]))
        self.image_pub.publish(msg)
        self.info_pub.publish(info)
        self.frames += 1
        self._last_uv = (frame.extra["u"], frame.extra["v"])

    def _publish_diagnostics(self) -> None:
        now = self.get_clock().now()
        n0, t0 = self._window
        rate = 0.0
        if t0 is not None:
            dt = (now - t0).nanoseconds * 1e-9
            rate = (self.frames - n0) / dt if dt > 0 else 0.0
        self._window = (self.frames, now)
        waiting = ""
        if not self._tips:
            waiting = TOOL_TIP_TOPIC
        elif self._needs_power_on and self.power_on_time_s is None:
            waiting = f"{ERROR_TERMS_TOPIC} (power-on time)"
        status = DiagnosticStatus(
            level=DiagnosticStatus.WARN if waiting else DiagnosticStatus.OK,
            name=f"{NODE_NAME}: images",
            hardware_id=NODE_NAME,
            message=f"waiting for {waiting}" if waiting else f"{rate:.2f} frames/s",
        )
        u, v = self._last_uv
        status.values = [
            KeyValue(key="frames_published", value=str(self.frames)),
            KeyValue(key="frame_rate_hz", value=f"{rate:.3f}"),
            KeyValue(key="target_rate_hz", value=f"{1.0 / self._period_s:.3f}"),
            KeyValue(key="aoi", value=self.backend.status()["aoi"]),
            KeyValue(key="tool_tip_samples", value=str(self.samples)),
            KeyValue(key="last_u_px", value=f"{u:.3f}"),
            KeyValue(key="last_v_px", value=f"{v:.3f}"),
            KeyValue(key="error_budget", value=self.budget.name),
            KeyValue(key="budget_seed", value=str(int(self.p["budget_seed"]))),
        ]
        arr = DiagnosticArray()
        arr.header.stamp = now.to_msg()
        arr.status.append(status)
        self.diag_pub.publish(arr)


def main(argv: list[str] | None = None) -> int:
    """Run the simulated camera (parameters: see PARAMETERS or config/sim_camera.yaml)."""
    return run_node(
        NODE_NAME,
        f"Simulated microscope camera: {TOOL_TIP_TOPIC} -> {IMAGE_TOPIC}. "
        + parameter_help(PARAMETERS),
        SimCamera,
        argv,
        single_threaded=True,
    )


if __name__ == "__main__":
    sys.exit(main())
