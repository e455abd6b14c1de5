"""Session bags: writer -> rosbags' own reader with strict decoding; bad bags -> clear errors."""

from __future__ import annotations

import hashlib
import math
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.interfaces import QosDurability, QosReliability
from rosbags.rosbag2 import Reader, Writer
from rosbags.rosbag2 import StoragePlugin as Plugin
from rosbags.typesys import Stores, get_typestore
from xyt_bags.bag_format import (
    BagDecodeError,
    BagError,
    BagExistsError,
    BagMetadataError,
    BagNotFoundError,
    BagStorageError,
    UnknownMessageTypeError,
    UnsupportedStorageError,
    offered_qos,
)
from xyt_bags.bag_reader import BagReader
from xyt_bags.bag_typestore import (
    ARRAY_DTYPES,
    default_message,
    find_interface_dir,
    ns_to_stamp,
    session_typestore,
)
from xyt_bags.bag_writer import BagWriter

TS = session_typestore()
PROJECT_TYPES = sorted(n for n in TS.fielddefs if n.startswith("xyt_interfaces/"))
PROJECT_MSGS = [n for n in PROJECT_TYPES if "/msg/" in n]


def snapshot(path: Path) -> dict[str, str]:
    """File name -> sha256 of every file under a path (to prove nothing changed)."""
    files = [path] if path.is_file() else sorted(p for p in path.rglob("*") if p.is_file())
    return {str(p): hashlib.sha256(p.read_bytes()).hexdigest() for p in files}


def sample(msgtype: str, seed: int = 0):
    """A message of msgtype with non-default values in every scalar and sequence."""
    rng = np.random.default_rng(seed)

    def fill(name: str):
        consts, fields = TS.fielddefs[name]
        values = {}
        for fname, (kind, args) in fields:
            values[fname] = value(kind, args, fname)
        return TS.types[name](**values)

    def scalar(base: str, fname: str):
        if base in ("string", "wstring"):
            return f"{fname}-{int(rng.integers(1000))}-µ"
        if base == "bool":
            return bool(rng.integers(2))
        if base.startswith("float"):
            return float(np.float32(rng.normal())) if base == "float32" else float(rng.normal())
        if base in ("int8", "uint8", "byte", "char"):
            return int(rng.integers(0, 100))
        return int(rng.integers(0, 2**15))

    def value(kind, args, fname):
        if kind == 1:  # base
            return scalar(args[0], fname)
        if kind == 2:  # message
            return fill(args)
        (sub_kind, sub_args), num = args
        n = num if kind == 3 else int(rng.integers(1, 4))
        if kind == 4 and num:
            n = min(n, num)
        if sub_kind == 1 and sub_args[0] not in ("string", "wstring"):
            dtype = default_message_dtype(sub_args[0])
            if dtype.kind == "f":
                return rng.normal(size=n).astype(dtype)
            if dtype.kind == "b":
                return rng.integers(0, 2, size=n).astype(bool)
            return rng.integers(0, 100, size=n).astype(dtype)
        return [value(sub_kind, sub_args, fname) for _ in range(n)]

    return fill(msgtype)


def default_message_dtype(base: str) -> np.dtype:
    return np.dtype(ARRAY_DTYPES[base])


def assert_same(a, b, where: str = "msg") -> None:
    """Field-by-field equality of two rosbags messages (possibly of different typestores)."""
    if hasattr(a, "__dataclass_fields__"):
        for name in a.__dataclass_fields__:
            assert_same(getattr(a, name), getattr(b, name), f"{where}.{name}")
    elif isinstance(a, np.ndarray):
        np.testing.assert_array_equal(a, b, err_msg=where)
    elif isinstance(a, list):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_same(x, y, f"{where}[{i}]")
    elif isinstance(a, float) and math.isnan(a):
        assert math.isnan(b), where
    else:
        assert a == b, f"{where}: {a!r} != {b!r}"


