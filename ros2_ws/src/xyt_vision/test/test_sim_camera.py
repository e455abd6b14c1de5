"""sim_camera as its own process on simulated time: rate, stamps, content, truth parameters."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest

pytest.importorskip("xyt_interfaces", reason="needs the built workspace (scripts/setup.sh)")

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import PointStamped  # noqa: E402
from rcl_interfaces.srv import GetParameters  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import Image  # noqa: E402
from xyt_core.model.kinematics import image_to_robot, robot_to_image
from xyt_core.model.paper import PAPER_CAMERA
from xyt_testing.ros import NodeProcess, WaitTimeout, wait_for  # noqa: E402
from xyt_vision.centroid import find_sphere  # noqa: E402
from xyt_vision.image_convert import image_to_array  # noqa: E402

pytestmark = pytest.mark.ros

TIP_TOPIC = "/xyt/sim/ground_truth/tool_tip"
STEP_NS = 10_000_000  # the test's simulated clock advances 10 ms per tick
FRAME_NS = round(1e9 / 7.5)
RELIABLE = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)


def _ns(stamp):
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def _stamp(msg, ns):
    msg.sec, msg.nanosec = divmod(ns, 1_000_000_000)


def _tip_path(ns):
    """Robot-frame tool tip [m] whose image moves 20 px/s right and 10 px/s down."""
    t = ns * 1e-9
    return image_to_robot(np.array([400.0 + 20.0 * t, 380.0 + 10.0 * t]), PAPER_CAMERA)


class SimClock:
    """Drives /clock in 10 ms steps and the tool tip LEAD steps ahead of it.

    Near the instant the camera owes its next frame the clock advances only one step per
    0.2 s until that frame has arrived (and it stops at the given instants until the
    camera's diagnostics came), so a loaded machine cannot make the node skip a period.
    Until the first frame (DDS discovery of the topics) it only paces.
    """

    LEAD = 5

    def __init__(self, ros, frames, diags):
        self.clock_pub = ros.node.create_publisher(Clock, "/clock", 10)
        self.tip_pub = ros.node.create_publisher(PointStamped, TIP_TOPIC, 10)
        self.tips: dict[int, np.ndarray] = {}
        self.frames, self.diags = frames, diags
        self.now_ns = 0

    def _publish(self):
        for ahead in range(self.LEAD + 1):
            t = self.now_ns + ahead * STEP_NS
            if t not in self.tips or ahead == self.LEAD:
                p = _tip_path(t)
                tip = PointStamped()
                _stamp(tip.header.stamp, t)
                tip.header.frame_id = "xyt_robot"
                tip.point.x, tip.point.y = float(p[0]), float(p[1])
                self.tips[t] = p
                self.tip_pub.publish(tip)
        msg = Clock()
        _stamp(msg.clock, self.now_ns)
        self.clock_pub.publish(msg)

    def _hold(self, predicate, what, timeout=60.0):
        """Re-publish the current instant until predicate() holds."""

        def done():
            if predicate():
                return True
            self._publish()
            threading.Event().wait(0.02)
            return predicate()

        wait_for(done, timeout, what)

    def _newest(self):
        return _ns(self.frames[-1].header.stamp) if self.frames else None

    def run(self, until_ns, diag_at_ns):
        deadline = time.monotonic() + 120.0
        hold_at = None  # from here on the next frame is due (known after the first frame)
        last = None  # stamp of the newest frame
        while self.now_ns < until_ns:
            assert time.monotonic() < deadline, f"sim clock stuck at {self.now_ns} ns"
            newest = self._newest()
            if newest != last:
                last = newest
                hold_at = math.ceil((last + FRAME_NS) / STEP_NS) * STEP_NS - 2 * STEP_NS
            elif hold_at is not None and self.now_ns >= hold_at:
                # the next frame is near: advance one step per 0.2 s until it has come, so
                # a slow node sees every instant around its (rcl-phased) due time
                t_end = time.monotonic() + 0.2
                while time.monotonic() < t_end and self._newest() == last:
                    threading.Event().wait(0.01)
                if self._newest() != last:
                    continue
            self.now_ns += STEP_NS
            self._publish()
            if last is None:
                threading.Event().wait(0.005)  # pace while DDS discovery completes
            if self.now_ns in diag_at_ns:
                at = self.now_ns
                self._hold(lambda at=at: _camera_status(self.diags, at), f"diagnostics at {at}")


def _camera_status(diags, at_ns):
    """The status the 1 Hz timer published for the instant at_ns (stamped at or just after)."""
    for arr in diags:
        if at_ns <= _ns(arr.header.stamp) < at_ns + 5 * STEP_NS:
            for s in arr.status:
                if s.name == "sim_camera: images":
                    return {kv.key: kv.value for kv in s.values}
    return None


def test_frames_at_the_frame_rate_of_simulated_time_with_the_tool_tip_stamps(ros):
    proc = NodeProcess("xyt_vision", "sim_camera", params={"use_sim_time": True, "seed": 7})
    try:
        frames = ros.collect(Image, "/camera/image_raw", RELIABLE)
        diags = ros.collect(DiagnosticArray, "/diagnostics", 50)
        clock = SimClock(ros, frames=frames, diags=diags)
        wait_for(
            lambda: (
                clock.clock_pub.get_subscription_count() > 0
                and clock.tip_pub.get_subscription_count() > 0
            ),
            60,
            "sim_camera's subscriptions",
        )
        names = ["scale", "zeta", "u0", "v0", "frame_rate"]
        resp = ros.call(
            GetParameters, "/sim_camera/get_parameters", GetParameters.Request(names=names)
        )
        truth = dict(zip(names, (v.double_value for v in resp.values), strict=True))
        assert truth == pytest.approx(
            {
                "scale": PAPER_CAMERA.scale,
                "zeta": PAPER_CAMERA.zeta,
                "u0": PAPER_CAMERA.u0,
                "v0": PAPER_CAMERA.v0,
                "frame_rate": 7.5,
            }
        )
        clock.run(until_ns=3_100_000_000, diag_at_ns={3_000_000_000})
        stamps = [_ns(f.header.stamp) for f in frames]
        # one frame per 1 / 7.5 s of simulated time, none missed: each shows the newest
        # sample stamped at or before the node's clock when its timer fired. The first
        # simulated second is the warm-up (discovery; on a loaded machine the clock was not
        # yet held for the node).
        steady = [st for st in stamps if st >= 1_000_000_000]
        gaps = np.diff(steady)
        assert np.all(np.abs(gaps - FRAME_NS) <= 2 * STEP_NS), stamps
        span = steady[-1] - steady[0]
        assert abs(span - (len(steady) - 1) * FRAME_NS) <= 2 * STEP_NS  # no period skipped
        assert len(steady) >= 12  # 2.1 s of steady frames
        assert all(st in clock.tips for st in stamps)
        at3 = _camera_status(diags, 3_000_000_000)
        assert float(at3["frame_rate_hz"]) == pytest.approx(7.5, abs=1.0)
        assert float(at3["target_rate_hz"]) == 7.5
        published_by_3s = sum(st <= 3_000_000_000 for st in stamps)
        assert abs(int(at3["frames_published"]) - published_by_3s) <= 1
        # each frame shows the sphere where that sample projects (eq. 8)
        for f in frames[::4]:
            assert (f.encoding, f.width, f.height, f.header.frame_id) == (
                "mono8",
                1024,
                768,
                "camera",
            )
            image = image_to_array(f.height, f.width, f.encoding, f.step, f.data, f.is_bigendian)
            d = find_sphere(image)
            u, v = robot_to_image(clock.tips[_ns(f.header.stamp)], PAPER_CAMERA)
            assert d.found, d.reason
            assert abs(d.u - u) < 0.03 and abs(d.v - v) < 0.03
    finally:
        assert proc.stop() in (0, -2, 130), proc.output()


def test_second_particle_and_dust_parameters_reach_the_image(ros):
    proc = NodeProcess(
        "xyt_vision",
        "sim_camera",
        params={
            "frame_rate": 20.0,
            "second_particle": [150.0, 150.0],
            "dust": [600.0, 600.0, 5.0, 0.8],
            "photon_noise": False,
            "read_noise_e": 0.0,
        },
    )
    try:
        tip_pub = ros.node.create_publisher(PointStamped, TIP_TOPIC, 10)
        tip = PointStamped()
        p = image_to_robot(np.array([500.0, 400.0]), PAPER_CAMERA)
        tip.point.x, tip.point.y = float(p[0]), float(p[1])
        tip.header.stamp.sec = 42

        def frame():
            tip_pub.publish(tip)
            return ros.wait_for_message(
                Image, "/camera/image_raw", lambda m: m.header.stamp.sec == 42, 2.0, RELIABLE
            )

        def got():
            try:
                return frame()
            except WaitTimeout:
                return None

        f = wait_for(got, 60, "a frame of the tool tip")
        image = image_to_array(f.height, f.width, f.encoding, f.step, f.data, f.is_bigendian)
        assert find_sphere(image).reason == "2 blobs"
        assert image[600, 600] < 0.5 * image[600, 640]  # the dust speck
        assert find_sphere(image, roi=(300, 200, 400, 400)).found
    finally:
        assert proc.stop() in (0, -2, 130), proc.output()


@pytest.mark.parametrize(
    "params,message",
    [
        ({"dust": [1.0, 2.0, 3.0]}, "dust must hold groups of 4 numbers"),
        ({"second_particle": [1.0]}, "second_particle must be [] or [u, v]"),
        ({"frame_rate": 0.0}, "frame_rate must be > 0"),
        ({"blur_sigma_px": -1.0}, "blur_sigma_px must be >= 0"),
    ],
)
def test_bad_parameters_end_start_up_with_the_reason(params, message):
    proc = NodeProcess("xyt_vision", "sim_camera", params=params)
    try:
        assert proc.wait(60) == 2
        assert message in proc.output()
    finally:
        proc.stop()


def test_an_aoi_requested_through_the_parameters_crops_the_frames(ros):
    from sensor_msgs.msg import CameraInfo
    from xyt_vision.aoi_request import FULL_FRAME, request_aoi, request_aoi_around
    from xyt_vision.camera_backend import Aoi

    proc = NodeProcess("xyt_vision", "sim_camera", params={"frame_rate": 10.0})
    try:
        tip_pub = ros.node.create_publisher(PointStamped, TIP_TOPIC, 10)
        images = ros.collect(Image, "/camera/image_raw", RELIABLE)
        infos = ros.collect(CameraInfo, "/camera/camera_info", RELIABLE)
        tip = PointStamped()
        p = image_to_robot(np.array([500.0, 400.0]), PAPER_CAMERA)
        tip.point.x, tip.point.y = float(p[0]), float(p[1])

        def feeding():
            tip_pub.publish(tip)
            return bool(infos)

        wait_for(feeding, 60, "frames of the tool tip")
        aoi, reason = request_aoi_around(ros.node, "/sim_camera", 500.0, 400.0)
        assert reason is None and aoi == Aoi(300, 240, 400, 320)

        def cropped():
            tip_pub.publish(tip)
            return [i for i in infos if i.roi.width == 400] and images[-1].width == 400

        wait_for(cropped, 60, "frames of the AOI")
        info = next(i for i in reversed(infos) if i.roi.width == 400)
        assert (info.roi.x_offset, info.roi.y_offset, info.width, info.height) == (
            300,
            240,
            400,
            320,
        )
        frame = images[-1]
        image = image_to_array(frame.height, frame.width, frame.encoding, frame.step, frame.data)
        d = find_sphere(image)
        assert d.found and (d.u + 300, d.v + 240) == pytest.approx((500.0, 400.0), abs=0.05)
        reason = request_aoi(ros.node, "/sim_camera", Aoi(900, 0, 400, 100))
        assert reason and "aoi_" in reason and "exceeds the sensor" in reason
        assert request_aoi(ros.node, "/sim_camera", FULL_FRAME) is None
        wait_for(lambda: feeding() and images[-1].width == 1024, 60, "full frames again")
    finally:
        assert proc.stop() in (0, -2, 130), proc.output()
