"""A replayed session bag drives calibration_node's rig on its pipelined path, as the live
camera did: the bag carries each frame's ``/camera/camera_info``.

The live session is a camera and vision node at 7.5 frames/s (a CameraInfo with each
frame's header, as the cameras publish it, then its centroid) and the calibration's
Measurements, recorded by `SessionRecorder` with its default topics (calibration_node's
session bags). The replay (`SessionPlayer`) feeds a fresh `calibration_io.Inputs`; a
`RosRig` whose moves settle where the recording says runs the classical collection on it.
Only the pipelined path captures a pose's frame (its camera_info) and moves on to the next
pose before it resolves the pose's centroid: the order of the rig's calls shows it.
"""

from __future__ import annotations

import threading

import pytest

rclpy = pytest.importorskip("rclpy")

from rclpy.node import Node  # noqa: E402
from rclpy.qos import QoSProfile  # noqa: E402
from sensor_msgs.msg import CameraInfo, Image  # noqa: E402
from xyt_bags.bag_reader import BagReader  # noqa: E402
from xyt_bags.record_session import DEFAULT_TOPICS, SessionRecorder  # noqa: E402
from xyt_bags.replay_session import SessionPlayer  # noqa: E402
from xyt_calibration.calibration_io import Inputs, RosRig, stamp_ns  # noqa: E402
from xyt_core.protocol.procedures import collect_classical  # noqa: E402
from xyt_core.protocol.rig import Joints, Recorder, pipelined  # noqa: E402
from xyt_core.protocol.sequences import JointPose  # noqa: E402
from xyt_interfaces.msg import Centroid, Measurement  # noqa: E402
from xyt_testing.ros import wait_for  # noqa: E402
from xyt_vision.frame_info import CAMERA_INFO_QOS, CAMERA_INFO_TOPIC, frame_info  # noqa: E402

pytestmark = pytest.mark.ros

FRAME_NS = 133_333_333  # 7.5 frames/s
T0_NS = 1_000 * 1_000_000_000  # the session's first frame [ns]
FRAMES = 30
MEASURED = list(range(3, FRAMES - 1, 2))  # a move, then the first frame after it settled
RELIABLE = QoSProfile(depth=100)
#: RosRig's parameters (calibration_node's names)
PARAMS = {"pipeline": True, "vision_timeout": 20.0, "settle_margin": 0.0, "frames_per_sample": 1}


def _stamp(msg, ns: int) -> None:
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(ns, 1_000_000_000)


def _frame(k: int) -> tuple[CameraInfo, Centroid]:
    image = Image(width=1024, height=768, encoding="mono8", step=1024)
    _stamp(image, T0_NS + k * FRAME_NS)
    image.header.frame_id = "camera"
    centroid = Centroid(found=True, u=400.0 + 3.25 * k, v=300.0 - 1.5 * k, reason="")
    centroid.header = image.header
    return frame_info(image), centroid


def _measurement(index: int, k: int, centroid: Centroid) -> Measurement:
    m = Measurement(sequence="classical", index=index, pose=index, cycle=0, has_centroid=True)
    m.header = centroid.header
    m.x, m.y, m.theta = 100e-6 + 10e-6 * index, 200e-6 - 5e-6 * index, 0.1 * (index % 3)
    m.u, m.v, m.servo_error = centroid.u, centroid.v, float("nan")
    return m


class ReplayRig(RosRig):
    """calibration_node's rig with the recording for stages: a move settles half a frame
    before its pose's recorded frame at the recorded joints; camera and vision node are the
    replay. `calls`: ("move" | "capture" | "resolve", pose) in order."""

    def __init__(self, node: Node, inputs: Inputs, recorded: list[Measurement]) -> None:
        super().__init__(node, None, inputs, PARAMS)
        self.recorded = {(m.x, m.y, m.theta): m for m in recorded}
        self.pose_of = {stamp_ns(m.header.stamp): m.pose for m in recorded}
        self.calls: list[tuple[str, int]] = []

    def move(self, x: float, y: float, theta: float) -> Joints:
        m = self.recorded[(x, y, theta)]
        self.settled_ns = stamp_ns(m.header.stamp) - FRAME_NS // 2
        self.last_joints = Joints(m.x, m.y, m.theta)
        self.calls.append(("move", m.pose))
        return self.last_joints

    def capture(self):
        pending = super().capture()
        self.calls.append(("capture", self.pose_of[pending.stamps_ns[0]]))
        return pending

    def resolve(self, pending):
        self.calls.append(("resolve", self.pose_of[pending.stamps_ns[0]]))
        return super().resolve(pending)


