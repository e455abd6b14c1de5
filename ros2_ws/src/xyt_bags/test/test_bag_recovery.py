"""Crash-safe session bags: a killed writer loses at most ~1 s, a damaged bag is recovered."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import hypothesis
import numpy as np
import pytest
import xyt_bags
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode
from xyt_bags.bag_dataset import read_session, reidentify_from_bag, write_session_bag
from xyt_bags.bag_format import BagError, BagMetadataError, BagStorageError
from xyt_bags.bag_reader import BagReader
from xyt_bags.bag_recovery import MCAP_MAGIC, scan_mcap
from xyt_bags.bag_typestore import default_message, ns_to_stamp, session_typestore
from xyt_bags.bag_writer import BagWriter
from xyt_core.records.dataset import read_dataset

HERE = Path(__file__).resolve().parent
FUZZ = settings(  # bounded: 200 examples per property, no per-example deadline
    max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
TS = session_typestore()
JS = "/xyt/joint_states"
MEAS = "/xyt_calibration/measurements"


def joint_state(n: int):
    return default_message(
        "sensor_msgs/msg/JointState",
        header=default_message("std_msgs/msg/Header", stamp=ns_to_stamp(1000 + n)),
        name=["x", "y", "theta"],
        position=np.array([n * 1e-6, 2.0, 3.0]),
    )


def small_bag(path: Path, count: int = 12, flush_period_s: float = 0.0) -> Path:
    """A closed bag of `count` joint states and a measurement every 4th (one chunk each)."""
    with BagWriter(path, flush_period_s=flush_period_s, custom_data={"k": "v"}) as w:
        w.add_topic(JS, "sensor_msgs/msg/JointState")
        w.add_topic(MEAS, "xyt_interfaces/msg/Measurement")
        for n in range(count):
            w.write(JS, joint_state(n), 1000 + 10 * n)
            if n % 4 == 0:
                m = default_message("xyt_interfaces/msg/Measurement", index=n, x=n * 1e-3)
                w.write(MEAS, m, 1001 + 10 * n)
    return path


def mcap_file(bag: Path) -> Path:
    (file,) = bag.glob("*.mcap")
    return file


def killed_copy(src_file: Path, dst: Path, size: int | None = None) -> Path:
    """A bag folder as a killed recorder leaves it: the .mcap (cut), no metadata.yaml."""
    dst.mkdir()
    data = src_file.read_bytes()
    (dst / f"{dst.name}.mcap").write_bytes(data if size is None else data[:size])
    return dst


# ------------------------------------------------------------------ writer flushing


def test_writer_flushes_every_period_of_message_time(tmp_path):
    """The open bag's file, as a kill would leave it, holds all but the last period."""
    path = tmp_path / "live"
    period_ns = 100_000_000  # 10 Hz receive time, flush every 0.5 s of it
    w = BagWriter(path, flush_period_s=0.5).open()
    try:
        w.add_topic(JS, "sensor_msgs/msg/JointState")
        for n in range(37):
            w.write(JS, joint_state(n), 5_000_000_000 + n * period_ns)
        last_written = 5_000_000_000 + 36 * period_ns
        copy = killed_copy(mcap_file(path), tmp_path / "killed")
    finally:
        w.close()
    with BagReader(copy, recover=True) as reader:
        got = list(reader.messages())
        rec = reader.recovery
    assert rec is not None and not rec.indexed and rec.messages == len(got)
    assert last_written - rec.last_ns <= 500_000_000  # at most the last 0.5 s lost
    assert [m.timestamp_ns for m in got] == [5_000_000_000 + n * period_ns for n in range(len(got))]
    assert all(m.message.position[0] == pytest.approx(i * 1e-6) for i, m in enumerate(got))
    # the closed bag is complete, indexed and read by rosbags and by the mcap library
    with BagReader(path) as reader:
        assert reader.message_count == 37 and reader.recovery is None
    with AnyReader([path], default_typestore=TS) as reader:
        assert sum(1 for _ in reader.messages()) == 37
    from mcap.reader import make_reader

    with open(mcap_file(path), "rb") as fh:
        mreader = make_reader(fh)
        assert sum(1 for _ in mreader.iter_messages()) == 37
        assert mreader.get_summary().statistics.message_count == 37


def test_flush_if_due_and_explicit_flush(tmp_path):
    path = tmp_path / "b"
    with BagWriter(path, flush_period_s=3600.0) as w:
        w.add_topic(JS, "sensor_msgs/msg/JointState")
        w.write(JS, joint_state(0), 10)
        assert not w.flush_if_due(now_ns=20)  # neither an hour of wall nor message time
        assert w.flush_if_due(now_ns=10 + 3600 * 10**9)
        w.write(JS, joint_state(1), 20)
        w.flush()
        copy = killed_copy(mcap_file(path), tmp_path / "killed")
    with BagReader(copy, recover=True) as reader:
        assert [m.timestamp_ns for m in reader.messages()] == [10, 20]
    with pytest.raises(ValueError, match="flush_period_s"):
        BagWriter(tmp_path / "c", flush_period_s=float("nan"))


