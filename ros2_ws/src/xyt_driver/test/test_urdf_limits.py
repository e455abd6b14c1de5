"""The stage URDF's nominal joint limits and velocities are those of the driver's configuration."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from xyt_core.model.urdf import DRIVER_LIMITS, DRIVER_VELOCITIES, limits_from_driver_config

DRIVER_YAML = Path(__file__).resolve().parents[1] / "config" / "driver.yaml"


def test_driver_limits_are_those_of_the_driver_configuration():
    assert limits_from_driver_config(DRIVER_YAML) == DRIVER_LIMITS
    params = yaml.safe_load(DRIVER_YAML.read_text())["driver_node"]["ros__parameters"]
    assert tuple(params[f"{j}_velocity"] for j in ("x", "y", "theta")) == DRIVER_VELOCITIES


def test_limits_from_a_bad_driver_configuration_name_the_key(tmp_path):
    bad = tmp_path / "driver.yaml"
    bad.write_text("driver_node:\n  ros__parameters:\n    x_min: -1.0e-3\n    x_max: high\n")
    with pytest.raises(ValueError, match="x_max must be a number"):
        limits_from_driver_config(bad)
