"""Dataset import format and reader limits (a hostile file is refused, not read whole)."""

import os

import pytest
from xyt_core.records import dataset
from xyt_core.records.dataset import (
    COLUMNS,
    DatasetError,
    DatasetFormatError,
    read_dataset,
    rows_for_method,
)
from xyt_core.records.text import MESSAGE_LIMIT


def bench_csv(path, header, rows, metadata="", newline="\n", bom=False):
    lines = [metadata] if metadata else []
    lines.append(", ".join(header))
    lines += [",".join(repr(float(v)) for v in row) for row in rows]
    text = newline.join(lines) + newline
    path.write_bytes((b"\xef\xbb\xbf" if bom else b"") + text.encode())
    return path


@pytest.mark.parametrize(
    ("header", "match"),
    [
        ("x_m,y_m,theta_rad,SECRET", "column 4 is none of them"),
        ("x_m,y_m,u_px,v_px", "theta_rad missing"),
        ("x_m,y_m,theta_rad,u_px", "u_px and v_px go together"),
        ("x_m,y_m,theta_rad,x_m", "named twice"),
    ],
)
def test_unusable_headers_are_refused_clearly(tmp_path, header, match):
    p = tmp_path / "h.csv"
    p.write_text(header + "\n1,2,3,4\n")
    with pytest.raises(DatasetFormatError, match=match) as info:
        read_dataset(p)
    assert "h.csv:1: " in str(info.value)
    assert "SECRET" not in str(info.value).split("h.csv:1: ")[1]


def test_classical_rows_need_a_centroid(tmp_path):
    p = tmp_path / "empty_uv.csv"
    p.write_text("x_m,y_m,theta_rad,u_px,v_px\n0,0,0,,\n1e-6,0,0.1,,\n")
    with pytest.raises(DatasetError, match="no 'classical' samples with a measured centroid"):
        rows_for_method(read_dataset(p), "classical")


def test_limits_are_checked_before_parsing(tmp_path, monkeypatch):
    p = tmp_path / "rows.csv"
    p.write_text("x_m,y_m,theta_rad\n" + "0,0,0\n" * 20)
    monkeypatch.setattr(dataset, "MAX_ROWS", 10)
    with pytest.raises(DatasetFormatError, match=r"21 lines .* limit of 10 \(MAX_ROWS\)"):
        read_dataset(p)
    monkeypatch.setattr(dataset, "MAX_FILE_BYTES", 50)
    with pytest.raises(DatasetFormatError, match="limit of 50 bytes"):
        read_dataset(p)


def test_bad_files_are_dataset_errors_without_content(tmp_path):
    fifo = tmp_path / "fifo.csv"
    os.mkfifo(fifo)
    with pytest.raises(DatasetFormatError, match="not a regular file"):
        read_dataset(fifo)
    binary = tmp_path / "bin.csv"
    binary.write_bytes(b"\x80" * 3000 + b"\n")
    with pytest.raises(DatasetFormatError, match="not UTF-8"):
        read_dataset(binary)
    long_header = tmp_path / "long.csv"
    long_header.write_text("SECRET\x1b[2J" * 300 + "\n")
    with pytest.raises(DatasetFormatError) as info:
        read_dataset(long_header)
    assert "SECRET" not in str(info.value) and len(str(info.value)) <= MESSAGE_LIMIT
    p = tmp_path / "cell.csv"
    p.write_text("x_m,y_m,theta_rad\n" + "9" * 3000 + "x,0,0\n")
    with pytest.raises(DatasetFormatError, match=r"cell.csv:2: column x_m: not a number") as info:
        read_dataset(p)
    assert len(str(info.value)) <= MESSAGE_LIMIT


def test_values_a_dataset_cannot_hold_are_refused(tmp_path):
    base = ",".join(COLUMNS) + "\n"
    huge = "9" * 400
    p = tmp_path / "a.csv"
    p.write_text(base + f"{huge},self,0,0,0,0,0,,,,\n")
    with pytest.raises(DatasetFormatError, match="column index: larger than"):
        read_dataset(p)
    p.write_text(base + "0,se\x00lf,0,0,0,0,0,,,,\n")
    with pytest.raises(DatasetFormatError, match="column sequence"):
        read_dataset(p)
    p.write_text(base + "0,self,0,0,1e400,0,0,,,,\n")
    with pytest.raises(DatasetFormatError, match="column x_m: not finite"):
        read_dataset(p)
    p.write_text("# scale_m_per_px: -1.0\n" + base)
    with pytest.raises(DatasetFormatError, match="scale_m_per_px must be > 0"):
        read_dataset(p).scale_m_per_px  # noqa: B018
    p.write_text("# scale_m_per_px: nan\n" + base)
    assert read_dataset(p).scale_m_per_px is None