def image(height: int = 768, width: int = 1024, seed: int = 1):
    rng = np.random.default_rng(seed)
    return default_message(
        "sensor_msgs/msg/Image",
        header=default_message(
            "std_msgs/msg/Header",
            stamp=ns_to_stamp(1_700_000_000_123_456_789),
            frame_id="camera_optical_frame",
        ),
        height=height,
        width=width,
        encoding="mono8",
        is_bigendian=0,
        step=width,
        data=rng.integers(0, 256, size=height * width, dtype=np.uint8),
    )


def joint_state():
    return default_message(
        "sensor_msgs/msg/JointState",
        header=default_message("std_msgs/msg/Header", stamp=ns_to_stamp(42_000_000_001)),
        name=["stage_x_joint", "stage_y_joint", "stage_theta_joint"],
        position=np.array([1.5e-3, -2.0e-4, 0.7]),
        velocity=np.array([], dtype=np.float64),
        effort=np.array([], dtype=np.float64),
    )


def test_interface_types_cover_every_definition_file():
    root = find_interface_dir()
    for path in (root / "msg").glob("*.msg"):
        assert f"xyt_interfaces/msg/{path.stem}" in TS.fielddefs
    for path in (root / "srv").glob("*.srv"):
        for suffix in ("_Request", "_Response", "_Event"):
            assert f"xyt_interfaces/srv/{path.stem}{suffix}" in TS.fielddefs
    for path in (root / "action").glob("*.action"):
        for suffix in ("_Goal", "_Result", "_Feedback", "_FeedbackMessage"):
            assert f"xyt_interfaces/action/{path.stem}{suffix}" in TS.fielddefs
    # the parsed fields are the file's fields, in order
    fields = [f for f, _ in TS.fielddefs["xyt_interfaces/msg/Measurement"][1]]
    assert fields[:4] == ["header", "sequence", "index", "pose"]
    assert fields[-1] == "servo_error"
    consts = TS.fielddefs["xyt_interfaces/msg/Calibration"][0]
    assert ("METHOD_SELF", "string", "self") in consts


def test_interface_dir_from_environment(tmp_path, monkeypatch):
    (tmp_path / "msg").mkdir()
    (tmp_path / "msg" / "Only.msg").write_text("float64 x\n")
    monkeypatch.setenv("XYT_INTERFACES_DIR", str(tmp_path))
    assert find_interface_dir() == tmp_path
    store = session_typestore(tmp_path)
    assert "xyt_interfaces/msg/Only" in store.fielddefs


def write_samples(path: Path, storage: str, types: dict[str, str]) -> dict[str, list]:
    written: dict[str, list] = {}
    with BagWriter(path, storage=storage) as writer:
        for topic, msgtype in types.items():
            writer.add_topic(topic, msgtype)
        stamp = 1_000
        for topic, msgtype in types.items():
            if msgtype == "sensor_msgs/msg/Image":
                msgs = [image(), image(4, 6, seed=2)]
            elif msgtype == "sensor_msgs/msg/JointState":
                msgs = [joint_state(), sample(msgtype)]
            else:
                msgs = [sample(msgtype, seed=1), default_message(msgtype)]
            for m in msgs:
                writer.write(topic, m, stamp)
                stamp += 1_000
            written[topic] = msgs
    return written


