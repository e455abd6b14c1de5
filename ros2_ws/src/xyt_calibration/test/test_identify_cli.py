"""The ``identify`` command: tables, JSON, row selection, one-line errors with exit 2."""

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from xyt_calibration.identify_cli import main
from xyt_core.protocol.synthetic import classical_dataset, self_calibration_dataset
from xyt_core.records.dataset import DatasetWriter

PKG = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    root = tmp_path_factory.mktemp("cli")
    self_data = self_calibration_dataset(seed=8)
    classical = classical_dataset(seed=8, n_measurements=300)
    return {
        "self": self_data.write_csv(root / "self.csv"),
        "classical": classical.write_csv(root / "classical.csv"),
        "self_data": self_data,
        "classical_data": classical,
        "root": root,
    }


def test_self_table(files, capsys):
    assert main(["--method", "self", "--dataset", str(files["self"])]) == 0
    out = capsys.readouterr()
    assert "self-calibration (eq. 2)" in out.out
    assert "72 measurements" in out.out
    line = next(ln for ln in out.out.splitlines() if ln.strip().startswith("L "))
    value = float(line.split()[1])
    assert value == pytest.approx(86.9, abs=0.2)  # µm
    assert " µm " in line and "+/-" in line
    assert "τ " in out.out and "deg" in out.out
    assert "identifiability: ok" in out.out
    assert out.err == ""


def test_classical_json(files, capsys):
    path = str(files["classical"])
    assert main(["--method", "classical", "--dataset", path, "--json", "--seed", "3"]) == 0
    out = capsys.readouterr().out
    assert len(out.strip().splitlines()) == 1
    res = json.loads(out)
    assert res["method"] == "classical" and res["seed"] == 3
    assert res["values"]["length"] == pytest.approx(17.027e-6, abs=0.05e-6)
    assert res["values"]["u0"] == pytest.approx(841.093, abs=0.5)
    assert res["std_dev"]["u0"] > 0
    assert res["scale_m_per_px"] == 0.9379e-6
    assert res["identifiable"] is True
    assert res["dataset"] == path


def test_scale_option_overrides_metadata(files, capsys):
    path = str(files["classical"])
    assert main(["--method", "classical", "--dataset", path, "--json", "--scale", "1e-6"]) == 0
    assert json.loads(capsys.readouterr().out)["scale_m_per_px"] == 1e-6


def test_mixed_file_and_missing_centroids(files, capsys):
    path = files["root"] / "mixed.csv"
    d = files["classical_data"]
    with DatasetWriter(path, sequence="classical", scale_m_per_px=d.camera.scale) as w:
        w.append(pose=0, x=0.0, y=0.0, theta=0.0, u=1.0, v=1.0, sequence="scale")
        for n in range(len(d)):
            found = n % 50 != 7
            w.append(pose=n, x=d.x[n], y=d.y[n], theta=d.theta[n],
                     u=d.u[n] if found else None, v=d.v[n] if found else None)  # fmt: skip
    assert main(["--method", "classical", "--dataset", str(path), "--json"]) == 0
    out = capsys.readouterr()
    assert json.loads(out.out)["n_measurements"] == 300 - 6
    assert "using the 300 'classical' samples of 301" in out.err
    assert "skipped 6 samples without a centroid" in out.err


def one_line_error(capsys, argv, pattern):
    assert main(argv) == 2
    out = capsys.readouterr()
    assert out.out == ""
    lines = out.err.strip().splitlines()
    assert len(lines) == 1, out.err
    assert lines[0].startswith("identify: error: ")
    assert pattern in lines[0], lines[0]
    assert "Traceback" not in out.err


def test_errors_are_one_line_exit_2(files, capsys, tmp_path):
    one_line_error(capsys, ["--method", "self", "--dataset", str(tmp_path / "none.csv")],
                   "No such file")  # fmt: skip
    one_line_error(capsys, ["--method", "self", "--dataset", str(files["classical"])],
                   "no 'self' samples")  # fmt: skip
    one_line_error(capsys, ["--method", "fast", "--dataset", "x"], "invalid choice")
    one_line_error(capsys, ["--dataset", "x"], "--method")
    one_line_error(capsys, ["--method", "self", "--dataset", str(files["self"]), "--scale", "-1"],
                   "--scale must be finite and > 0")  # fmt: skip
    bad = tmp_path / "bad.csv"
    bad.write_text(files["self"].read_text().replace(",self,5,", ",self,x5,"))
    one_line_error(capsys, ["--method", "self", "--dataset", str(bad)],
                   "bad.csv:13: column pose: not an integer")  # fmt: skip
    few = tmp_path / "few.csv"
    with DatasetWriter(few, sequence="self") as w:
        for k in range(2):
            w.append(pose=k, x=0.0, y=0.0, theta=float(k))
    one_line_error(capsys, ["--method", "self", "--dataset", str(few)], "at least 3")
    noscale = tmp_path / "noscale.csv"
    with DatasetWriter(noscale, sequence="classical") as w:
        w.append(pose=0, x=0.0, y=0.0, theta=0.0, u=1.0, v=1.0)
    one_line_error(capsys, ["--method", "classical", "--dataset", str(noscale)], "--scale")


def test_not_identifiable_is_shown_as_warning(tmp_path, capsys):
    d = self_calibration_dataset(thetas=np.full(20, 1.0), seed=1)
    path = d.write_csv(tmp_path / "flat.csv")
    assert main(["--method", "self", "--dataset", str(path)]) == 0
    out = capsys.readouterr().out
    assert "identifiability: WARNING: " in out and "Theta spans only" in out


@pytest.mark.ros
def test_runs_as_a_program(files):
    # the source tree of this package and the ROS-free ones below it: no ROS needed
    src = [PKG, PKG.parent / "xyt_core"]
    env = {"PYTHONPATH": os.pathsep.join(map(str, src)), "PATH": "/usr/bin:/bin"}
    proc = subprocess.run(
        [sys.executable, "-m", "xyt_calibration.identify_cli", "--method", "self",
         "--dataset", str(files["self"]), "--json"],
        capture_output=True, text=True, timeout=60, env=env,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    res = json.loads(proc.stdout)
    assert math.isfinite(res["values"]["tau"])
    proc = subprocess.run(
        [sys.executable, "-m", "xyt_calibration.identify_cli", "--method", "self"],
        capture_output=True, text=True, timeout=60, env=env,
    )  # fmt: skip
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1
