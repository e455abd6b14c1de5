"""calibration_node's publications: measurements, the active calibration, the URDF,
markers and diagnostics; `Outputs` is also the sessions' `SessionEvents`.

``/xyt_calibration/measurements`` (every sample, as collected),
``/xyt_calibration/calibration`` (the active calibration, latched),
``/robot_description`` (the stage's URDF with the active calibration's geometry,
std_msgs/String, latched, as robot_state_publisher reads it; `xyt_core.model.urdf`),
``/xyt_calibration/markers`` (visualization_msgs/MarkerArray in ``base_link``, m;
built only while someone subscribes; `xyt_calibration.markers`), ``/diagnostics``,
``/xyt_calibration/drift`` (xyt_interfaces/DriftEstimate per re-anchor, the history latched).
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.time import Time
from std_msgs.msg import String
from visualization_msgs.msg import MarkerArray
from xyt_common.calibration_msg import calibration_to_msg
from xyt_core.model.kinematics import (
    CameraParameters,
    JointLimits,
    image_to_robot,
    tool_tip_position,
)
from xyt_core.model.urdf import DRIVER_LIMITS, calibration_urdf
from xyt_core.protocol.drift import DRIFT_COMPONENTS, length_and_sigma
from xyt_core.protocol.session import SessionEvents
from xyt_core.protocol.state import CalibrationState, camera_of, kinematics_of
from xyt_core.records.calibration import Calibration
from xyt_interfaces.msg import Calibration as CalibrationMsg
from xyt_interfaces.msg import DriftEstimate, Measurement

from xyt_calibration.calibration_io import Inputs
from xyt_calibration.markers import MarkerState, to_marker_array, validation_points_in_base

NS = "/xyt_calibration"
MARKER_PERIOD_S = 0.5  # [s, wall] markers are rebuilt at most this often, for a subscriber
LATCHED = QoSProfile(
    depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL, reliability=ReliabilityPolicy.RELIABLE
)
#: /xyt_calibration/drift: the drift history, latched (a late subscriber gets the last 100)
DRIFT_HISTORY = QoSProfile(
    depth=100, durability=DurabilityPolicy.TRANSIENT_LOCAL, reliability=ReliabilityPolicy.RELIABLE
)


class Outputs(SessionEvents):
    """The node's publishers and what they show (thread-safe)."""

    def __init__(
        self,
        node: Node,
        side: Node,
        state: CalibrationState,
        inputs: Inputs,
        p: dict[str, Any],
        known_limits: Callable[[], JointLimits | None],
    ) -> None:
        self.node, self.state, self.inputs, self.p = node, state, inputs, p
        self.known_limits = known_limits
        self.measurement_pub = node.create_publisher(
            Measurement, f"{NS}/measurements", QoSProfile(depth=200)
        )
        self.calibration_pub = node.create_publisher(CalibrationMsg, f"{NS}/calibration", LATCHED)
        self.diag_pub = node.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.description_pub = node.create_publisher(String, "/robot_description", LATCHED)
        self.drift_pub = node.create_publisher(DriftEstimate, f"{NS}/drift", DRIFT_HISTORY)
        self._description_lock = threading.Lock()
        self._description = ""  # the URDF last published
        self.markers = MarkerState()
        self.marker_pub: Any = None
        self._marker_lock = threading.Lock()
        if p["publish_markers"]:
            self._create_marker_publisher()
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        side.create_timer(MARKER_PERIOD_S, self.publish_markers, clock=steady)

    def now(self) -> Any:
        return self.node.get_clock().now().to_msg()

    # -- the active calibration and its URDF ---------------------------------------------------

    def publish_calibration(self) -> None:
        """The active calibration (latched), and its URDF if that changed."""
        cal, _ = self.state.snapshot()
        self.calibration_pub.publish(self.calibration_msg(cal))
        self.publish_robot_description()

    def publish_drift_history(self) -> None:
        """Every re-anchor of the active calibration's drift model on /xyt_calibration/drift."""
        cal, _ = self.state.snapshot()
        model = cal.drift() if cal is not None else None
        if model is not None:
            for obs in model.observations:
                self.publish_drift(obs)

    def publish_drift(self, obs: Any, result: Any = None) -> None:
        """One drift estimate (`drift.DriftObservation`; the `ReanchorResult` when fresh)."""
        msg = DriftEstimate()
        msg.header.stamp = Time(nanoseconds=int(obs.t_s * 1e9)).to_msg()
        msg.source = obs.source
        msg.components = list(DRIFT_COMPONENTS)
        msg.offset = [float(v) for v in obs.offset]
        msg.covariance = [float(v) for row in obs.covariance for v in row]
        cov = np.asarray(obs.covariance, dtype=float)
        msg.tool_drift_m, msg.tool_drift_sigma_m = length_and_sigma(obs.offset[:2], cov[:2, :2])
        msg.image_drift_px = float(np.hypot(*obs.offset[2:]))
        msg.tip_shift_m = result.tip_shift_m if result is not None else math.nan
        msg.tip_shift_sigma_m = result.tip_shift_sigma_m if result is not None else math.nan
        msg.temperature_k = float(obs.temperature_k)
        self.drift_pub.publish(msg)

    def publish_robot_description(self) -> None:
        """Publish the URDF of the active calibration on /robot_description (if it changed)."""
        log = self.node.get_logger()
        with self._description_lock:
            cal, _ = self.state.snapshot()
            known = self.known_limits()
            notes: list[str] = []
            if known is None:
                notes.append("joint limits of xyt_driver/config/driver.yaml (the driver's unknown)")
            try:
                try:
                    urdf = calibration_urdf(cal, known if known is not None else DRIVER_LIMITS)
                except ValueError as exc:  # e.g. infinite limits from a driver that has none
                    notes.append(f"joint limits of xyt_driver/config/driver.yaml ({exc})")
                    urdf = calibration_urdf(cal, DRIVER_LIMITS)
            except ValueError as exc:
                log.error(f"/robot_description not published: {exc}")
                return
            if urdf.xml == self._description:
                return
            self._description = urdf.xml
            self.description_pub.publish(String(data=urdf.xml))
        log.info(
            "/robot_description: "
            + "; ".join(urdf.notes + tuple(notes))
            + f" (gamma {urdf.kinematics.gamma:.6g} rad, L {urdf.kinematics.length * 1e6:.4f} um, "
            f"tau {urdf.kinematics.tau:.6g} rad)"
        )

    # -- markers --------------------------------------------------------------------------------

    def _create_marker_publisher(self) -> None:
        self.marker_pub = self.node.create_publisher(
            MarkerArray,
            f"{NS}/markers",
            QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE),
        )

    def switch_markers(self, on: bool) -> None:
        """publish_markers changed: create the publisher on first use; off waits for a
        publication under way, so none is made after the parameter is set."""
        with self._marker_lock:
            if on and self.marker_pub is None:
                self._create_marker_publisher()

    def publish_markers(self) -> None:
        """Side-node timer: the state as a MarkerArray, only while someone subscribes."""
        with self._marker_lock:
            pub = self.marker_pub
            if not self.p["publish_markers"] or pub is None or pub.get_subscription_count() == 0:
                return
            try:
                self._update_tool_tip_markers()
                pub.publish(to_marker_array(self.markers.specs(), self.now()))
            except Exception as exc:  # noqa: BLE001 - a display must never stop the node
                self.node.get_logger().warning(f"markers not published: {exc!r}")

    def _update_tool_tip_markers(self) -> None:
        """Measured (latest centroid, inverse eq. 8) and predicted (eq. 1 of the latest
        joint readings) tool tip through the active calibration."""
        cal, _ = self.state.snapshot()
        measured = predicted = None
        if cal is not None and cal.has_image:
            last = self.inputs.last_centroid()
            if last is not None and last.found:
                measured = image_to_robot(np.array([last.u, last.v]), camera_of(cal))
        if cal is not None and cal.has_kinematics:
            q = self.inputs.latest_joints()
            if q is not None:
                predicted = tool_tip_position(q.x, q.y, q.theta, kinematics_of(cal))
        self.markers.set_tool_tip(measured, predicted)

    # -- SessionEvents ----------------------------------------------------------------------

    def sample(self, sequence: str, sample: dict[str, Any]) -> None:
        """A recorded sample as a Measurement (its frame's stamp, else now)."""
        msg = Measurement()
        stamp = sample["stamp"]
        if math.isfinite(stamp):
            msg.header.stamp = Time(nanoseconds=int(round(stamp * 1e9))).to_msg()
        else:
            msg.header.stamp = self.now()
        msg.header.frame_id = "xyt"
        msg.sequence = sequence
        msg.index, msg.pose, msg.cycle = sample["index"], sample["pose"], sample["cycle"]
        msg.x, msg.y, msg.theta = sample["x"], sample["y"], sample["theta"]
        msg.has_centroid = bool(sample["has_centroid"])
        msg.u, msg.v = float(sample["u"]), float(sample["v"])
        msg.servo_error = float(sample["servo_error"])
        self.measurement_pub.publish(msg)
        if sequence == "self" and sample["has_centroid"] and self.p["publish_markers"]:
            self.markers.add_self_pose(sample["x"], sample["y"])

    def self_started(self, gamma: float) -> None:
        self.markers.start_self_calibration(gamma)

    def self_fitted(self, fixed_point_m: tuple[float, float], length: float, gamma: float) -> None:
        self.markers.set_fitted(fixed_point_m, length, gamma)

    def validated(self, points: Any, frame: str, camera: CameraParameters) -> None:
        self.markers.set_validation(validation_points_in_base(points, frame, camera))

    # -- diagnostics ------------------------------------------------------------------------

    def publish_diagnostics(self, node_name: str) -> None:
        """Timer: the active calibration, the sequence running, centroids received."""
        cal, path = self.state.snapshot()
        status = DiagnosticStatus(name=f"{node_name}: calibration", hardware_id="xyt")
        if cal is None:
            status.level = DiagnosticStatus.WARN
            status.message = "no active calibration"
        else:
            status.level = DiagnosticStatus.OK
            status.message = f"{cal.method} calibration active"
        values = {
            "busy": self.state.busy or "idle",
            "active_path": path,
            "centroids_received": str(self.inputs.centroid_count),
        }
        if cal is not None:
            values.update({n: f"{v:.9g}" for n, v in cal.parameters.items() if math.isfinite(v)})
        status.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        msg = DiagnosticArray()
        msg.header.stamp = self.now()
        msg.status = [status]
        self.diag_pub.publish(msg)

    def calibration_msg(self, cal: Calibration | None) -> CalibrationMsg:
        """`cal` as a message stamped now (with the drift model's current estimate if it is the
        active calibration)."""
        active, _ = self.state.snapshot()
        drift = self.state.drift_estimate() if cal is not None and cal is active else None
        return calibration_to_msg(cal, self.now(), drift)