def check_strict(store, raw, msgtype: str):
    """Strict decoding: rosbags refuses trailing bytes beyond alignment padding, and
    its own serialization of the decoded message is exactly the stored bytes."""
    msg = store.deserialize_cdr(raw, msgtype)
    assert bytes(store.serialize_cdr(msg, msgtype)) == bytes(raw), msgtype
    return msg


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_round_trip_through_rosbags_own_reader(tmp_path, storage):
    """Every project message and action type, JointState and Image, read by rosbags strictly."""
    path = tmp_path / "session"
    types = {f"/t{i}": n for i, n in enumerate(PROJECT_TYPES) if "/srv/" not in n}
    types["/xyt/joint_states"] = "sensor_msgs/msg/JointState"
    types["/camera/image_raw"] = "sensor_msgs/msg/Image"
    written = write_samples(path, storage, types)
    storage_file = next(p for p in path.iterdir() if p.suffix in (".mcap", ".db3"))
    for source in (path, storage_file):  # the folder and the bare storage file
        jazzy = get_typestore(Stores.ROS2_JAZZY)  # has none of our types: uses the bag's
        with AnyReader([source], default_typestore=jazzy) as reader:
            got: dict[str, list] = {}
            for conn, _, raw in reader.messages():
                got.setdefault(conn.topic, []).append(
                    check_strict(reader.typestore, raw, conn.msgtype)
                )
        assert set(got) == set(types)
        for topic, msgs in written.items():
            assert len(got[topic]) == len(msgs)
            for a, b in zip(msgs, got[topic], strict=True):
                assert_same(a, b, topic)


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_round_trip_of_service_types(tmp_path, storage):
    """Service request/response/event types (what `ros2 bag record --services` stores).

    rosbags' AnyReader files service types it parses from a bag under
    pkg/srv/msg/ and cannot open such a bag; its plain Reader can.
    """
    path = tmp_path / "services"
    types = {f"/s{i}": n for i, n in enumerate(PROJECT_TYPES) if "/srv/" in n}
    written = write_samples(path, storage, types)
    got: dict[str, list] = {}
    with Reader(path) as reader:
        for conn, _, raw in reader.messages():
            got.setdefault(conn.topic, []).append(check_strict(TS, raw, conn.msgtype))
    with BagReader(path) as ours:
        for i, m in enumerate(ours.messages()):
            assert_same(written[m.topic][i % 2], m.message, m.topic)
    for topic, msgs in written.items():
        for a, b in zip(msgs, got[topic], strict=True):
            assert_same(a, b, topic)


def test_metadata_is_what_ros2_bag_record_writes(tmp_path):
    path = tmp_path / "b"
    with BagWriter(path) as writer:
        writer.add_topic("/xyt_calibration/calibration", "xyt_interfaces/msg/Calibration")
        writer.add_topic("/camera/image_raw", "sensor_msgs/msg/Image")
        writer.add_topic("/xyt/joint_states", "sensor_msgs/JointState")
        writer.write("/xyt/joint_states", joint_state(), 5)
    import yaml

    info = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 9
    assert info["storage_identifier"] == "mcap"
    topics = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
    cal = topics["/xyt_calibration/calibration"]["topic_metadata"]
    assert cal["serialization_format"] == "cdr"
    assert cal["type_description_hash"].startswith("RIHS01_")
    (qos,) = cal["offered_qos_profiles"]  # v9: a YAML list with string enums
    assert qos["durability"] == "transient_local" and qos["reliability"] == "reliable"
    assert qos["deadline"] == {"sec": 9223372036, "nsec": 854775807}
    assert qos["liveliness"] == "automatic"
    img = topics["/camera/image_raw"]["topic_metadata"]["offered_qos_profiles"][0]
    assert img["reliability"] == "best_effort"
    assert topics["/xyt/joint_states"]["message_count"] == 1
    # and the MCAP carries schemas (message definitions) and per-channel QoS
    with Reader(path / "b.mcap") as raw:
        conns = {c.topic: c for c in raw.connections}
        assert conns["/xyt_calibration/calibration"].msgdef.data.startswith(
            "string METHOD_NONE=none"
        )
        assert "MSG: std_msgs/Header" in conns["/xyt_calibration/calibration"].msgdef.data
        ext = conns["/xyt_calibration/calibration"].ext
        assert ext.offered_qos_profiles[0].durability == QosDurability.TRANSIENT_LOCAL


