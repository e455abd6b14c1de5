"""calibration_node's inputs and the driver: buffers, clients and the `RosRig`.

`Inputs` buffers ``/xyt/centroid`` and ``/xyt/joint_states`` on the node's side node
(a light single-threaded one: on the node's executor they would delay every action
and service answer). `Driver` holds the clients of the driver (``/xyt/move_joints``,
``/xyt/stop``, ``/xyt/controller_info``). `RosRig` is the procedures' rig on the graph
(``xyt_core.protocol.rig``: a `PipelinedRig` and a `BenchClock`): moves through
MoveJoints goals, centroids only from frames stamped after
the move that preceded them had settled (the driver's ``MoveJoints.Result.settled_at``:
frames taken while its result travelled back count, no extra wait). With ``pipeline``
(and a camera that publishes ``/camera/camera_info`` with each image's header) the rig
also captures: `RosRig.capture` returns once a frame stamped after settling has been
*taken* (its CameraInfo arrived), `RosRig.resolve` matches that frame's centroid by
stamp later, while the stages already move to the next pose: the centroid leaves the
critical path (docs/development.md, "Where a pose's time goes").
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future
from typing import Any

import numpy as np
import rclpy
from action_msgs.msg import GoalStatus
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, JointState
from std_srvs.srv import Trigger
from xyt_common import requests
from xyt_common.guard import guard_subscription
from xyt_common.rclpy_fixes import SafeActionClient
from xyt_common.serving import create_client
from xyt_core.design.bench_time import LatencyLog
from xyt_core.model.kinematics import JointLimits
from xyt_core.model.names import JOINT_NAMES
from xyt_core.protocol.rig import (
    Cancelled,
    CentroidSample,
    Joints,
    MoveFailed,
    PendingSample,
    ProcedureError,
    VisionTimeout,
)
from xyt_interfaces.action import MoveJoints
from xyt_interfaces.msg import Centroid
from xyt_interfaces.srv import GetControllerInfo


def stamp_s(stamp: Any) -> float:
    """A message stamp in seconds."""
    return float(stamp.sec) + float(stamp.nanosec) * 1e-9


def stamp_ns(stamp: Any) -> int:
    """A message stamp in nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


#: the camera's per-frame info (header = the image's): "this frame was taken"
CAMERA_INFO_TOPIC = "/camera/camera_info"


