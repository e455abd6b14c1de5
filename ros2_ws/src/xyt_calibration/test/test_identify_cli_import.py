"""`identify` on a minimal bench export: x_m, y_m, theta_rad[, u_px, v_px] in any order."""

import json

import numpy as np
import pytest
from xyt_calibration.identify_cli import main
from xyt_core.model.paper import PAPER_CLASSICAL_KINEMATICS, PAPER_SELF_CALIBRATION
from xyt_core.protocol.synthetic import classical_dataset, self_calibration_dataset
from xyt_core.records.dataset import (
    DatasetError,
    read_dataset,
    rows_for_method,
)


def bench_csv(path, header, rows, metadata="", newline="\n", bom=False):
    """A bench export as a spreadsheet writes it: a header naming the columns, then rows."""
    text = newline.join([*([metadata] if metadata else []), ", ".join(header)])
    text += newline + newline.join(",".join(repr(float(v)) for v in row) for row in rows)
    path.write_bytes((b"\xef\xbb\xbf" if bom else b"") + (text + newline).encode())
    return path


def test_five_columns_in_any_order_identify_classical(tmp_path, capsys):
    d = classical_dataset(seed=4, n_measurements=300)
    header = ['"v_px"', "theta_rad", "x_m", " u_px ", "y_m"]
    rows = np.stack([d.v, d.theta, d.x, d.u, d.y], axis=-1)
    path = bench_csv(tmp_path / "bench.csv", header, rows, newline="\r\n", bom=True)
    data = read_dataset(path)
    assert data.columns == ("v_px", "theta_rad", "x_m", "u_px", "y_m")
    np.testing.assert_array_equal(data.u, d.u)
    np.testing.assert_array_equal(data.theta, d.theta)
    np.testing.assert_array_equal(data.index, np.arange(300))
    assert set(data.sequence.tolist()) == {""} and np.isnan(data.stamp).all()
    scale = repr(d.camera.scale)
    assert main(["--method", "classical", "--dataset", str(path), "--scale", scale, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    length = out["values"]["length"]
    assert length == pytest.approx(PAPER_CLASSICAL_KINEMATICS.length, rel=0.02)
    assert out["n_measurements"] == 300


def test_three_columns_are_a_self_calibration_dataset(tmp_path, capsys):
    d = self_calibration_dataset(seed=4)
    rows = np.stack([d.theta, d.x, d.y], axis=-1)
    path = bench_csv(tmp_path / "self.csv", ["theta_rad", "x_m", "y_m"], rows,
                     metadata="# scale_m_per_px: 9.379e-07")  # fmt: skip
    data = read_dataset(path)
    assert data.scale_m_per_px == pytest.approx(9.379e-7)
    assert np.isnan(data.u).all()
    assert main(["--method", "self", "--dataset", str(path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["values"]["length"] == pytest.approx(PAPER_SELF_CALIBRATION.length, rel=0.02)
    with pytest.raises(DatasetError, match="no u_px, v_px columns: a self-calibration dataset"):
        rows_for_method(data, "classical")
    rows, notes = rows_for_method(data, "self")
    assert len(rows) == len(d.x) and notes == []