def test_reader_lists_topics_and_decodes(tmp_path):
    path = tmp_path / "b"
    with BagWriter(path, storage="sqlite3", custom_data={"xyt_calibration.seed": "11"}) as w:
        w.add_topic("/xyt/joint_states", "sensor_msgs/msg/JointState")
        w.add_topic("/xyt_calibration/calibration", "xyt_interfaces/msg/Calibration")
        w.write("/xyt/joint_states", joint_state(), 2_000)
        w.write("/xyt_calibration/calibration", sample("xyt_interfaces/msg/Calibration"), 3_000)
        w.write("/xyt/joint_states", joint_state(), 1_000)
    with BagReader(path) as reader:
        assert reader.storage == "sqlite3"
        assert reader.custom_data == {"xyt_calibration.seed": "11"}
        assert reader.start_ns == 1_000 and reader.end_ns == 3_000
        assert reader.message_count == 3
        assert reader.topics["/xyt_calibration/calibration"].latched
        assert not reader.topics["/xyt/joint_states"].latched
        assert reader.topics["/xyt/joint_states"].qos[0].reliability == QosReliability.RELIABLE
        stamps = [m.timestamp_ns for m in reader.messages()]
        assert stamps == [1_000, 2_000, 3_000]
        (js,) = list(reader.messages(["/xyt/joint_states"], start_ns=1_500))
        assert list(js.message.name) == ["stage_x_joint", "stage_y_joint", "stage_theta_joint"]
        raw = list(reader.messages(decode=False))
        assert all(m.message is None for m in raw)
        with pytest.raises(BagError, match="no topic"):
            list(reader.messages(["/nope"]))


def test_writer_refuses_to_overwrite(tmp_path):
    path = tmp_path / "b"
    with BagWriter(path) as w:
        w.add_topic("/xyt/joint_states", "sensor_msgs/msg/JointState")
        w.write("/xyt/joint_states", joint_state(), 1)
    before = snapshot(path)
    with pytest.raises(BagExistsError, match="exists already"):
        BagWriter(path)
    other = tmp_path / "file.txt"
    other.write_text("keep me")
    with pytest.raises(BagExistsError):
        BagWriter(other, storage="sqlite3")
    assert snapshot(path) == before
    assert other.read_text() == "keep me"


def test_writer_errors_name_the_problem(tmp_path):
    with pytest.raises(UnsupportedStorageError, match="'rosbag'"):
        BagWriter(tmp_path / "x", storage="rosbag")
    with BagWriter(tmp_path / "b") as w:
        with pytest.raises(UnknownMessageTypeError, match="my_pkg/msg/Thing.*'/thing'"):
            w.add_topic("/thing", "my_pkg/msg/Thing")
        with pytest.raises(BagError, match="not declared"):
            w.write("/xyt/centroid", default_message("xyt_interfaces/msg/Centroid"), 1)
        w.add_topic("/xyt/centroid", "xyt_interfaces/msg/Centroid")
        with pytest.raises(BagError, match="declared twice"):
            w.add_topic("/xyt/centroid", "xyt_interfaces/msg/Centroid")


def test_writer_keeps_data_when_the_block_raises(tmp_path):
    path = tmp_path / "b"
    with pytest.raises(RuntimeError), BagWriter(path) as w:
        w.add_topic("/xyt/joint_states", "sensor_msgs/msg/JointState")
        w.write("/xyt/joint_states", joint_state(), 1)
        raise RuntimeError("the session failed")
    with BagReader(path) as reader:
        assert reader.message_count == 1


# ------------------------------------------------------------------ a bag as Jazzy writes it

JAZZY_QOS = """\
          - history: unknown
            depth: 0
            reliability: {rel}
            durability: {dur}
            deadline:
              sec: 9223372036
              nsec: 854775807
            lifespan:
              sec: 9223372036
              nsec: 854775807
            liveliness: automatic
            liveliness_lease_duration:
              sec: 9223372036
              nsec: 854775807
            avoid_ros_namespace_conventions: false"""