class Inputs:
    """The latest centroids, frame stamps and joint readings, subscribed on `side`."""

    def __init__(self, owner: Node, side: Node) -> None:
        self._cond = threading.Condition()
        self._centroids: deque[Centroid] = deque(maxlen=64)
        self._centroid_wall: deque[tuple[int, int]] = deque(maxlen=64)  # stamp, node ns
        self._frames: deque[tuple[int, int]] = deque(maxlen=64)  # stamp, node ns at arrival
        self.centroid_count = 0
        self.frame_count = 0
        self._last_centroid_wall = math.nan
        self._clock = owner.get_clock()
        side.create_subscription(
            CameraInfo,
            CAMERA_INFO_TOPIC,
            guard_subscription(owner, "camera_info", self._on_frame),
            20,
        )
        self._joint_lock = threading.Lock()
        self._joints: Joints | None = None
        side.create_subscription(
            Centroid, "/xyt/centroid", guard_subscription(owner, "centroid", self._on_centroid), 20
        )
        side.create_subscription(
            JointState,
            "/xyt/joint_states",
            guard_subscription(owner, "joint_states", self._on_joints),
            10,
        )

    def _on_frame(self, msg: CameraInfo) -> None:
        now = self._clock.now().nanoseconds
        with self._cond:
            self._frames.append((stamp_ns(msg.header.stamp), now))
            self.frame_count += 1
            self._cond.notify_all()

    def _on_centroid(self, msg: Centroid) -> None:
        now = self._clock.now().nanoseconds
        with self._cond:
            self._centroids.append(msg)
            self._centroid_wall.append((stamp_ns(msg.header.stamp), now))
            self.centroid_count += 1
            self._last_centroid_wall = time.monotonic()
            self._cond.notify_all()

    def _on_joints(self, msg: JointState) -> None:
        try:
            index = {n: i for i, n in enumerate(msg.name)}
            q = [msg.position[index[n]] for n in JOINT_NAMES]
        except (KeyError, IndexError):
            return
        with self._joint_lock:
            self._joints = Joints(*q)

    def last_centroid(self) -> Centroid | None:
        """The newest centroid, if any."""
        with self._cond:
            return self._centroids[-1] if self._centroids else None

    def latest_joints(self) -> Joints | None:
        """The newest joint readings, None before the driver published."""
        with self._joint_lock:
            return self._joints

    def current_joints(self) -> Joints:
        """The latest joint readings (MoveFailed when the driver never published)."""
        joints = self.latest_joints()
        if joints is None:
            raise MoveFailed("no joint states from the driver on /xyt/joint_states")
        return joints

    def arrival_ns(self, frame_ns: int) -> tuple[int | None, int | None]:
        """(CameraInfo, centroid) arrival [ns, node clock] of the frame stamped `frame_ns`."""
        with self._cond:
            info = next((t for s, t in self._frames if s == frame_ns), None)
            cent = next((t for s, t in self._centroid_wall if s == frame_ns), None)
        return info, cent

    def wait_frame(
        self, after_ns: int, timeout: float, cancelled: Callable[[], bool] = lambda: False
    ) -> int:
        """The stamp [ns] of the first frame taken after `after_ns` (its CameraInfo)."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                for stamp, _ in self._frames:
                    if stamp > after_ns:
                        return stamp
                if cancelled():
                    raise Cancelled("cancelled while waiting for a camera frame")
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    break
                self._cond.wait(min(remaining, 0.05))
        raise VisionTimeout(
            f"no camera frame ({CAMERA_INFO_TOPIC}) taken after the stages settled within "
            f"{timeout:g} s: {self._camera_silence()}"
        )

    def _camera_silence(self) -> str:
        """Why no frame came, for a person: never any, or how long since the last one (a
        camera node reconnecting after an unplug is silent for its back-off; a gap shorter
        than ``vision_timeout`` is ridden through by the waits)."""
        with self._cond:
            last = self._frames[-1][1] if self._frames else None
            count = self.frame_count
        if last is None:
            return "no frame has come since the node started: is the camera publishing?"
        gap = (self._clock.now().nanoseconds - last) * 1e-9
        return (
            f"the camera stopped publishing {gap:.1f} s ago after {count} frame(s) "
            "(unplugged or stalled? camera_node reconnects with back-off; see /diagnostics)"
        )

    def wait_centroid(
        self,
        after_ns: int,
        timeout: float,
        cancelled: Callable[[], bool] = lambda: False,
        exact: bool = False,
    ) -> Centroid | None:
        """The first centroid of a frame stamped after `after_ns` (node clock).

        exact: the centroid of the frame stamped `after_ns` itself; None once a later
        frame's centroid came instead (the vision node dropped that frame).
        """
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                for msg in self._centroids:
                    stamp = stamp_ns(msg.header.stamp)
                    if exact and stamp == after_ns:
                        return msg
                    if stamp > after_ns:
                        return None if exact else msg
                if cancelled():
                    raise Cancelled("cancelled while waiting for a camera frame")
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    break
                self._cond.wait(min(remaining, 0.05))
            last = self._last_centroid_wall
        if math.isnan(last):
            since = "no centroid received at all"
        else:
            since = f"last centroid received {time.monotonic() - last:.1f} s ago"
        raise VisionTimeout(
            f"no centroid from a frame taken after the stages settled within {timeout:g} s "
            f"({since}): is the vision node running and the camera publishing?"
        )


class Driver:
    """The driver's action and services, as calibration_node uses them."""

    def __init__(self, node: Node, group: Any, timeout: Callable[[], float]) -> None:
        self.node = node
        self.timeout = timeout  # [s] service_timeout, read when used
        self.move_client = SafeActionClient(
            node, MoveJoints, "/xyt/move_joints", callback_group=group
        )
        self.stop_client = create_client(node, Trigger, "/xyt/stop", callback_group=group)
        self.info_client = create_client(
            node, GetControllerInfo, "/xyt/controller_info", callback_group=group
        )
        self.known_limits: JointLimits | None = None

    def _call(self, client: Any, request: Any, what: str) -> Any:
        """A driver service call (a stop or a query: safe to repeat if an answer is lost)."""
        timeout = self.timeout()
        try:
            return requests.call_service(
                client,
                request,
                timeout=timeout,
                what=what,
                resend_after=min(requests.RESEND_AFTER, timeout / 2),
            )
        except requests.RequestTimeout as exc:
            raise MoveFailed(str(exc)) from exc

    def stop_stages(self) -> None:
        """Stop the stages (driver's /xyt/stop); failures are logged, not raised."""
        try:
            response = self._call(self.stop_client, Trigger.Request(), "/xyt/stop")
            if not response.success:
                self.node.get_logger().warning(f"/xyt/stop refused: {response.message}")
        except (MoveFailed, RuntimeError) as exc:
            self.node.get_logger().error(f"could not stop the stages: {exc}")

    def limits(self) -> JointLimits | None:
        """The driver's soft limits (asked once), None if it does not say."""
        if self.known_limits is None:
            try:
                info = self._call(
                    self.info_client, GetControllerInfo.Request(), "/xyt/controller_info"
                )
                lo, hi = list(info.lower_limits), list(info.upper_limits)
                if len(lo) == 3 and len(hi) == 3:
                    self.known_limits = JointLimits(lo[0], hi[0], lo[1], hi[1], lo[2], hi[2])
            except (MoveFailed, ValueError) as exc:
                self.node.get_logger().warning(f"joint limits unknown: {exc}")
        return self.known_limits


