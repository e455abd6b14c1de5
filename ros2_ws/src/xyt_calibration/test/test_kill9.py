"""kill -9 of calibration_node at pose 6 of 12 of a self-calibration: what was recorded
before the kill survives it.

The CSV keeps every published sample but at most one, and the session bag,
recovered record by record, loses at most the last second.
"""

from __future__ import annotations

import pytest

pytest.importorskip("xyt_interfaces", reason="needs the built workspace (scripts/setup.sh)")

from xyt_calibration.drills import kill9_session  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.slow]


def test_a_killed_session_keeps_its_csv_and_its_bag(tmp_path):
    got = kill9_session(tmp_path, poses=12, kill_at=6)
    assert got["published"] >= 6
    assert got["csv_samples_lost"] <= 1, got
    assert got["bag_seconds_lost"] <= 1.0, got
    assert got["bag_measurements"] >= got["csv_samples"] - 1, got