def _record_live_session(ros, path) -> list[Measurement]:
    """The live camera, vision node and calibration, recorded with the default topics."""
    pubs = {
        CAMERA_INFO_TOPIC: ros.node.create_publisher(
            CameraInfo, CAMERA_INFO_TOPIC, CAMERA_INFO_QOS
        ),
        "/xyt/centroid": ros.node.create_publisher(Centroid, "/xyt/centroid", RELIABLE),
        "/xyt_calibration/measurements": ros.node.create_publisher(
            Measurement, "/xyt_calibration/measurements", RELIABLE
        ),
    }
    rec_node = Node("session_recorder", context=ros.context)
    ros.executor.add_node(rec_node)
    measurements = []
    try:
        recorder = SessionRecorder(rec_node, path)
        recorder.start()
        wait_for(lambda: all(p.get_subscription_count() for p in pubs.values()), 30, "recorder")
        pace = threading.Event()
        for k in range(FRAMES):
            info, centroid = _frame(k)
            pubs[CAMERA_INFO_TOPIC].publish(info)
            pubs["/xyt/centroid"].publish(centroid)
            if k in MEASURED:
                m = _measurement(len(measurements), k, centroid)
                pubs["/xyt_calibration/measurements"].publish(m)
                measurements.append(m)
            pace.wait(0.05)  # the camera's pace (faster than 7.5 frames/s, in order)
        counts = {CAMERA_INFO_TOPIC: FRAMES, "/xyt/centroid": FRAMES,
                  "/xyt_calibration/measurements": len(measurements)}  # fmt: skip
        wait_for(
            lambda: all(recorder.report().topics[t].written == n for t, n in counts.items()),
            30,
            "the session recorded",
        )
        report = recorder.stop()
        assert report.dropped == 0, report.summary()
    finally:
        for pub in pubs.values():
            ros.node.destroy_publisher(pub)  # the live graph is gone: only the replay publishes
        ros.executor.remove_node(rec_node)
        rec_node.destroy_node()
    return measurements


def test_a_replayed_session_bag_runs_pipelined(ros, tmp_path):
    assert CAMERA_INFO_TOPIC in DEFAULT_TOPICS  # calibration_node's session bags carry it
    path = tmp_path / "session"
    recorded = _record_live_session(ros, path)
    with BagReader(path) as reader:
        assert reader.topics[CAMERA_INFO_TOPIC].message_count == FRAMES
        infos = [stamp_ns(m.message.header.stamp) for m in reader.messages([CAMERA_INFO_TOPIC])]
    assert {stamp_ns(m.header.stamp) for m in recorded} <= set(infos)

    owner = Node("replayed_calibration", context=ros.context)
    side = Node("replayed_calibration_io", context=ros.context)
    for node in (owner, side):
        ros.executor.add_node(node)
    player_node = Node("player", context=ros.context)
    stop = threading.Event()
    thread = None
    try:
        inputs = Inputs(owner, side)
        rig = ReplayRig(owner, inputs, recorded)
        assert not pipelined(rig)  # no camera_info yet: the sequential path
        topics = [CAMERA_INFO_TOPIC, "/xyt/centroid"]
        with SessionPlayer(player_node, path, topics=topics) as player:
            assert player.wait_for_subscribers(60)
            thread = threading.Thread(target=player.play, args=(stop,))
            thread.start()
            wait_for(lambda: inputs.frame_count > 0, 30, "the replay's first camera_info")
            assert pipelined(rig)  # the gate calibration_node's procedures go by
            poses = [JointPose(m.x, m.y, m.theta, pose=m.pose) for m in recorded]
            rows: list[dict] = []
            got = collect_classical(rig, poses, Recorder("classical", rows.append))
            thread.join(60)
    finally:
        stop.set()
        if thread is not None:
            thread.join(30)
        for node in (owner, side, player_node):
            if node is not player_node:
                ros.executor.remove_node(node)
            node.destroy_node()
    # the live session's measurements, each from its own frame, matched by stamp
    assert got.u == [m.u for m in recorded] and got.v == [m.v for m in recorded]
    stamps = [stamp_ns(m.header.stamp) * 1e-9 for m in recorded]
    assert [r["stamp"] for r in rows] == pytest.approx(stamps, abs=1e-9)
    # pipelined: each pose's frame was captured (its camera_info), then the next pose's
    # move went out and its frame was captured, and only then was the pose resolved
    n = len(recorded)
    want = [("move", 0), ("capture", 0)]
    for k in range(1, n):
        want += [("move", k), ("capture", k), ("resolve", k - 1)]
    assert rig.calls == want + [("resolve", n - 1)]
    assert rig.latency.summary()["frame to camera_info"][2] == n
