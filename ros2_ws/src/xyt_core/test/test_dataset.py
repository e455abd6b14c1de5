"""Dataset CSV: writer durability, exact round trip, metadata, errors naming the line."""

import datetime as dt
import math

import numpy as np
import pytest
from xyt_core.protocol.synthetic import self_calibration_dataset
from xyt_core.records.dataset import (
    COLUMNS,
    DatasetError,
    DatasetFormatError,
    DatasetWriter,
    read_dataset,
)


def write_sample(path, **kw):
    with DatasetWriter(path, sequence="self", scale_m_per_px=0.9379e-6, **kw) as w:
        w.append(pose=0, x=1e-4, y=2e-4, theta=0.1, u=511.25, v=383.5, servo_error=0.3, stamp=1.5)
        w.append(pose=1, x=1.1e-4, y=2.2e-4, theta=0.2)  # no centroid
        w.append(pose=2, cycle=3, x=-1e-4, y=0.0, theta=-0.3, u=1.0, v=2.0, sequence="validate")
    return path


def test_round_trip(tmp_path):
    created = dt.datetime(2025, 1, 31, 14, 3, 12, tzinfo=dt.UTC)
    path = write_sample(tmp_path / "a.csv", metadata={"operator": "ning", "note": "x: y"},
                        created=created)  # fmt: skip
    d = read_dataset(path)
    assert len(d) == 3
    assert d.metadata["format_version"] == "1"
    assert d.metadata["sequence"] == "self"
    assert d.metadata["created"] == "2025-01-31T14:03:12+00:00"
    assert d.metadata["operator"] == "ning"
    assert d.metadata["note"] == "x: y"
    assert "m" in d.metadata["units"]
    assert d.scale_m_per_px == 0.9379e-6
    np.testing.assert_array_equal(d.index, [0, 1, 2])
    np.testing.assert_array_equal(d.pose, [0, 1, 2])
    np.testing.assert_array_equal(d.cycle, [0, 0, 3])
    assert list(d.sequence) == ["self", "self", "validate"]
    assert d.sequences == ["self", "validate"]
    np.testing.assert_array_equal(d.x, [1e-4, 1.1e-4, -1e-4])
    np.testing.assert_array_equal(d.theta, [0.1, 0.2, -0.3])
    assert d.u[0] == 511.25 and math.isnan(d.u[1]) and math.isnan(d.servo_error[2])
    np.testing.assert_array_equal(d.has_centroid, [True, False, True])
    sub = d.select(d.sequence == "self")
    assert len(sub) == 2 and sub.metadata == d.metadata
    np.testing.assert_array_equal(d.lines, [9, 10, 11])  # 7 metadata lines, header


def test_exact_float_round_trip(tmp_path):
    syn = self_calibration_dataset(seed=11)
    d = read_dataset(syn.write_csv(tmp_path / "s.csv"))
    for name in ("x", "y", "theta", "u", "v", "servo_error"):
        np.testing.assert_array_equal(getattr(d, name), getattr(syn, name))


def test_header_layout(tmp_path):
    lines = write_sample(tmp_path / "a.csv").read_text().splitlines()
    header = [i for i, line in enumerate(lines) if not line.startswith("#")][0]
    assert all(line.startswith("# ") and ": " in line for line in lines[:header])
    assert lines[header] == ",".join(COLUMNS)
    assert lines[header + 2] == "1,self,1,0,0.00011,0.00022,0.2,,,,"


def test_each_sample_is_on_disk_before_close(tmp_path):
    path = tmp_path / "live.csv"
    w = DatasetWriter(path, sequence="classical")
    assert len(read_dataset(path)) == 0
    w.append(pose=0, x=0.0, y=0.0, theta=0.0, u=1.0, v=2.0)
    assert len(read_dataset(path)) == 1  # readable while the writer is open
    w.append(pose=1, x=0.0, y=0.0, theta=0.0)
    assert w.count == 2
    assert len(read_dataset(path)) == 2
    w.close()
    with pytest.raises(ValueError, match="closed"):
        w.append(pose=2, x=0.0, y=0.0, theta=0.0)


def test_interrupted_last_line_is_dropped(tmp_path):
    path = write_sample(tmp_path / "a.csv")
    with open(path, "a") as f:
        f.write("3,self,3,0,0.0001")  # the writer died mid-row
    d = read_dataset(path)
    assert len(d) == 3 and d.truncated
    assert not read_dataset(write_sample(tmp_path / "b.csv")).truncated


@pytest.mark.parametrize(
    ("row", "message"),
    [
        ("3,self,3,0,abc,0,0,,,,", r"a\.csv:10: column x_m: not a number: 'abc'"),
        ("3,self,3,0,0,0,,,,,", r"a\.csv:10: column theta_rad: not a number"),
        ("3,self,3,0,0,0,0,,,", r"a\.csv:10: expected 11 fields, got 10"),
        ("x,self,3,0,0,0,0,,,,", r"a\.csv:10: column index: not an integer"),
        ("3,self,3,0,nan,0,0,,,,", r"a\.csv:10: column x_m: not finite"),
    ],
)
def test_malformed_rows_name_the_line(tmp_path, row, message):
    path = write_sample(tmp_path / "a.csv")
    with open(path, "a") as f:
        f.write(row + "\n")
    with pytest.raises(DatasetFormatError, match=message):
        read_dataset(path)
    assert issubclass(DatasetFormatError, DatasetError)
    assert issubclass(DatasetError, ValueError)


def test_bad_header_and_version(tmp_path):
    p = tmp_path / "h.csv"
    p.write_text("# format_version: 1\nindex,x,y\n")
    with pytest.raises(DatasetFormatError, match=r"h\.csv:2: header row must be"):
        read_dataset(p)
    p.write_text("# format_version: 2\n" + ",".join(COLUMNS) + "\n")
    with pytest.raises(DatasetFormatError, match="format_version '2' is not supported"):
        read_dataset(p)
    p.write_text("# only comments\n")
    with pytest.raises(DatasetFormatError, match="no header row"):
        read_dataset(p)


def test_writer_refuses_to_overwrite_and_bad_values(tmp_path):
    path = write_sample(tmp_path / "a.csv")
    with pytest.raises(FileExistsError):
        DatasetWriter(path, sequence="self")
    with DatasetWriter(path, sequence="self", overwrite=True) as w:
        with pytest.raises(ValueError, match="joint y is not finite"):
            w.append(pose=0, x=0.0, y=math.nan, theta=0.0)
    with pytest.raises(ValueError, match="sequence name"):
        DatasetWriter(tmp_path / "b.csv", sequence="a,b")
    with pytest.raises(ValueError, match="metadata key"):
        DatasetWriter(tmp_path / "c.csv", sequence="self", metadata={"bad key": "v"})
    with pytest.raises(ValueError, match="one line"):
        DatasetWriter(tmp_path / "d.csv", sequence="self", metadata={"k": "a\nb"})
