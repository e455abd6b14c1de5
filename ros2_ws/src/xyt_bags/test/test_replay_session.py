"""Replaying bags into a graph: content, order, selection, offset, loop, /clock, latching."""

from __future__ import annotations

import threading

import pytest

rclpy = pytest.importorskip("rclpy")

from rclpy.node import Node  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import Image, JointState  # noqa: E402
from xyt_bags.bag_format import BagError, UnknownMessageTypeError  # noqa: E402
from xyt_bags.bag_typestore import default_message, ns_to_stamp  # noqa: E402
from xyt_bags.bag_writer import BagWriter  # noqa: E402
from xyt_bags.replay_session import SessionPlayer  # noqa: E402
from xyt_interfaces.msg import Calibration, Measurement  # noqa: E402
from xyt_testing.ros import NodeProcess, wait_for  # noqa: E402

pytestmark = pytest.mark.ros

START = 1_700_000_000_000_000_000
LATCHED = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
RELIABLE = QoSProfile(depth=100)


def make_bag(path, n: int = 20, period_ns: int = 50_000_000, storage: str = "mcap"):
    """Measurements every 50 ms, joint states between them, a latched calibration at the end."""
    with BagWriter(path, storage=storage) as w:
        w.add_topic("/xyt_calibration/measurements", "xyt_interfaces/msg/Measurement")
        w.add_topic("/xyt/joint_states", "sensor_msgs/msg/JointState")
        w.add_topic("/xyt_calibration/calibration", "xyt_interfaces/msg/Calibration")
        w.add_topic("/camera/image_raw", "sensor_msgs/msg/Image")
        for i in range(n):
            t = START + i * period_ns
            header = default_message("std_msgs/msg/Header", stamp=ns_to_stamp(t))
            w.write(
                "/xyt_calibration/measurements",
                default_message(
                    "xyt_interfaces/msg/Measurement", header=header, index=i, x=1e-5 * i
                ),
                t,
            )
            w.write(
                "/xyt/joint_states",
                default_message("sensor_msgs/msg/JointState", header=header, name=["j"]),
                t + period_ns // 2,
            )
        w.write(
            "/xyt_calibration/calibration",
            default_message("xyt_interfaces/msg/Calibration", method="self", length=8.69e-5),
            START + n * period_ns,
        )
    return path


@pytest.fixture
def player_node(ros):
    node = Node("session_player_test", context=ros.context)
    yield node
    node.destroy_node()


def play(player: SessionPlayer, ros, topics_types, **wait) -> tuple[dict, object]:
    """Subscribe, wait for matching, play; return what arrived per topic and the report."""
    got = {t: ros.collect(cls, t, qos) for t, (cls, qos) in topics_types.items()}
    assert player.wait_for_subscribers(20, list(topics_types))
    report = player.play()
    return got, report


def test_replays_every_message_in_order_with_its_bytes(ros, player_node, tmp_path):
    path = make_bag(tmp_path / "b")
    with SessionPlayer(player_node, path, rate=5.0) as player:
        assert player.publishers["/camera/image_raw"]  # image topic with no messages: fine
        got, report = play(
            player,
            ros,
            {
                "/xyt_calibration/measurements": (Measurement, RELIABLE),
                "/xyt/joint_states": (JointState, RELIABLE),
            },
        )
        wait_for(lambda: len(got["/xyt/joint_states"]) == 20, 20, "joint states")
        wait_for(lambda: len(got["/xyt_calibration/measurements"]) == 20, 20, "measurements")
    assert [m.index for m in got["/xyt_calibration/measurements"]] == list(range(20))
    assert got["/xyt_calibration/measurements"][3].x == 1e-5 * 3  # the recorded double
    assert got["/xyt_calibration/measurements"][3].header.stamp.nanosec == 150_000_000
    assert report.published["/xyt_calibration/measurements"] == 20
    assert report.published["/xyt_calibration/calibration"] == 1
    assert report.loops == 1 and not report.stopped
    assert len(report.lateness_ms) == report.total == 41


def test_latched_calibration_stays_latched(ros, player_node, tmp_path):
    path = make_bag(tmp_path / "b", n=3)
    with SessionPlayer(player_node, path, rate=20.0) as player:
        assert player.publishers["/xyt_calibration/calibration"].qos_profile.durability == (
            DurabilityPolicy.TRANSIENT_LOCAL
        )
        player.play()
        # a node that subscribes after the playback still gets the calibration
        late = ros.wait_for_message(
            Calibration, "/xyt_calibration/calibration", timeout=20, qos=LATCHED
        )
    assert late.method == "self" and late.length == 8.69e-5


