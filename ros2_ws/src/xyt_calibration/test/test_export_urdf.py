"""`self_calib export-urdf`: the stage URDF of a calibration, written without a ROS graph."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import xyt_calibration
from xyt_core.model.kinematics import JointLimits
from xyt_core.model.paper import PAPER_CAMERA
from xyt_core.model.urdf import (
    calibration_urdf,
)
from xyt_core.records.calibration import Calibration, read_calibration, write_calibration
from xyt_core.records.store import CalibrationStore

pytestmark = pytest.mark.ros


def _classical(gamma: float, length: float, tau: float) -> Calibration:
    """A classical calibration with the paper's image frame (the URDF's camera link)."""
    cam = PAPER_CAMERA
    return Calibration(
        method="classical", gamma=gamma, length=length, tau=tau,
        scale=cam.scale, zeta=cam.zeta, u0=cam.u0, v0=cam.v0,
    )  # fmt: skip


def _run_self_calib(*args: str) -> subprocess.CompletedProcess:
    """self_calib in a child process; it must not import rclpy (no ROS graph needed)."""
    source = str(Path(xyt_calibration.__file__).resolve().parents[1])
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([source, os.environ.get("PYTHONPATH", "")]))
    code = (
        "import sys\n"
        "from xyt_calibration.self_calib import main\n"
        "try:\n"
        "    rc = main(['self_calib', *sys.argv[1:]])\n"
        "except SystemExit as exc:\n"
        "    rc = exc.code\n"
        "assert 'rclpy' not in sys.modules, 'self_calib imported rclpy'\n"
        "sys.exit(rc)\n"
    )
    return subprocess.run(
        [sys.executable, "-c", code, *args], capture_output=True, text=True, env=env, timeout=120
    )


def test_export_urdf_cli_writes_the_calibration(tmp_path):
    yaml_path = write_calibration(
        tmp_path / "in" / "calibration.yaml", _classical(-0.012, 43.1e-6, 1.234)
    )
    out = tmp_path / "out" / "stage.urdf"
    done = _run_self_calib("export-urdf", "--calibration", str(yaml_path), "-o", str(out))
    assert done.returncode == 0, done.stdout + done.stderr
    assert str(out) in done.stdout
    # the same text as the module gives (whose kinematics test_urdf checks with yourdfpy)
    assert out.read_text() == calibration_urdf(read_calibration(yaml_path)).xml


def test_export_urdf_cli_help_and_errors(tmp_path):
    done = _run_self_calib("export-urdf", "--help")
    assert done.returncode == 0 and "usage" in done.stdout
    assert "--calibration" in done.stdout
    missing = tmp_path / "missing.yaml"
    done = _run_self_calib("export-urdf", "--calibration", str(missing))
    assert done.returncode == 1 and str(missing) in done.stderr and done.stdout == ""
    # No --calibration and an empty store: the nominal URDF on stdout, with notes.
    done = _run_self_calib("export-urdf", "--store", str(tmp_path / "empty"))
    assert done.returncode == 0, done.stderr
    assert done.stdout == calibration_urdf(None).xml
    assert "no active calibration" in done.stderr and "nominal" in done.stderr


def test_export_urdf_cli_reads_the_store_and_driver_config(tmp_path):
    store = CalibrationStore(tmp_path / "store")
    cal = _classical(0.004, 90.2e-6, -2.5)
    store.save(cal)
    driver = tmp_path / "driver.yaml"
    driver.write_text(
        "driver_node:\n  ros__parameters:\n    x_min: -1.0e-3\n    x_max: 1.0e-3\n"
        "    y_min: -2.0e-3\n    y_max: 2.0e-3\n    theta_min: -1.0\n    theta_max: 1.0\n"
    )
    out = tmp_path / "stage.urdf"
    done = _run_self_calib(
        "export-urdf", "--store", str(store.directory), "--driver-config", str(driver), "-o",
        str(out),
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    limits = JointLimits(-1e-3, 1e-3, -2e-3, 2e-3, -1.0, 1.0)
    assert out.read_text() == calibration_urdf(cal, limits).xml