def jazzy_bag(root: Path, storage: str = "mcap") -> Path:
    """A bag in the layout `ros2 bag record` on Jazzy writes (name_0.mcap, key order, QoS).

    No ROS install here: the storage file comes from rosbags' writer (the same
    storage layout rosbag2 uses); folder, file name and metadata.yaml are as
    rosbag2 writes them.
    """
    name = "rosbag2_2026_05_10-09_12_44"
    tmp = root / "tmp"
    ext = {"mcap": ".mcap", "sqlite3": ".db3"}[storage]
    plugin = {"mcap": Plugin.MCAP, "sqlite3": Plugin.SQLITE3}[storage]
    qos_rel = offered_qos()
    qos_latched = offered_qos(durability="transient_local")
    topics = [
        ("/xyt/joint_states", "sensor_msgs/msg/JointState", qos_rel, "reliable", "volatile"),
        (
            "/xyt_calibration/calibration",
            "xyt_interfaces/msg/Calibration",
            qos_latched,
            "reliable",
            "transient_local",
        ),
    ]
    counts = {}
    with Writer(tmp, version=9, storage_plugin=plugin) as w:
        conns = {}
        for topic, msgtype, qos, _, _ in topics:
            conns[topic] = w.add_connection(
                topic, msgtype, typestore=TS, offered_qos_profiles=[qos]
            )
        start = 1_778_404_364_000_000_000
        js = bytearray(TS.serialize_cdr(joint_state(), "sensor_msgs/msg/JointState"))
        # Fast DDS leaves padding bytes uninitialised: make them non-zero, and set
        # the encapsulation options as XTypes allows; readers must ignore both.
        assert js[4 + 8 : 4 + 8 + 5] == b"\x01\x00\x00\x00\x00"  # frame_id "" = len 1 + NUL
        js[4 + 13 : 4 + 16] = b"\xab\xcd\xef"
        js[2:4] = b"\x00\x00"
        for i in range(3):
            w.write(conns["/xyt/joint_states"], start + i * 100_000_000, bytes(js))
        cal = sample("xyt_interfaces/msg/Calibration")
        w.write(
            conns["/xyt_calibration/calibration"],
            start + 150_000_000,
            TS.serialize_cdr(cal, "xyt_interfaces/msg/Calibration"),
        )
        counts = {"/xyt/joint_states": 3, "/xyt_calibration/calibration": 1}
    folder = root / name
    folder.mkdir()
    fname = f"{name}_0{ext}"
    shutil.move(tmp / f"tmp{ext}", folder / fname)
    shutil.rmtree(tmp)
    blocks = []
    for topic, msgtype, _, rel, dur in topics:
        blocks.append(
            f"    - topic_metadata:\n"
            f"        name: {topic}\n"
            f"        type: {msgtype}\n"
            f"        serialization_format: cdr\n"
            f"        offered_qos_profiles:\n"
            + JAZZY_QOS.format(rel=rel, dur=dur)
            + f"\n        type_description_hash: {TS.hash_rihs01(msgtype)}\n"
            f"      message_count: {counts[topic]}"
        )
    start = 1778404364000000000
    meta = (
        "rosbag2_bagfile_information:\n"
        "  version: 9\n"
        f"  storage_identifier: {storage}\n"
        "  duration:\n"
        "    nanoseconds: 200000000\n"
        "  starting_time:\n"
        f"    nanoseconds_since_epoch: {start}\n"
        "  message_count: 4\n"
        "  topics_with_message_count:\n" + "\n".join(blocks) + "\n"
        '  compression_format: ""\n'
        '  compression_mode: ""\n'
        "  relative_file_paths:\n"
        f"    - {fname}\n"
        "  files:\n"
        f"    - path: {fname}\n"
        "      starting_time:\n"
        f"        nanoseconds_since_epoch: {start}\n"
        "      duration:\n"
        "        nanoseconds: 200000000\n"
        "      message_count: 4\n"
        "  custom_data: ~\n"
        "  ros_distro: jazzy\n"
    )
    (folder / "metadata.yaml").write_text(meta)
    return folder


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_reads_a_bag_in_the_layout_jazzy_records(tmp_path, storage):
    folder = jazzy_bag(tmp_path, storage)
    with BagReader(folder) as reader:
        assert reader.ros_distro == "jazzy"
        assert reader.storage == storage
        assert reader.topics["/xyt_calibration/calibration"].latched
        msgs = list(reader.messages())
        assert [m.topic for m in msgs].count("/xyt/joint_states") == 3
        js = next(m for m in msgs if m.topic == "/xyt/joint_states").message
        assert js.header.frame_id == "" and js.header.stamp.sec == 42
        np.testing.assert_array_equal(js.position, [1.5e-3, -2.0e-4, 0.7])
        cal = next(m for m in msgs if m.topic == "/xyt_calibration/calibration").message
        assert_same(sample("xyt_interfaces/msg/Calibration"), cal)


