"""A bag folder's files are its own: no link out (hidden names too), no file text in errors."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from xyt_bags.bag_format import BagMetadataError, BagStorageError
from xyt_bags.bag_reader import BagReader
from xyt_bags.bag_typestore import default_message, ns_to_stamp
from xyt_bags.bag_writer import BagWriter

JS = "/xyt/joint_states"
SECRET = "s3cr3t-line-of-another-file"


def bag(path: Path, count: int = 5) -> Path:
    with BagWriter(path, flush_period_s=0.0) as w:
        w.add_topic(JS, "sensor_msgs/msg/JointState")
        for n in range(count):
            msg = default_message(
                "sensor_msgs/msg/JointState",
                header=default_message("std_msgs/msg/Header", stamp=ns_to_stamp(1000 + n)),
                name=["x", "y", "theta"],
                position=np.array([n * 1e-6, 2.0, 3.0]),
            )
            w.write(JS, msg, 1000 + 10 * n)
    return path


@pytest.fixture
def planted(tmp_path):
    """sessions/b whose storage file is `.x.mcap`, a link to an outside bag's file."""
    outside = bag(tmp_path / "outside-bag", count=7)
    b = bag(tmp_path / "sessions" / "b", count=3)
    (mcap,) = b.glob("*.mcap")
    (outside_mcap,) = outside.glob("*.mcap")
    mcap.unlink()
    (b / ".x.mcap").symlink_to(outside_mcap)
    meta = b / "metadata.yaml"
    meta.write_text(meta.read_text().replace(mcap.name, ".x.mcap"))
    assert ".x.mcap" in meta.read_text()
    return b


def test_a_hidden_storage_file_linking_out_is_refused_when_listed(planted):
    with pytest.raises(BagStorageError, match=r"\.x\.mcap.*symbolic link"):
        BagReader(planted).open()


def test_a_hidden_storage_file_linking_out_is_refused_by_the_recovery_scan(planted):
    (planted / "metadata.yaml").unlink()
    with pytest.raises(BagStorageError, match=r"\.x\.mcap.*symbolic link"):
        BagReader(planted, recover=True).open()


def test_a_regular_hidden_storage_file_is_read(planted):
    target = (planted / ".x.mcap").resolve()
    (planted / ".x.mcap").unlink()
    shutil.copyfile(target, planted / ".x.mcap")
    with BagReader(planted) as reader:
        assert reader.storage_files == [planted / ".x.mcap"] and JS in reader.topics


def test_metadata_that_links_out_is_refused(tmp_path):
    b = bag(tmp_path / "b")
    real = tmp_path / "elsewhere.yaml"
    (b / "metadata.yaml").rename(real)
    (b / "metadata.yaml").symlink_to(real)
    with pytest.raises(BagStorageError, match="metadata.yaml.*symbolic link"):
        BagReader(b)


@pytest.mark.parametrize(
    "text, problem",
    [
        (f"rosbag2_bagfile_information: [\n{SECRET}\n", "not valid YAML at line"),
        (f"a: 1\na: 2\n{SECRET}: 3\n", "'a' given twice at line 2"),
        ("x: &x [1, *x]\n", "refers to itself"),
    ],
)
def test_a_metadata_error_names_the_file_never_its_text(tmp_path, text, problem):
    b = bag(tmp_path / "b")
    (b / "metadata.yaml").write_text(text)  # e.g. a hard link to any file of the machine
    with pytest.raises(BagMetadataError) as err:
        BagReader(b)
    message = str(err.value)
    assert "metadata.yaml" in message and problem in message, message
    assert SECRET not in message
