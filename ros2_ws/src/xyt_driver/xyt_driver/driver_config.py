"""driver_node's parameters: names, defaults, meaning and validation (no ROS).

Names follow sim_stage's (`x_min`, `publish_rate`, …) so one launch file or YAML
can address either node. Units are SI; angles in radians.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from xyt_core.model.names import AXES
from xyt_core.records.errors import ParameterError

from xyt_driver.pi_gcs import REFERENCE_METHODS

BAUD_RATES = (9600, 19200, 38400, 57600, 115200, 230400, 460800)

# name -> (default, description). The node declares exactly these.
PARAMETERS: dict[str, tuple[Any, str]] = {
    "x_port": ("/dev/ttyUSB0", "X controller (PI C-863): device path, pty or socket://host:port"),
    "y_port": ("/dev/ttyUSB1", "Y controller (PI C-863); equal to x_port for a daisy chain"),
    "theta_port": ("/dev/ttyUSB2", "Theta controller (SmarAct MCS)"),
    "x_baudrate": (115200, "[baud] X port"),
    "y_baudrate": (115200, "[baud] Y port"),
    "theta_baudrate": (115200, "[baud] Theta port"),
    "x_address": (0, "X daisy-chain address 1..16, 0 = directly connected (unprefixed)"),
    "y_address": (0, "Y daisy-chain address 1..16, 0 = directly connected (unprefixed)"),
    "x_axis": ("1", "X axis identifier on its C-863"),
    "y_axis": ("1", "Y axis identifier on its C-863"),
    "theta_channel": (0, "Theta channel on the MCS (zero-based)"),
    "x_velocity": (1.0e-3, "[m/s] X closed-loop velocity (M-111.1DG max ~1.5e-3)"),
    "y_velocity": (1.0e-3, "[m/s] Y closed-loop velocity"),
    "theta_velocity": (0.7854, "[rad/s] Theta closed-loop speed"),
    "x_min": (-7.5e-3, "[m] X soft limit (intersected with the controller's TMN?)"),
    "x_max": (7.5e-3, "[m] X soft limit (intersected with the controller's TMX?)"),
    "y_min": (-7.5e-3, "[m] Y soft limit"),
    "y_max": (7.5e-3, "[m] Y soft limit"),
    "theta_min": (-2 * math.pi, "[rad] Theta soft limit"),
    "theta_max": (2 * math.pi, "[rad] Theta soft limit"),
    "x_tolerance": (0.5e-6, "[m] X on-target tolerance"),
    "y_tolerance": (0.5e-6, "[m] Y on-target tolerance"),
    "theta_tolerance": (1.0e-5, "[rad] Theta on-target tolerance"),
    "x_reference_method": ("FRF", "X reference move: FRF (switch), FNL or FPL (limit)"),
    "y_reference_method": ("FRF", "Y reference move: FRF, FNL or FPL"),
    "theta_reference_direction": (0, "Theta :FRM direction 0 fwd, 1 bwd, 2 fwd-bwd, 3 bwd-fwd"),
    "publish_rate": (50.0, "[Hz] /xyt/joint_states rate"),
    "command_timeout": (0.3, "[s] serial reply timeout of one command"),
    "default_timeout": (0.0, "[s] move timeout when the goal gives none; 0 = from distance"),
    "move_timeout_margin": (2.0, "[s] added to the travel time for the distance-based timeout"),
    "reference_timeout": (60.0, "[s] limit for a reference move"),
    "reconnect_period": (0.5, "[s] between attempts to reopen a lost port"),
    "unresponsive_after": (3, "consecutive failed replies after which a port counts as lost"),
    "autostart": (
        True,
        "configure (open the ports) and activate (enable motion) at start; "
        "false: wait for the lifecycle transitions",
    ),
}

JOINTS = AXES  # parameter prefixes of the joints, in JOINT_NAMES order


@dataclass(frozen=True)
class DriverConfig:
    """Validated driver parameters (see PARAMETERS)."""

    values: dict[str, Any]

    def __getitem__(self, name: str) -> Any:
        return self.values[name]

    def address(self, joint: str) -> int | None:
        """Daisy-chain address of a linear joint, None when directly connected."""
        return self.values[f"{joint}_address"] or None

    def resync_timeout(self) -> float:
        """How long a client waits for a late reply while resynchronising.

        It bounds how long one silent controller holds up the sampling of all
        joints, and a reply later than command_timeout + this is "no reply"
        rather than "slow reply".
        """
        return max(0.5, 2.5 * self.values["command_timeout"])

    @classmethod
    def from_parameters(cls, given: dict[str, Any]) -> DriverConfig:
        """Defaults overlaid with `given`; raise ParameterError naming the first bad one."""
        unknown = sorted(set(given) - set(PARAMETERS))
        if unknown:
            raise ParameterError(f"unknown parameter '{unknown[0]}'")
        values = {name: given.get(name, default) for name, (default, _) in PARAMETERS.items()}
        _validate(values)
        return cls(values)


def _validate(p: dict[str, Any]) -> None:
    def need(condition: bool, name: str, what: str) -> None:
        if not condition:
            raise ParameterError(f"parameter '{name}' {what} (got {p[name]!r})")

    for name, (default, _) in PARAMETERS.items():
        if isinstance(default, bool):
            need(isinstance(p[name], bool), name, "must be true or false")
        elif isinstance(default, int):
            need(isinstance(p[name], int) and not isinstance(p[name], bool), name, "must be an int")
        elif isinstance(default, float):
            need(
                isinstance(p[name], (int, float))
                and not isinstance(p[name], bool)
                and math.isfinite(p[name]),
                name,
                "must be a finite number",
            )
        elif isinstance(default, str):
            need(isinstance(p[name], str), name, "must be a string")
    for joint in JOINTS:
        need(p[f"{joint}_port"].strip() != "", f"{joint}_port", "must name a port")
        need(
            p[f"{joint}_baudrate"] in BAUD_RATES,
            f"{joint}_baudrate",
            f"must be one of {BAUD_RATES}",
        )
        need(p[f"{joint}_velocity"] > 0, f"{joint}_velocity", "must be > 0")
        need(p[f"{joint}_tolerance"] > 0, f"{joint}_tolerance", "must be > 0")
        need(p[f"{joint}_min"] < p[f"{joint}_max"], f"{joint}_min", f"must be below {joint}_max")
    for joint in ("x", "y"):
        need(0 <= p[f"{joint}_address"] <= 16, f"{joint}_address", "must be 0..16")
        axis = p[f"{joint}_axis"]
        need(axis != "" and " " not in axis, f"{joint}_axis", "must be one word")
        need(
            p[f"{joint}_reference_method"] in REFERENCE_METHODS,
            f"{joint}_reference_method",
            f"must be one of {REFERENCE_METHODS}",
        )
    if p["x_port"] == p["y_port"]:
        need(
            p["x_address"] != 0 and p["y_address"] != 0,
            "x_address" if p["x_address"] == 0 else "y_address",
            "must be 1..16 when X and Y share a port (daisy chain)",
        )
        need(p["x_address"] != p["y_address"], "y_address", "must differ from x_address")
        need(p["x_baudrate"] == p["y_baudrate"], "y_baudrate", "must equal x_baudrate (one port)")
    need(
        p["theta_port"] not in (p["x_port"], p["y_port"]),
        "theta_port",
        "must differ from the PI ports (another protocol)",
    )
    need(p["theta_channel"] >= 0, "theta_channel", "must be >= 0")
    need(
        p["theta_reference_direction"] in (0, 1, 2, 3), "theta_reference_direction", "must be 0..3"
    )
    need(0 < p["publish_rate"] <= 1000, "publish_rate", "must be in (0, 1000] Hz")
    for name in ("command_timeout", "reference_timeout", "reconnect_period"):
        need(p[name] > 0, name, "must be > 0")
    for name in ("default_timeout", "move_timeout_margin"):
        need(p[name] >= 0, name, "must be >= 0")
    need(p["unresponsive_after"] >= 1, "unresponsive_after", "must be >= 1")
