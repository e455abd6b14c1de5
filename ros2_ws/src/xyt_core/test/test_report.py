"""Run report: YAML, dataset copy, Markdown summary with the right numbers, readable PNGs."""

import math

import matplotlib.image
import numpy as np
import pytest
from xyt_core.identification.solver import identify_classical, identify_self_calibration
from xyt_core.model.iso9283 import ValidationSummary, iso9283_summary
from xyt_core.model.kinematics import ScaleFactor
from xyt_core.model.paper import (
    PAPER_CAMERA,
    PAPER_CLASSICAL_POINTS_PX,
    PAPER_SELF_CALIBRATION,
    PAPER_SELF_POINTS_M,
)
from xyt_core.model.parameters import format_parameter
from xyt_core.protocol.synthetic import classical_dataset, self_calibration_dataset
from xyt_core.records.calibration import Calibration, read_calibration
from xyt_core.records.report import RunReport, parameter_table

TRUTH = {
    "gamma": PAPER_SELF_CALIBRATION.gamma,
    "length": PAPER_SELF_CALIBRATION.length,
    "tau": PAPER_SELF_CALIBRATION.tau,
    "scale": PAPER_CAMERA.scale,
    "zeta": PAPER_CAMERA.zeta,
    "u0": PAPER_CAMERA.u0,
    "v0": PAPER_CAMERA.v0,
}


@pytest.fixture(scope="module")
def calibrations(tmp_path_factory):
    d = tmp_path_factory.mktemp("data")
    self_data = self_calibration_dataset(seed=3)
    self_csv = self_data.write_csv(d / "self.csv")
    self_cal = Calibration.from_identification(
        identify_self_calibration(self_data.x, self_data.y, self_data.theta, seed=0),
        scale=PAPER_CAMERA.scale,
        dataset_path=str(self_csv),
    )
    cla = classical_dataset(PAPER_SELF_CALIBRATION, n_measurements=400, seed=4)
    cla_cal = Calibration.from_identification(
        identify_classical(cla.x, cla.y, cla.theta, cla.u, cla.v, PAPER_CAMERA.scale, seed=0)
    )
    return self_data, self_csv, self_cal, cla, cla_cal


def _png_ok(path):
    img = matplotlib.image.imread(path)
    assert img.shape[0] > 300 and img.shape[1] > 600
    assert img[..., :3].std() > 0.05  # not blank


def test_format_parameter_uses_um_and_degrees():
    assert format_parameter("length", 86.9e-6, 0.05e-6) == "L = 86.900 ± 0.050 µm"
    assert format_parameter("gamma", math.radians(-0.55)) == "γ = -0.5500 deg"
    assert format_parameter("u0", 841.093, 0.2) == "u0 = 841.093 ± 0.200 px"


def test_parameter_table_reports_error_in_sigma(calibrations):
    _, _, self_cal, _, _ = calibrations
    rows = parameter_table(self_cal, TRUTH, {"length": 86.9e-6})
    assert [r[0] for r in rows] == ["γ", "L", "τ"]
    length = rows[1]
    assert float(length[2]) == pytest.approx(self_cal.length * 1e6, abs=1e-3)
    assert float(length[4]) == pytest.approx(86.9)
    ratio = (self_cal.length - TRUTH["length"]) / self_cal.sigma("length")
    assert float(length[6]) == pytest.approx(ratio, abs=0.01)
    assert abs(ratio) < 3


def test_report_folder_has_everything(tmp_path, calibrations):
    self_data, self_csv, self_cal, cla, cla_cal = calibrations
    report = RunReport(tmp_path, "demo", truth=TRUTH)
    report.add_scale(
        ScaleFactor(0.9381e-6, 0.0004e-6, 0.9380e-6, 0.0003e-6, 0.9382e-6, 0.0003e-6, 10, 10), 21
    )
    copied = report.add_dataset(self_csv)
    assert copied.read_text() == self_csv.read_text()
    yaml_path = report.add_calibration(self_cal, self_data.x, self_data.y, self_data.theta)
    assert read_calibration(yaml_path).length == pytest.approx(self_cal.length)
    report.add_calibration(cla_cal, cla.x, cla.y, cla.theta, cla.u, cla.v)

    rng = np.random.default_rng(0)
    self_att = [np.array(p) + rng.normal(0, 0.2e-6, (30, 2)) + 0.5e-6 for p in PAPER_SELF_POINTS_M]
    self_val = ValidationSummary(
        "self", "robot", iso9283_summary(PAPER_SELF_POINTS_M, self_att), PAPER_CAMERA.scale
    )
    report.add_validation(self_val)
    cla_att = [np.array(p) + rng.normal(0, 0.15, (30, 2)) for p in PAPER_CLASSICAL_POINTS_PX]
    cla_val = ValidationSummary(
        "classical", "image", iso9283_summary(PAPER_CLASSICAL_POINTS_PX, cla_att), 0.9379e-6
    )
    report.add_validation(cla_val)
    summary = report.write_summary().read_text()

    names = sorted(p.name for p in report.path.iterdir())
    assert names == sorted(
        [
            "summary.md",
            "self.csv",
            "calibration-self.yaml",
            "calibration-classical.yaml",
            "calibration-self.urdf",
            "calibration-classical.urdf",
            "self-calibration.png",
            "classical-residuals.png",
            "iso9283-self.png",
            "iso9283-classical.png",
        ]
    )
    for png in report.path.glob("*.png"):
        _png_ok(png)
    # The numbers in the summary are the ones computed.
    assert f"{self_cal.length * 1e6:.3f}" in summary
    assert f"AP = {self_val.ap_max_m * 1e6:.3f} µm" in summary
    assert f"RP = {cla_val.rp_max_m * 1e6:.3f} µm" in summary
    assert "paper: AP ≈ 3 µm, RP ≈ 0.8 µm" in summary
    assert "paper: AP ≈ 5 µm, RP ≈ 0.5 µm" in summary
    assert self_val.ap_max_m == pytest.approx(math.hypot(0.5e-6, 0.5e-6), abs=0.15e-6)
    assert cla_val.to_m(1.0) == 0.9379e-6
    assert summary.index("Scale factor") < summary.index("Self-calibration")
    assert summary.index("Self-calibration") < summary.index("Classical calibration")


def test_two_reports_in_the_same_second_get_their_own_folders(tmp_path):
    a = RunReport(tmp_path, "x")
    b = RunReport(tmp_path, "x")
    assert a.path != b.path and a.path.is_dir() and b.path.is_dir()
    assert "x" in a.write_summary().read_text()