# ------------------------------------------------------------------ bad bags


def good_bag(tmp_path: Path, storage: str = "mcap") -> Path:
    path = tmp_path / f"good_{storage}"
    with BagWriter(path, storage=storage) as w:
        w.add_topic("/xyt/joint_states", "sensor_msgs/msg/JointState")
        for i in range(200):
            w.write("/xyt/joint_states", joint_state(), 1_000 + i)
    return path


def test_missing_bag(tmp_path):
    with pytest.raises(BagNotFoundError, match="does not exist"):
        BagReader(tmp_path / "nothing")


def test_missing_metadata_names_the_file(tmp_path):
    path = good_bag(tmp_path)
    (path / "metadata.yaml").unlink()
    before = snapshot(path)
    with pytest.raises(BagMetadataError, match=r"metadata\.yaml is missing.*good_mcap\.mcap"):
        BagReader(path)
    assert snapshot(path) == before
    # the bare storage file is still readable
    with BagReader(path / "good_mcap.mcap") as reader:
        assert reader.message_count == 200
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(BagMetadataError, match="no .mcap or .db3"):
        BagReader(empty)


def test_malformed_metadata(tmp_path):
    path = good_bag(tmp_path)
    (path / "metadata.yaml").write_text("rosbag2_bagfile_information: [1, 2\n")
    with pytest.raises(BagMetadataError, match="YAML"):
        BagReader(path)
    (path / "metadata.yaml").write_text("rosbag2_bagfile_information:\n  version: 9\n")
    with pytest.raises(BagMetadataError, match="'storage_identifier' is missing"):
        BagReader(path)


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
@pytest.mark.parametrize("keep", [0.5, 0.01, 0.0])
def test_truncated_storage_file(tmp_path, storage, keep):
    path = good_bag(tmp_path, storage)
    (file,) = [p for p in path.iterdir() if p.suffix in (".mcap", ".db3")]
    data = file.read_bytes()
    file.write_bytes(data[: int(len(data) * keep)])
    before = snapshot(path)
    with pytest.raises(BagStorageError, match=rf"{file.name}.*(truncated|corrupt)"):
        with BagReader(path) as reader:
            list(reader.messages())
    assert snapshot(path) == before  # reading never writes


def test_corrupt_bytes_in_storage(tmp_path):
    path = good_bag(tmp_path, "sqlite3")
    (file,) = path.glob("*.db3")
    data = bytearray(file.read_bytes())
    data[100:4000] = os.urandom(3900)
    file.write_bytes(bytes(data))
    with pytest.raises(BagStorageError, match="truncated or corrupt"):
        with BagReader(path) as reader:
            list(reader.messages())


def test_missing_storage_file(tmp_path):
    path = good_bag(tmp_path)
    (path / "good_mcap.mcap").unlink()
    with pytest.raises(BagStorageError, match="good_mcap.mcap listed in metadata.yaml is missing"):
        BagReader(path)


def test_unsupported_storage(tmp_path):
    path = good_bag(tmp_path)
    meta = path / "metadata.yaml"
    meta.write_text(
        meta.read_text().replace("storage_identifier: mcap", "storage_identifier: zarr")
    )
    with pytest.raises(UnsupportedStorageError, match="'zarr'"):
        BagReader(path)
    bogus = tmp_path / "x.bag"
    bogus.write_bytes(b"#ROSBAG V2.0\n")
    with pytest.raises(UnsupportedStorageError, match="'.bag'"):
        BagReader(bogus)


