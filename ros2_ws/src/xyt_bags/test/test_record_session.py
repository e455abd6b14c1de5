"""Recording through real DDS: raw bytes a strict independent reader decodes; drops reported."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402
from rosbags.highlevel import AnyReader  # noqa: E402
from rosbags.interfaces import QosDurability, QosHistory, QosReliability  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402
from sensor_msgs.msg import Image, JointState  # noqa: E402
from xyt_bags.bag_reader import BagReader  # noqa: E402
from xyt_bags.bag_typestore import session_typestore  # noqa: E402
from xyt_bags.record_session import DEFAULT_TOPICS, SessionRecorder  # noqa: E402
from xyt_interfaces.msg import Calibration, Centroid, Measurement  # noqa: E402
from xyt_testing.ros import NodeProcess, wait_for  # noqa: E402

pytestmark = pytest.mark.ros

LATCHED = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
RELIABLE = QoSProfile(depth=50)
SENSOR = QoSProfile(depth=5, reliability=ReliabilityPolicy.BEST_EFFORT)


def joint_states() -> list[JointState]:
    """Shapes that stress CDR alignment: empty double sequences next to full ones."""
    out = []
    for pos, vel, eff in [
        ([1.5e-3, -2e-4, 0.7], [], []),
        ([1.0], [], [2.0]),
        ([], [], []),
        ([math.nan, 1.0, 2.0], [0.1, 0.2, 0.3], [0.0]),
    ]:
        m = JointState()
        m.header.stamp.sec, m.header.stamp.nanosec = 12, 345
        m.header.frame_id = "stage"
        m.name = ["stage_x_joint", "stage_y_joint", "stage_theta_joint"][: max(1, len(pos))]
        m.position, m.velocity, m.effort = pos, vel, eff
        out.append(m)
    return out


def measurement(i: int) -> Measurement:
    m = Measurement()
    m.header.stamp.sec = 1_700_000_000 + i
    m.sequence = "self"
    m.index, m.pose = i, i
    m.x, m.y, m.theta = 1e-4 * i, -2e-4 * i, 0.0872664626 * i
    m.has_centroid = i % 3 != 0
    m.u, m.v = (511.5 + i, 383.5 - i) if m.has_centroid else (math.nan, math.nan)
    m.servo_error = 0.2 if m.has_centroid else math.nan
    return m


def calibration() -> Calibration:
    c = Calibration()
    c.method = "self"
    c.gamma, c.length, c.tau, c.scale = -0.0096, 86.9e-6, 4.31, 0.9379e-6
    c.zeta = c.u0 = c.v0 = math.nan
    c.parameter_names = ["gamma", "length", "tau"]
    c.std_dev = [1e-4, 2e-7, 3e-3]
    c.covariance = [float(v) for v in np.diag([1e-8, 4e-14, 9e-6]).ravel()]
    c.measurement_count = 72
    c.identifiability = "ok"
    return c


def image(seed: int) -> Image:
    rng = np.random.default_rng(seed)
    m = Image()
    m.height, m.width, m.encoding, m.step = 768, 1024, "mono8", 1024
    m.data = rng.integers(0, 256, size=768 * 1024, dtype=np.uint8).tobytes()
    return m


@pytest.fixture
def recorder_node(ros):
    node = Node("session_recorder_test", context=ros.context)
    ros.executor.add_node(node)
    yield node
    ros.executor.remove_node(node)
    node.destroy_node()


def test_recorded_bytes_decode_strictly_with_an_independent_reader(ros, recorder_node, tmp_path):
    pubs = {
        "/xyt/joint_states": ros.node.create_publisher(JointState, "/xyt/joint_states", RELIABLE),
        "/xyt/centroid": ros.node.create_publisher(Centroid, "/xyt/centroid", RELIABLE),
        "/xyt_calibration/measurements": ros.node.create_publisher(
            Measurement, "/xyt_calibration/measurements", RELIABLE
        ),
        "/xyt_calibration/calibration": ros.node.create_publisher(
            Calibration, "/xyt_calibration/calibration", LATCHED
        ),
        "/diagnostics": ros.node.create_publisher(DiagnosticArray, "/diagnostics", RELIABLE),
        "/camera/image_raw": ros.node.create_publisher(Image, "/camera/image_raw", SENSOR),
    }
    pubs["/xyt_calibration/calibration"].publish(calibration())  # before recording: latched
    path = tmp_path / "session"
    rec = SessionRecorder(recorder_node, path, images=True, custom_data={"xyt.note": "t"})
    rec.start()
    wait_for(lambda: all(p.get_subscription_count() for p in pubs.values()), 20, "recorder")
    sent = {
        "/xyt/joint_states": joint_states(),
        "/xyt_calibration/measurements": [measurement(i) for i in range(12)],
        "/xyt/centroid": [Centroid(found=True, u=1.25, v=2.5, reason="")],
    }
    diag = DiagnosticArray()
    diag.status = [
        DiagnosticStatus(name="stage", message="ok", values=[KeyValue(key="x", value="1")])
    ]
    sent["/diagnostics"] = [diag]
    for topic, msgs in sent.items():
        for m in msgs:
            pubs[topic].publish(m)
    for i in range(3):
        pubs["/camera/image_raw"].publish(image(i))
    counts = {t: len(m) for t, m in sent.items()} | {"/xyt_calibration/calibration": 1}
    wait_for(
        lambda: (
            all(rec.report().topics[t].written == n for t, n in counts.items())
            and rec.report().topics["/camera/image_raw"].written >= 1
        ),
        30,
        "messages recorded",
    )
    report = rec.stop()
    assert report.error == ""
    assert report.dropped == 0
    assert sum(s.trimmed for s in report.topics.values()) == 0  # rclpy raw bytes are exact
    assert set(rec.topics) == set(DEFAULT_TOPICS) | {"/camera/image_raw"}

    jazzy = get_typestore(Stores.ROS2_JAZZY)  # xyt types come from the bag's schemas
    got: dict[str, list] = {}
    raws: dict[str, list[bytes]] = {}
    with AnyReader([path], default_typestore=jazzy) as reader:
        for conn, _, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)  # strict: no stray bytes
            assert bytes(reader.typestore.serialize_cdr(msg, conn.msgtype)) == bytes(raw)
            got.setdefault(conn.topic, []).append(msg)
            raws.setdefault(conn.topic, []).append(bytes(raw))
    js = got["/xyt/joint_states"]
    assert [list(m.effort) for m in js] == [[], [2.0], [], [0.0]]
    assert js[0].header.frame_id == "stage" and js[0].header.stamp.nanosec == 345
    assert math.isnan(js[3].position[0])
    ms = got["/xyt_calibration/measurements"]
    assert [m.index for m in ms] == list(range(12))
    assert math.isnan(ms[0].u) and ms[1].u == 512.5
    (cal,) = got["/xyt_calibration/calibration"]
    assert cal.length == 86.9e-6 and list(cal.parameter_names) == ["gamma", "length", "tau"]
    assert got["/diagnostics"][0].status[0].values[0].value == "1"
    img = got["/camera/image_raw"][0]
    assert img.width == 1024 and bytes(img.data[:64]) == bytes(image(0).data[:64])

    # The serialisation note: serialize_message pads JointState with 8 garbage bytes
    # that strict readers refuse; the raw subscription hands over the exact message.
    store = session_typestore()
    padded = serialize_message(joint_states()[1])
    assert len(padded) == len(raws["/xyt/joint_states"][1]) + 8
    with pytest.raises(Exception, match="size mismatch"):
        store.deserialize_cdr(padded, "sensor_msgs/msg/JointState")

    with BagReader(path) as reader:  # metadata as ros2 bag record writes it
        topics = reader.topics
        assert topics["/xyt_calibration/calibration"].latched
        (offer,) = topics["/xyt_calibration/calibration"].qos
        assert offer.history == QosHistory.UNKNOWN and offer.depth == 0  # as the graph reports
        assert topics["/camera/image_raw"].qos[0].reliability == QosReliability.BEST_EFFORT
        assert topics["/xyt/joint_states"].qos[0].durability == QosDurability.VOLATILE
        for name, info in topics.items():
            assert info.type_hash == store.hash_rihs01(info.msgtype), name
        assert reader.custom_data["xyt.note"] == "t"
        assert reader.custom_data["xyt_calibration.recorder"].endswith("record_session")


def test_a_slow_writer_drops_images_not_measurements_and_says_so(
    ros, recorder_node, tmp_path, monkeypatch
):
    img_pub = ros.node.create_publisher(Image, "/camera/image_raw", RELIABLE)
    m_pub = ros.node.create_publisher(Measurement, "/xyt_calibration/measurements", RELIABLE)
    one = len(serialize_message(image(0)))
    rec = SessionRecorder(
        recorder_node,
        tmp_path / "b",
        topics=["/xyt_calibration/measurements"],
        images=True,
        max_queue_bytes=2 * one + 100,  # room for two images
    )
    gate = threading.Event()
    rec.start()
    writer = rec._writer
    real_write = writer.write_raw

    def slow_write(topic, data, stamp):
        gate.wait(30)  # the disk stalls
        real_write(topic, data, stamp)

    monkeypatch.setattr(writer, "write_raw", slow_write)
    wait_for(lambda: img_pub.get_subscription_count() and m_pub.get_subscription_count(), 20)
    for i in range(8):
        img_pub.publish(image(i))
    wait_for(lambda: rec.report().topics["/camera/image_raw"].received == 8, 30, "8 images")
    for i in range(20):  # the executor is not stalled: measurements still arrive
        m_pub.publish(measurement(i))
    wait_for(
        lambda: rec.report().topics["/xyt_calibration/measurements"].received == 20,
        30,
        "20 measurements",
    )
    gate.set()
    report = rec.stop()
    images = report.topics["/camera/image_raw"]
    assert images.written + images.dropped == images.received == 8
    assert images.dropped >= 8 - 3  # two queued + one in the writer's hands
    assert report.dropped == images.dropped
    assert report.topics["/xyt_calibration/measurements"].written == 20
    assert f"{images.dropped} dropped" in report.summary()
    with BagReader(tmp_path / "b") as reader:
        assert reader.topics["/camera/image_raw"].message_count == images.written
        assert reader.topics["/xyt_calibration/measurements"].message_count == 20


def test_record_session_executable(ros, tmp_path):
    path = tmp_path / "bag"
    pub = ros.node.create_publisher(Measurement, "/xyt_calibration/measurements", RELIABLE)
    cal_pub = ros.node.create_publisher(Calibration, "/xyt_calibration/calibration", LATCHED)
    cal_pub.publish(calibration())
    args = ["-o", str(path), "-s", "sqlite3", "--custom-data", "seed=42"]
    args += ["--topics", "/xyt_calibration/measurements", "/xyt_calibration/calibration"]
    proc = NodeProcess("xyt_bags", "record_session", args, log_dir=tmp_path)
    try:
        wait_for(lambda: pub.get_subscription_count() > 0, 30, "record_session subscribed")
        wait_for(lambda: "recording" in proc.output(), 30, "record_session started")
        for i in range(10):
            pub.publish(measurement(i))
        from rclpy.duration import Duration

        assert pub.wait_for_all_acked(Duration(seconds=10))
    finally:
        code = proc.stop()
    assert code == 0, proc.output()
    assert "10/10 written" in proc.output()
    with BagReader(path) as reader:
        assert reader.storage == "sqlite3"
        assert reader.topics["/xyt_calibration/measurements"].message_count == 10
        assert reader.topics["/xyt_calibration/calibration"].message_count == 1
        assert reader.custom_data["xyt_calibration.seed"] == "42"
    before = sorted((p.name, p.stat().st_size) for p in path.iterdir())
    again = NodeProcess("xyt_bags", "record_session", args, log_dir=tmp_path)
    assert again.wait(30) == 2
    assert "exists already" in again.output()
    again.stop()
    assert sorted((p.name, p.stat().st_size) for p in path.iterdir()) == before


def test_definition_from_a_python_class_matches_the_typestore():
    from rosbags.typesys.store import Typestore
    from xyt_bags.bag_ros import definition_from_class
    from xyt_bags.bag_typestore import types_from_definition as _types_from_definition

    store = session_typestore()
    cases = [
        (Image, "sensor_msgs/msg/Image"),
        (Calibration, "xyt_interfaces/msg/Calibration"),
        (DiagnosticArray, "diagnostic_msgs/msg/DiagnosticArray"),
    ]
    for cls, name in cases:
        own = Typestore()
        own.register(_types_from_definition(definition_from_class(cls), name))
        assert own.fielddefs[name][1] == store.fielddefs[name][1], name
        assert own.hash_rihs01(name) == store.hash_rihs01(name), name


def test_records_a_topic_found_on_the_graph(ros, recorder_node, tmp_path):
    from std_msgs.msg import String

    rec = SessionRecorder(recorder_node, tmp_path / "b", topics=["/chatter"]).start()
    assert rec.topics == {"/chatter": ""}  # not a session topic: type not known yet
    pub = ros.node.create_publisher(String, "/chatter", RELIABLE)
    wait_for(lambda: pub.get_subscription_count() > 0, 20, "recorder found /chatter")
    assert rec.topics == {"/chatter": "std_msgs/msg/String"}
    pub.publish(String(data="hello"))
    wait_for(lambda: rec.report().topics["/chatter"].written == 1, 20, "recorded")
    rec.stop()
    with BagReader(tmp_path / "b") as reader:
        (m,) = list(reader.messages())
    assert m.msgtype == "std_msgs/msg/String" and m.message.data == "hello"


def test_a_live_session_records_every_frame_and_joint_state(ros, tmp_path):
    """A camera (reliable, depth 2, as sim_camera) at 10 fps and joint states at 50 Hz for
    3 s (the driver's depth: at 10 a loaded machine lost 3 of 150 in transport), both up
    before record_session (its own process): nothing is lost or dropped."""
    from rclpy.duration import Duration
    from xyt_common.topics import JOINT_STATES_DEPTH, JOINT_STATES_TOPIC

    camera = ros.node.create_publisher(Image, "/camera/image_raw", QoSProfile(depth=2))
    joints = ros.node.create_publisher(
        JointState, JOINT_STATES_TOPIC, QoSProfile(depth=JOINT_STATES_DEPTH)
    )
    path = tmp_path / "live"
    args = ["-o", str(path), "--images", "--topics", "/xyt/joint_states"]
    proc = NodeProcess("xyt_bags", "record_session", args, log_dir=tmp_path)
    frames = [image(k) for k in range(3)]
    state = joint_states()[0]
    try:
        wait_for(
            lambda: camera.get_subscription_count() and joints.get_subscription_count(),
            60,
            "record_session subscribed to both topics",
        )
        pace = threading.Event()  # a stream's own clock, not a wait for an event
        start = time.monotonic()
        for k in range(150):  # 3 s at 50 Hz, a frame every fifth
            pace.wait(max(0.0, start + 0.02 * k - time.monotonic()))
            joints.publish(state)
            if k % 5 == 0:
                camera.publish(frames[k // 5 % len(frames)])
        for pub in (camera, joints):
            assert pub.wait_for_all_acked(Duration(seconds=30))
    finally:
        code = proc.stop()
    out = proc.output()
    assert code == 0, out
    assert "/camera/image_raw: 30/30 written" in out, out
    assert "/xyt/joint_states: 150/150 written" in out, out
    assert "lost in transport" not in out and "dropped" not in out, out
    with BagReader(path) as reader:
        assert reader.topics["/camera/image_raw"].message_count == 30
        assert reader.topics["/xyt/joint_states"].message_count == 150
