"""driver_node's parameters: the shipped YAML, and every validation rule naming its parameter."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from xyt_driver.driver_config import PARAMETERS, DriverConfig, ParameterError

YAML = Path(__file__).resolve().parent.parent / "config" / "driver.yaml"


def test_shipped_yaml_declares_every_parameter_and_validates():
    params = yaml.safe_load(YAML.read_text())["driver_node"]["ros__parameters"]
    assert set(params) == set(PARAMETERS)
    config = DriverConfig.from_parameters(params)
    for name, (default, _) in PARAMETERS.items():
        assert config[name] == pytest.approx(default), name  # the YAML documents the defaults
        assert type(params[name]) is type(default), name  # 50.0 not 50 for doubles


def test_daisy_chain_configuration():
    config = DriverConfig.from_parameters(
        {"x_port": "/dev/ttyS0", "y_port": "/dev/ttyS0", "x_address": 1, "y_address": 2}
    )
    assert (config.address("x"), config.address("y")) == (1, 2)
    assert DriverConfig.from_parameters({}).address("x") is None


@pytest.mark.parametrize(
    ("given", "name"),
    [
        ({"x_min": 1e-3, "x_max": -1e-3}, "x_min"),
        ({"theta_min": 0.0, "theta_max": 0.0}, "theta_min"),
        ({"y_velocity": 0.0}, "y_velocity"),
        ({"theta_velocity": float("nan")}, "theta_velocity"),
        ({"x_tolerance": -1e-6}, "x_tolerance"),
        ({"publish_rate": 0.0}, "publish_rate"),
        ({"publish_rate": 5000.0}, "publish_rate"),
        ({"command_timeout": 0.0}, "command_timeout"),
        ({"x_port": " "}, "x_port"),
        ({"x_baudrate": 12345}, "x_baudrate"),
        ({"x_address": 17}, "x_address"),
        ({"y_address": -1}, "y_address"),
        ({"x_axis": "1 2"}, "x_axis"),
        ({"x_reference_method": "XYZ"}, "x_reference_method"),
        ({"theta_reference_direction": 4}, "theta_reference_direction"),
        ({"theta_channel": -1}, "theta_channel"),
        ({"x_port": "/dev/a", "y_port": "/dev/a"}, "x_address"),
        ({"x_port": "/dev/a", "y_port": "/dev/a", "x_address": 1, "y_address": 1}, "y_address"),
        (
            {
                "x_port": "/dev/a",
                "y_port": "/dev/a",
                "x_address": 1,
                "y_address": 2,
                "y_baudrate": 9600,
            },
            "y_baudrate",
        ),
        ({"theta_port": "/dev/ttyUSB0"}, "theta_port"),
        ({"x_address": 1.5}, "x_address"),
        ({"publish_rate": "fast"}, "publish_rate"),
        ({"unresponsive_after": 0}, "unresponsive_after"),
        ({"no_such_thing": 1}, "no_such_thing"),
    ],
)
def test_nonsense_is_refused_naming_the_parameter(given, name):
    with pytest.raises(ParameterError, match=f"parameter '{name}'"):
        DriverConfig.from_parameters(given)
