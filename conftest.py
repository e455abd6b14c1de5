"""Repository-wide pytest set-up: shared helpers on sys.path, one ROS domain per test process."""

from __future__ import annotations

import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent
sys.path.insert(0, str(ROOT / "tests"))
# Without the built workspace the ROS-free modules still import from the source
# tree (last on the path: an installed workspace wins).
sys.path += [
    str(p) for p in sorted((ROOT / "ros2_ws" / "src").glob("xyt_*")) if (p / p.name).is_dir()
]

from xyt_calibration.ros_domain import claim_domain_id  # noqa: E402

# Claimed before any test imports rclpy, so every node of this run (in-process
# or child process, which inherit the environment) is on a private domain.
claim_domain_id()


@pytest.fixture
def ros() -> Iterator[object]:
    """An in-process rclpy node spinning in a background thread (see xyt_testing.ros)."""
    from xyt_testing.ros import RosHarness

    harness = RosHarness()
    try:
        yield harness
    finally:
        harness.close()


@pytest.fixture
def ros_sim_time() -> Iterator[object]:
    """Like `ros`, but the test node uses the simulated clock (/clock)."""
    from xyt_testing.ros import RosHarness

    harness = RosHarness(use_sim_time=True)
    try:
        yield harness
    finally:
        harness.close()
