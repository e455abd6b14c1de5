"""scripts/setup.sh: idempotent, and a bad environment ends it with a one-line reason."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parent.parent
SETUP = ROOT / "scripts" / "setup.sh"


def run_setup(env: dict[str, str], timeout: float = 600) -> subprocess.CompletedProcess[str]:
    clean = {k: v for k, v in os.environ.items() if not k.startswith(("VIRTUAL_ENV", "XYT_"))}
    return subprocess.run(
        ["bash", str(SETUP)], capture_output=True, text=True, timeout=timeout, env={**clean, **env}
    )


def test_second_run_skips_every_step():
    run_setup({})
    proc = run_setup({})
    assert proc.returncode == 0, proc.stderr
    assert "Python packages up to date" in proc.stdout
    assert "workspace build up to date" in proc.stdout


def test_wrong_python_ends_with_one_line():
    proc = run_setup({"XYT_PYTHON": "/nonexistent/python3.9"})
    assert proc.returncode == 1
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Python 3.11 or 3.12 is needed" in lines[0]


def test_no_network_for_pip_ends_with_one_line(tmp_path):
    proc = run_setup(
        {
            "XYT_VENV": str(tmp_path / "venv"),
            "PIP_INDEX_URL": "http://127.0.0.1:9/simple/",
            "PIP_NO_INDEX": "",
            "PIP_FIND_LINKS": "",
            "PIP_CONFIG_FILE": os.devnull,
            "PIP_RETRIES": "0",
            "PIP_TIMEOUT": "2",
        }
    )
    assert proc.returncode == 1
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "pip install failed" in lines[0], proc.stderr
    assert "Traceback" not in proc.stdout + proc.stderr
