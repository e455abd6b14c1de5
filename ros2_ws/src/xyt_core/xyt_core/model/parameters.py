"""The calibrated parameters' table: names, SI units, symbols and display scales.

The seven parameters of eqs. 1 and 8 (γ, L, τ of the stage; λ, ζ, u0, v0 of the
camera) in the order a calibration record lists them. Every table, report and
printout takes names, units and display factors from here. No ROS import.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = [
    "KINEMATIC_NAMES",
    "PARAMETERS",
    "PARAMETER_NAMES",
    "PARAMETER_UNITS",
    "Parameter",
    "display_of",
    "format_parameter",
]


@dataclass(frozen=True)
class Parameter:
    """One parameter: its SI unit, its symbol, and how it is shown (value × factor, unit)."""

    name: str
    unit: str  # SI unit of the value everywhere in the code and on every interface
    symbol: str
    display_unit: str
    display_factor: float  # SI value × display_factor = displayed value


PARAMETERS: dict[str, Parameter] = {
    p.name: p
    for p in (
        Parameter("gamma", "rad", "γ", "deg", math.degrees(1.0)),
        Parameter("length", "m", "L", "µm", 1e6),
        Parameter("tau", "rad", "τ", "deg", math.degrees(1.0)),
        Parameter("scale", "m/px", "λ", "µm/px", 1e6),
        Parameter("zeta", "rad", "ζ", "deg", math.degrees(1.0)),
        Parameter("u0", "px", "u0", "px", 1.0),
        Parameter("v0", "px", "v0", "px", 1.0),
    )
}
#: the seven parameters in record order
PARAMETER_NAMES: tuple[str, ...] = tuple(PARAMETERS)
#: name -> SI unit
PARAMETER_UNITS: dict[str, str] = {name: p.unit for name, p in PARAMETERS.items()}
#: the stage's own parameters (eq. 1)
KINEMATIC_NAMES: tuple[str, ...] = ("gamma", "length", "tau")


def display_of(name: str) -> tuple[str, float, str]:
    """(symbol, factor from SI to display, display unit) of a parameter."""
    p = PARAMETERS[name]
    return p.symbol, p.display_factor, p.display_unit


def format_parameter(name: str, value: float, sigma: float | None = None) -> str:
    """'γ = -0.5501 ± 0.0012 deg' style text of one parameter given in SI."""
    label, factor, unit = display_of(name)
    digits = 4 if unit in ("deg", "µm/px") else 3
    text = f"{label} = {value * factor:.{digits}f}"
    if sigma is not None and math.isfinite(sigma):
        text += f" ± {sigma * factor:.{digits}f}"
    return f"{text} {unit}"