def unknown_type_bag(tmp_path: Path, with_definition: bool) -> Path:
    path = tmp_path / f"unknown_{with_definition}"
    store = get_typestore(Stores.ROS2_JAZZY)
    from rosbags.typesys import get_types_from_msg

    store.register(get_types_from_msg("float64 value\nstring note\n", "other_pkg/msg/Reading"))
    with Writer(path, version=9, storage_plugin=Plugin.MCAP) as w:
        conn = w.add_connection(
            "/other/reading",
            "other_pkg/msg/Reading",
            msgdef="float64 value\nstring note\n" if with_definition else "",
            rihs01=store.hash_rihs01("other_pkg/msg/Reading"),
        )
        js = w.add_connection("/xyt/joint_states", "sensor_msgs/msg/JointState", typestore=TS)
        msg = store.types["other_pkg/msg/Reading"](value=2.5, note="hi")
        w.write(conn, 10, store.serialize_cdr(msg, "other_pkg/msg/Reading"))
        w.write(js, 11, TS.serialize_cdr(joint_state(), "sensor_msgs/msg/JointState"))
    return path


def test_unknown_message_type_names_type_and_topic(tmp_path):
    path = unknown_type_bag(tmp_path, with_definition=False)
    with BagReader(path) as reader:
        with pytest.raises(
            UnknownMessageTypeError, match=r"'other_pkg/msg/Reading' on topic '/other/reading'"
        ) as err:
            list(reader.messages())
        assert err.value.msgtype == "other_pkg/msg/Reading"
        assert err.value.topic == "/other/reading"
        # other topics and raw access still work
        (js,) = list(reader.messages(["/xyt/joint_states"]))
        assert js.message.position[2] == 0.7
        assert len(list(reader.messages(decode=False))) == 2


def test_unknown_type_decoded_from_the_bags_definition(tmp_path):
    path = unknown_type_bag(tmp_path, with_definition=True)
    with BagReader(path) as reader:
        msg = next(m for m in reader.messages() if m.topic == "/other/reading").message
        assert msg.value == 2.5 and msg.note == "hi"


def test_invalid_cdr_names_topic_and_type(tmp_path):
    path = tmp_path / "b"
    with BagWriter(path) as w:
        w.add_topic("/xyt/joint_states", "sensor_msgs/msg/JointState")
        w.write_raw("/xyt/joint_states", b"\x00\x01\x00\x00\xff\xff", 1)
    with BagReader(path) as reader, pytest.raises(BagDecodeError, match="JointState.*joint"):
        list(reader.messages())


def test_a_type_recorded_with_another_definition_decodes_with_the_bags(tmp_path):
    """A bag from an older xyt_interfaces (different fields, so a different type hash)."""
    from rosbags.typesys import get_types_from_msg

    old_def = "float64 u\nfloat64 v\nbool found\n"
    old = get_typestore(Stores.ROS2_JAZZY)
    old.register(get_types_from_msg(old_def, "xyt_interfaces/msg/Centroid"))
    path = tmp_path / "old"
    with Writer(path, version=9, storage_plugin=Plugin.MCAP) as w:
        conn = w.add_connection("/xyt/centroid", "xyt_interfaces/msg/Centroid", typestore=old)
        msg = old.types["xyt_interfaces/msg/Centroid"](u=1.5, v=2.5, found=True)
        w.write(conn, 1, old.serialize_cdr(msg, "xyt_interfaces/msg/Centroid"))
    assert old.hash_rihs01("xyt_interfaces/msg/Centroid") != TS.hash_rihs01(
        "xyt_interfaces/msg/Centroid"
    )
    with BagReader(path) as reader:
        (m,) = list(reader.messages())
    assert (m.message.u, m.message.v, m.message.found) == (1.5, 2.5, True)