class ShuttingDown(ProcedureError):
    """The node is stopping (SIGINT / SIGTERM) while a sequence runs."""


class RosRig:
    """`rig.PipelinedRig` and `rig.BenchClock` on the graph: MoveJoints goals and
    settled-frame centroids (``xyt_core.protocol.rig``).

    `p` is the node's parameter dict (read when used: move_timeout, vision_timeout,
    service_timeout, settle_margin, frames_per_sample, pipeline). A frame counts when
    stamped after the last move's ``settled_at`` (+ settle_margin); a driver that leaves
    it 0, or a stamp before the goal was sent (another clock), falls back to when the
    result arrived. `bench_span_s()`: node-clock seconds from the first move's goal
    to the last frame used (the bench time a design's `BenchTiming` predicts), from
    `start_joints` (the readings when the first goal went out). `latency`: where each
    pose's time went (node clock; `LatencyLog`).

    Pipelining (`pipeline`, `capture`, `resolve`: `rig.PipelinedRig`) is on when the
    parameter says so and the camera has published a CameraInfo (else the sequential
    `measure`): a camera without ``/camera/camera_info`` keeps today's path.
    """

    def __init__(
        self,
        node: Node,
        driver: Driver,
        inputs: Inputs,
        p: dict[str, Any],
        goal_handle: Any = None,
        stopping: Callable[[], str] = lambda: "",
    ) -> None:
        self.node = node
        self.stopping = stopping  # non-empty: the node is shutting down, and why
        self.driver = driver
        self.inputs = inputs
        self.p = p
        self.goal_handle = goal_handle
        self.settled_ns: int | None = None
        self.last_joints: Joints | None = None
        self.frames_used = 0
        self.moves = 0
        self.first_move_ns: int | None = None
        self.last_frame_ns: int | None = None
        self.latency = LatencyLog()
        self.start_joints: Joints | None = None  # where the stages were at the first move
        self._returned_ns: int | None = None  # when the last move / frame wait returned

    def _now_ns(self) -> int:
        return self.node.get_clock().now().nanoseconds

    @property
    def pipeline(self) -> bool:
        """Capture ahead of the centroid: the `pipeline` parameter and a camera_info seen."""
        return bool(self.p.get("pipeline", False)) and self.inputs.frame_count > 0

    def bench_span_s(self) -> float:
        """[s, node clock] first move sent to last frame used (NaN before both)."""
        if self.first_move_ns is None or self.last_frame_ns is None:
            return math.nan
        return (self.last_frame_ns - self.first_move_ns) * 1e-9

    def cancelled(self) -> bool:
        """Whether the goal's cancel was requested; ShuttingDown (a ProcedureError: the goal
        ends aborted, its samples kept) once the node is stopping. Every wait of the rig and
        of the procedures asks this, so a signal ends a sequence within one poll."""
        reason = self.stopping()
        if reason:
            raise ShuttingDown(reason)
        return self.goal_handle is not None and self.goal_handle.is_cancel_requested

    def _wait(
        self,
        future: Future | Any,
        timeout: float,
        what: str,
        alive: Callable[[], bool] | None = None,
        result_of: Any = None,
    ) -> Any:
        """Wait for an rclpy future (`requests.wait_future`), or with `result_of` (a goal
        handle) for its result (`requests.wait_result`: a lost result response is asked
        for again); Cancelled on cancel, None on timeout.

        `alive` (e.g. the driver's action server still being there) is checked once
        a second; three failed checks in a row end the wait with MoveFailed.
        """
        checks = {"next": time.monotonic() + 1.0, "missing": 0}

        def abort() -> str | None:
            if self.cancelled():
                raise Cancelled(f"cancelled while waiting for {what}")
            if not rclpy.ok(context=self.node.context):
                raise ProcedureError(f"shutting down while waiting for {what}")
            now = time.monotonic()
            if alive is not None and now > checks["next"]:
                checks["next"] = now + 1.0
                checks["missing"] = 0 if alive() else checks["missing"] + 1
                if checks["missing"] >= 3:
                    raise MoveFailed(f"the driver went away while waiting for {what}")
            return None

        try:
            if result_of is not None:
                return requests.wait_result(result_of, timeout, what, abort=abort)
            return requests.wait_future(future, timeout, what, abort=abort)
        except requests.RequestTimeout:
            return None

    def move(self, x: float, y: float, theta: float) -> Joints:
        where = f"({x * 1e6:.2f} um, {y * 1e6:.2f} um, {math.degrees(theta):.3f} deg)"
        if not all(math.isfinite(v) for v in (x, y, theta)):
            raise MoveFailed(f"refusing a non-finite move target {where}")
        client, p = self.driver.move_client, self.p
        if not client.wait_for_server(timeout_sec=p["service_timeout"]):
            raise MoveFailed("the driver's /xyt/move_joints action is not available")
        goal = MoveJoints.Goal(x=float(x), y=float(y), theta=float(theta), timeout=0.0)
        sent_ns = self._now_ns()
        if self.first_move_ns is None:
            self.first_move_ns = sent_ns
            self.start_joints = self.inputs.latest_joints()
        if self._returned_ns is not None:
            self.latency.add("idle before goal", (sent_ns - self._returned_ns) * 1e-9)
        handle = self._wait(client.send_goal_async(goal), p["service_timeout"], "the driver")
        if handle is None:
            raise MoveFailed(f"the driver did not answer the move goal to {where}")
        if not handle.accepted:
            raise MoveFailed(f"the driver rejected the move to {where}")
        try:
            response = self._wait(
                None,
                p["move_timeout"],
                f"the move to {where}",
                alive=client.server_is_ready,
                result_of=handle,
            )
        except Cancelled:
            handle.cancel_goal_async()
            self.driver.stop_stages()
            raise
        if response is None:
            handle.cancel_goal_async()
            self.driver.stop_stages()
            raise MoveFailed(f"the move to {where} did not finish within {p['move_timeout']:g} s")
        result = response.result
        if response.status != GoalStatus.STATUS_SUCCEEDED:
            verb = {GoalStatus.STATUS_ABORTED: "aborted", GoalStatus.STATUS_CANCELED: "cancelled"}
            code = f" (error code {result.error_code})" if result.error_code else ""
            raise MoveFailed(
                f"the driver {verb.get(response.status, 'did not complete')} the move to "
                f"{where}: {result.message or 'no reason given'}{code}"
            )
        self.moves += 1
        arrived_ns = self._now_ns()
        settled_ns = stamp_ns(result.settled_at)
        if settled_ns < sent_ns:  # not filled in, or on another clock: when the result came
            settled_ns = arrived_ns
        self.latency.add("goal to settled", (settled_ns - sent_ns) * 1e-9)
        self.latency.add("settled to result", (arrived_ns - settled_ns) * 1e-9)
        self.settled_ns = settled_ns
        self.last_joints = Joints(result.x, result.y, result.theta)
        self._returned_ns = arrived_ns
        return self.last_joints

    def _frame_latency(self, frame_ns: int, first: bool) -> None:
        """Log a used frame's stamp and arrivals relative to the settle (node clock)."""
        if first and self.settled_ns is not None:
            self.latency.add("settled to frame", (frame_ns - self.settled_ns) * 1e-9)
        info, centroid = self.inputs.arrival_ns(frame_ns)
        if info is not None:
            self.latency.add("frame to camera_info", (info - frame_ns) * 1e-9)
        if centroid is not None:
            self.latency.add("frame to centroid", (centroid - frame_ns) * 1e-9)

    def _frames_after(self) -> int:
        """[ns] a frame must be stamped after this: the last settle (+ settle_margin, now
        before any move) and the last frame used (a second measure takes a new frame)."""
        after = self.settled_ns if self.settled_ns is not None else self._now_ns()
        after += int(self.p["settle_margin"] * 1e9)
        return max(after, self.last_frame_ns or 0)

    def capture(self) -> PendingSample:
        """Wait until the pose's frames are taken (their CameraInfo); no centroid yet."""
        after = self._frames_after()
        stamps = []
        for _ in range(int(self.p["frames_per_sample"])):
            after = self.inputs.wait_frame(after, self.p["vision_timeout"], self.cancelled)
            if not stamps and self.settled_ns is not None:
                self.latency.add("settled to frame", (after - self.settled_ns) * 1e-9)
            stamps.append(after)
            self.frames_used += 1
            self.last_frame_ns = after
        self._returned_ns = self._now_ns()
        joints = self.last_joints or self.inputs.current_joints()
        return PendingSample(tuple(stamps), joints)

    def resolve(self, pending: PendingSample) -> tuple[CentroidSample, Joints]:
        """The centroid of the captured frames, matched by stamp (averaged if several).

        A frame the vision node dropped (a later frame's centroid came instead) gives a
        not-found sample: the procedure measures that pose again.
        """
        samples = []
        for frame_ns in pending.stamps_ns:
            msg = self.inputs.wait_centroid(
                frame_ns, self.p["vision_timeout"], self.cancelled, exact=True
            )
            self._frame_latency(frame_ns, False)  # (settled to frame: logged by capture)
            if msg is None:
                reason = "the vision node dropped the frame"
                return CentroidSample(False, math.nan, math.nan, frame_ns * 1e-9, reason), (
                    pending.joints
                )
            samples.append(msg)
        return _combined(samples), pending.joints

    def measure(self) -> tuple[CentroidSample, Joints]:
        after = self._frames_after()
        samples = []
        for _ in range(int(self.p["frames_per_sample"])):
            msg = self.inputs.wait_centroid(after, self.p["vision_timeout"], self.cancelled)
            after = stamp_ns(msg.header.stamp)
            self._frame_latency(after, not samples)
            samples.append(msg)
            self.frames_used += 1
            self.last_frame_ns = after
            if not msg.found:
                break
        self._returned_ns = self._now_ns()
        joints = self.last_joints or self.inputs.current_joints()
        return _combined(samples), joints


def _combined(samples: list[Centroid]) -> CentroidSample:
    """One sample of a pose's centroids: their mean when all found, else not found."""
    last = samples[-1]
    if all(m.found for m in samples):
        u = float(np.mean([m.u for m in samples]))
        v = float(np.mean([m.v for m in samples]))
        return CentroidSample(True, u, v, stamp_s(last.header.stamp))
    bad = next(m for m in samples if not m.found)
    return CentroidSample(False, math.nan, math.nan, stamp_s(last.header.stamp), bad.reason)
