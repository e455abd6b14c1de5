"""The emulate_controllers executable as its own process, driven from this one."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys

import pytest
import xyt_driver
from xyt_driver.axes import AxisTimeout, LinearAxis
from xyt_driver.emulate_controllers import main
from xyt_driver.pi_gcs import GcsConnection, GcsDevice

from conftest import TIMEOUT, fresh_link_dir

pytestmark = pytest.mark.ros

PACKAGE_ROOT = os.path.dirname(os.path.dirname(xyt_driver.__file__))


def _start(*args: str) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": PACKAGE_ROOT}
    return subprocess.Popen(
        [sys.executable, "-m", "xyt_driver.emulate_controllers", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )


def _stop(process: subprocess.Popen) -> int:
    process.send_signal(signal.SIGTERM)
    try:
        return process.wait(timeout=5)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait(timeout=5)
        raise


def test_json_ports_fault_cli_and_clean_exit():
    link_dir = fresh_link_dir()
    process = _start("--json", "--link-dir", link_dir, "--daisy-chain")
    try:
        info = json.loads(process.stdout.readline())
        assert info["pi_x"]["port"] == info["pi_y"]["port"] == os.path.join(link_dir, "pi")
        assert (info["pi_x"]["address"], info["pi_y"]["address"]) == (1, 2)
        conn = GcsConnection(info["pi_y"]["port"], timeout=TIMEOUT)
        axis = LinearAxis(GcsDevice(conn, 2), "stage_y_joint")
        axis.connect()
        assert "119000002" in axis.identity()
        assert main(["inject", "--link-dir", link_dir, "pi_y", "no_reply"]) == 0
        with pytest.raises(AxisTimeout, match="no reply"):
            axis.position()
        assert axis.position() == pytest.approx(0.0)
        assert main(["inject", "--control", info["control"], "pi_y", "error"]) == 1  # no code
        conn.close()
    finally:
        code = _stop(process)
    assert code == 0, process.stderr.read()
    assert not os.path.exists(link_dir)


def test_text_output_one_line_per_controller():
    link_dir = fresh_link_dir()
    process = _start("--link-dir", link_dir)
    try:
        lines = [process.stdout.readline().split() for _ in range(4)]
    finally:
        assert _stop(process) == 0
    assert lines == [
        ["pi_x", os.path.join(link_dir, "pi_x")],
        ["pi_y", os.path.join(link_dir, "pi_y")],
        ["mcs", os.path.join(link_dir, "mcs")],
        ["control", os.path.join(link_dir, "control.sock")],
    ]