def test_topic_selection_start_offset_and_loop(ros, player_node, tmp_path):
    path = make_bag(tmp_path / "b", storage="sqlite3")
    with SessionPlayer(
        player_node,
        path,
        rate=10.0,
        topics=["/xyt_calibration/measurements"],
        start_offset=0.5,  # skips measurements 0..9 (t = 0 .. 0.45 s)
        loop=True,
    ) as player:
        assert list(player.publishers) == ["/xyt_calibration/measurements"]
        got = ros.collect(Measurement, "/xyt_calibration/measurements", RELIABLE)
        assert player.wait_for_subscribers(20)
        stop = threading.Event()
        thread = threading.Thread(target=lambda: result.append(player.play(stop)))
        result: list = []
        thread.start()
        wait_for(lambda: len(got) >= 25, 30, "two passes")
        stop.set()
        thread.join(10)
    indices = [m.index for m in got]
    assert indices[:20] == list(range(10, 20)) * 2  # offset, then looped
    (report,) = result
    assert report.stopped and report.loops >= 3
    assert set(report.published) == {"/xyt_calibration/measurements"}


def test_clock_is_the_bags_time(ros_sim_time, tmp_path):
    ros = ros_sim_time
    path = make_bag(tmp_path / "b", n=5)
    node = Node("player_clock", context=ros.context)
    try:
        clocks = ros.collect(
            Clock, "/clock", QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT)
        )
        with SessionPlayer(node, path, rate=5.0, clock=True, clock_hz=100.0) as player:
            got = ros.collect(Measurement, "/xyt_calibration/measurements", RELIABLE)
            assert player.wait_for_subscribers(20, ["/xyt_calibration/measurements"])
            wait_for(lambda: node.count_subscribers("/clock") >= 2, 20, "/clock subscribers")
            report = player.play()
            end = START + 5 * 50_000_000  # the calibration, the last message
            wait_for(lambda: ros.node.get_clock().now().nanoseconds == end, 20, "sim time")
            wait_for(lambda: len(got) == 5, 20, "measurements")
    finally:
        node.destroy_node()
    # /clock is best effort (as rosbag2's player publishes it): a loaded machine may
    # drop some; the node's own clock reaching `end` above is the exact check
    stamps = [c.clock.sec * 1_000_000_000 + c.clock.nanosec for c in clocks]
    assert stamps and min(stamps) >= START and max(stamps) <= end
    assert report.clock_messages >= 11  # before each of the 11 messages, plus ticks
    # messages are published after the clock reached their time: their stamps are clock
    # values. Which of those best-effort clocks arrive is up to the machine's load (3 of 5
    # were lost with three CPU hogs beside the suite), so one is enough here.
    message_stamps = {m.header.stamp.nanosec for m in got}
    seen = message_stamps & {s % 1_000_000_000 for s in stamps}
    assert seen, (sorted(message_stamps), sorted(stamps))


def test_errors_name_the_problem(player_node, tmp_path):
    path = make_bag(tmp_path / "b", n=2)
    with pytest.raises(BagError, match=r"no topic\(s\) \['/nope'\]"):
        SessionPlayer(player_node, path, topics=["/nope"])
    with pytest.raises(BagError, match="past the bag's end"):
        SessionPlayer(player_node, path, start_offset=10.0)
    with pytest.raises(ValueError, match="rate"):
        SessionPlayer(player_node, path, rate=0.0)
    with BagWriter(tmp_path / "other") as w:  # a type with no Python module here
        w.add_topic(
            "/other", "other_pkg/msg/Reading", msgdef="float64 value\n", type_hash="RIHS01_0"
        )
    with pytest.raises(UnknownMessageTypeError, match="'other_pkg/msg/Reading' on topic '/other'"):
        SessionPlayer(player_node, tmp_path / "other")


def test_replay_session_executable(ros, tmp_path):
    path = make_bag(tmp_path / "b", n=10)
    got = ros.collect(Measurement, "/xyt_calibration/measurements", RELIABLE)
    imgs = ros.collect(Image, "/camera/image_raw", 5)
    del imgs
    proc = NodeProcess(
        "xyt_bags",
        "replay_session",
        [
            str(path),
            "--rate",
            "4",
            "--topics",
            "/xyt_calibration/measurements",
            "--wait-for-subscribers",
            "20",
        ],  # fmt: skip
        log_dir=tmp_path,
    )
    try:
        assert proc.wait(60) == 0, proc.output()
    finally:
        proc.stop()
    wait_for(lambda: len(got) == 10, 20, "10 measurements")
    assert [m.index for m in got] == list(range(10))
    assert "published 10 messages" in proc.output()
    (path / "metadata.yaml").unlink()
    bad = NodeProcess("xyt_bags", "replay_session", [str(path)], log_dir=tmp_path)
    try:
        assert bad.wait(60) == 2
    finally:
        bad.stop()
    assert "metadata.yaml is missing" in bad.output()
