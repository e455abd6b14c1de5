"""Every executable the packages declare is found as `ros2 run` finds it, and answers --help."""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("ament_index_python", reason="needs the ROS wheels (scripts/setup.sh)")

from xyt_testing.ros import executable_path  # noqa: E402

pytestmark = pytest.mark.ros

SRC = Path(__file__).resolve().parent.parent / "ros2_ws" / "src"


def declared_executables() -> list[tuple[str, str]]:
    """(package, executable) for every console_scripts entry of every ament_python package."""
    found = []
    for setup_py in sorted(SRC.glob("*/setup.py")):
        tree = ast.parse(setup_py.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Dict):
                for key, value in zip(node.keys, node.values, strict=True):
                    if isinstance(key, ast.Constant) and key.value == "console_scripts":
                        for entry in ast.literal_eval(value):
                            found.append((setup_py.parent.name, entry.split("=")[0].strip()))
    return found


def test_every_package_declares_executables():
    packages = {pkg for pkg, _ in declared_executables()}
    assert packages == {"xyt_driver", "xyt_vision", "xyt_calibration", "xyt_bags"}


@pytest.mark.parametrize(("package", "executable"), declared_executables())
def test_executable_resolves_and_answers_help(package, executable):
    path = executable_path(package, executable)
    assert path.parent == Path(path.parent.parent / package)
    proc = subprocess.run(
        [sys.executable, str(path), "--help"],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "usage" in (proc.stdout + proc.stderr).lower()