@pytest.mark.ros
def test_kill_9_of_a_recording_loses_at_most_one_second(tmp_path):
    """A real writer process killed with SIGKILL while idle after 300 messages (6 s)."""
    path = tmp_path / "session"
    env = dict(os.environ)
    src = str(Path(xyt_bags.__file__).resolve().parent.parent)
    env["PYTHONPATH"] = os.pathsep.join([src, env.get("PYTHONPATH", "")])
    child = subprocess.Popen(
        [sys.executable, str(HERE / "bag_kill_writer.py"), str(path), "300"],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        written: list[int] = []
        for line in child.stdout:
            if line.startswith("written"):
                written.append(int(line.split()[2]))
            elif line.startswith("paused"):
                break
        assert len(written) == 300, child.stderr.read()
        child.send_signal(signal.SIGKILL)
        assert child.wait(60) == -signal.SIGKILL
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
    assert not (path / "metadata.yaml").exists()
    with pytest.raises(BagMetadataError, match="recover=True"):
        BagReader(path)
    with BagReader(path, recover=True) as reader:
        rec = reader.recovery
        js = list(reader.messages([JS]))
        assert reader.custom_data == {"xyt_calibration.seed": "7"}
    lost_s = (written[-1] - rec.last_ns) / 1e9
    assert 0 <= lost_s <= 1.0, rec.summary()
    assert [m.timestamp_ns for m in js] == written[: len(js)]
    for i, m in enumerate(js):  # every recovered message decodes to what was written
        assert m.message.position[2] == pytest.approx(i * 1e-3)
    session = read_session(path)
    assert session.recovery == rec and session.seed() == 7
    assert list(session.dataset.index) == list(range(len(session.dataset)))
    whole = -(-len(js) // 25)  # measurements written with the recovered joint states
    assert len(session.dataset) in (whole - 1, whole)
    print(f"kill -9: {len(written)} written, {rec.summary()}, {lost_s:.3f} s lost")


# ------------------------------------------------------------------ truncation


def expected_before(full: Path, cut: int) -> list[tuple[int, int]]:
    """(receive time, channel) of every message whose record ends at or before `cut`."""
    scan = scan_mcap(full)
    try:
        return [(e[0], e[2]) for e in scan.entries if e[4] + e[5] <= cut]
    finally:
        scan.close()


def test_truncation_anywhere_recovers_every_message_before_the_cut(tmp_path):
    bag = small_bag(tmp_path / "full")
    full = mcap_file(bag)
    data = full.read_bytes()
    with BagReader(bag) as reader:
        truth = [(m.topic, m.timestamp_ns, bytes(m.data)) for m in reader.messages()]
    assert len(truth) == 15
    cut_file = tmp_path / "cut.mcap"
    header_end = 8 + 9 + int.from_bytes(data[9:17], "little")  # magic + header record
    seen = set()
    # every offset of the header and the first chunks, then every 29th, and the end
    cuts = [*range(1500), *range(1500, len(data), 29), len(data) - 1, len(data)]
    for cut in cuts:
        cut_file.write_bytes(data[:cut])
        expected = expected_before(full, cut)
        try:
            with BagReader(cut_file, recover=True) as reader:
                got = [(m.topic, m.timestamp_ns, bytes(m.data)) for m in reader.messages()]
                rec = reader.recovery
        except BagStorageError as exc:  # empty, or not even the MCAP header
            assert cut < header_end, f"cut at {cut}: {exc}"
            assert not expected
            continue
        assert len(got) == len(expected), f"cut at {cut}"
        assert sorted(got, key=lambda m: m[1]) == sorted(truth, key=lambda m: m[1])[: len(got)]
        assert got == sorted(got, key=lambda m: m[1])
        if cut < len(data):
            assert rec is not None and rec.bytes_discarded <= cut
        seen.add(len(got))
    assert seen == set(range(16))  # every count from none to all was reached


def test_strict_reading_still_refuses_a_truncated_bag_and_says_how_to_recover(tmp_path):
    bag = small_bag(tmp_path / "full")
    file = mcap_file(bag)
    file.write_bytes(file.read_bytes()[:-100])
    with pytest.raises(BagStorageError, match="recover=True"), BagReader(bag) as reader:
        list(reader.messages())
    with BagReader(bag, recover=True) as reader:  # metadata.yaml present, storage cut
        assert reader.recovery is not None and reader.message_count == 15
        assert reader.custom_data == {"k": "v"}


def test_compressed_chunks_are_recovered_up_to_the_cut(tmp_path):
    path = tmp_path / "zstd"
    w = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    w.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    with w:
        conn = w.add_connection(JS, "sensor_msgs/msg/JointState", typestore=TS)
        for n in range(40):
            w.write(conn, 100 + n, TS.serialize_cdr(joint_state(n), "sensor_msgs/msg/JointState"))
    data = mcap_file(path).read_bytes()
    for cut in [len(data), len(data) - 40, len(data) // 2, *range(0, len(data), 97)]:
        part = tmp_path / f"cut{cut}.mcap"
        part.write_bytes(data[:cut])
        try:
            with BagReader(part, recover=True) as reader:
                stamps = [m.timestamp_ns for m in reader.messages()]
        except BagStorageError:
            assert cut < 8 + 9 + int.from_bytes(data[9:17], "little")
            continue
        assert stamps == list(range(100, 100 + len(stamps)))
        if cut >= len(data) - 40:
            assert len(stamps) == 40  # the summary was cut, the one chunk is whole


def test_a_corrupt_chunk_in_the_middle_is_skipped(tmp_path):
    bag = small_bag(tmp_path / "full")
    file = mcap_file(bag)
    scan = scan_mcap(file)
    fifth = scan.entries[5]
    scan.close()
    data = bytearray(file.read_bytes())
    # break the chunk record framing of message 5's chunk: its inner record length
    pos = fifth[4] - 22 - 9
    data[pos + 1 : pos + 9] = (10**6).to_bytes(8, "little")
    cut = tmp_path / "bad"
    killed_copy(file, cut)
    (cut / "bad.mcap").write_bytes(bytes(data))
    with BagReader(cut, recover=True) as reader:
        stamps = [m.timestamp_ns for m in reader.messages()]
        rec = reader.recovery
    assert fifth[0] not in stamps and len(stamps) == 14
    assert rec.bytes_discarded > 0 and rec.indexed  # the footer is intact


# ------------------------------------------------------------------ sessions


def test_identify_works_on_a_killed_session(tmp_path):
    """read_session / reidentify_from_bag (identify --bag, the Identify service) on a killed bag."""
    from xyt_core.identification.solver import identify_self_calibration
    from xyt_core.protocol.synthetic import self_calibration_dataset

    syn = self_calibration_dataset(seed=5)
    csv = read_dataset(syn.write_csv(tmp_path / "self.csv"))
    full = write_session_bag(tmp_path / "full", csv, custom_data={"self.seed": "23"})
    data = mcap_file(full).read_bytes()
    killed = killed_copy(mcap_file(full), tmp_path / "killed", size=int(len(data) * 0.7))
    session = read_session(killed)
    n = len(session.dataset)
    assert session.recovery is not None and 0 < n < len(csv)
    assert session.dataset.truncated and "recovered" in session.dataset.metadata
    np.testing.assert_array_equal(session.dataset.x, csv.x[:n])
    np.testing.assert_array_equal(session.dataset.theta, csv.theta[:n])
    again = reidentify_from_bag(killed)  # seed from the metadata record in the .mcap
    assert again.seed == 23
    direct = identify_self_calibration(csv.x[:n], csv.y[:n], csv.theta[:n], seed=23)
    np.testing.assert_array_equal(again.values, direct.values)


# ------------------------------------------------------------------ fuzzing


@FUZZ
@given(st.binary(max_size=2000))
def test_random_bytes_after_the_magic_never_raise_anything_else(tmp_path, blob):
    file = tmp_path / "fuzz.mcap"
    file.write_bytes(MCAP_MAGIC + blob)
    try:
        with BagReader(file, recover=True) as reader:
            for _ in reader.messages():
                pass
    except BagError:
        pass


@FUZZ
@given(st.binary(max_size=3000))
def test_random_records_after_a_valid_header_never_raise_anything_else(tmp_path, blob):
    base = tmp_path / "base"
    if not base.exists():
        small_bag(base, count=1)
    good = mcap_file(base).read_bytes()
    header_end = 8 + 9 + int.from_bytes(good[9:17], "little")
    file = tmp_path / "fuzz.mcap"
    file.write_bytes(good[:header_end] + blob)
    try:
        with BagReader(file, recover=True) as reader:
            assert reader.recovery is not None
            for _ in reader.messages():
                pass
    except BagError:
        pass


@FUZZ
@given(data=st.data())
def test_corrupted_bags_never_raise_anything_else(tmp_path, data):
    base = tmp_path / "base"
    if not base.exists():
        small_bag(base)
    good = mcap_file(base).read_bytes()
    raw = bytearray(good)
    for _ in range(data.draw(st.integers(1, 8))):
        i = data.draw(st.integers(0, len(raw) - 1))
        raw[i] = data.draw(st.integers(0, 255))
    cut = data.draw(st.integers(0, len(raw)))
    file = tmp_path / "corrupt.mcap"
    file.write_bytes(bytes(raw[:cut]))
    for recover in (True, False):
        try:
            with BagReader(file, recover=recover) as reader:
                for m in reader.messages():
                    # rosbags writes chunks without CRC: a flipped byte in a topic
                    # name or a value is not detectable, only never a crash
                    assert isinstance(m.topic, str) and m.message is not None
        except BagError:
            pass


def test_hypothesis_version_is_reported():
    assert hypothesis.__version__
