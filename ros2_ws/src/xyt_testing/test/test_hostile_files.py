"""Links out of the roots, the swap race and the YAML bomb through the one reader (no ROS)."""

from __future__ import annotations

import pytest
from xyt_testing.hostile_files import (
    RACE_MAX_FACTOR,
    bomb_calibration,
    link_escapes,
    race_escapes,
    yaml_bomb_seconds,
)


def test_no_link_out_of_the_roots_is_followed(tmp_path):
    escapes = link_escapes(tmp_path)
    assert set(escapes) == {"active_link", "history_link", "named_link", "folder_link"}
    assert not any(escapes.values()), escapes


@pytest.mark.parametrize("kind", ["calibration", "dataset", "folder"])
def test_a_file_swapped_for_a_link_out_while_loaded_is_never_served(tmp_path, kind):
    tally = race_escapes(tmp_path, tries=500, kind=kind)
    assert 500 <= tally.tries <= 500 * RACE_MAX_FACTOR and tally.escapes == 0, tally
    # the race was real: the file was swapped many times, and loads got both answers
    assert tally.swaps >= 50 and tally.refused > 0 and tally.inside > 0, tally


def test_a_yaml_bomb_is_refused_with_the_file_named(tmp_path):
    assert bomb_calibration().count("*a") == 8 * 9  # 9 ** 9 strings once expanded
    _seconds, message = yaml_bomb_seconds(tmp_path)
    assert "calibration.yaml" in message and "aliases expanded" in message
