"""The error budget of the simulated bench: every error term, its magnitude, its source.

One frozen dataclass per group (linear axes, rotary axis, thermal, camera); all
fields are SI (m, rad, s, K; px and electrons for the camera's render figures).
The dataclass defaults are the `bench` budget: each is the data-sheet or
literature figure where one exists, else an engineering estimate; the comment
on each field says which (docs/error_budget.md has the table). Zero means off.

Each field has a role:

- ``error``: a magnitude of an error; scaled by ``scale:`` of its group, of the
  whole budget or of the term itself;
- ``condition``: an environmental amplitude (temperature swings); scaled only
  when named as a term, so ``scale: {thermal: 2}`` doubles the drift once
  (through the sensitivities), not twice;
- ``geometry``: a dimension or time constant of the bench; overridden, never
  scaled.

Budget files (YAML, ``config/<name>.yaml`` or any path)::

    base: zero          # optional: defaults (the default), zero, or another budget
    linear:
      backlash_m: 2.0e-6
    scale:              # optional: a number (every error term) or a mapping
      thermal: 0.5
      rotary.runout_1_m: 2.0

An unknown key or a bad value is refused with a ValueError naming the file and
the key.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import yaml

__all__ = [
    "CameraBudget",
    "ErrorBudget",
    "GROUPS",
    "LinearAxesBudget",
    "RotaryAxisBudget",
    "ThermalBudget",
    "budget_dir",
    "budget_path",
    "load_budget",
    "zero_budget",
]

ROLES = ("error", "condition", "geometry")


def _term(
    default: float | int | bool,
    role: str = "error",
    *,
    signed: bool = False,
    positive: bool = False,
) -> Any:
    """A budget field: its default, role, and whether it may be negative or must be > 0."""
    assert role in ROLES
    return field(default=default, metadata={"role": role, "signed": signed, "positive": positive})


class _Group:
    """Validation shared by the budget groups (frozen dataclasses)."""

    GROUP = ""

    def __post_init__(self) -> None:
        for f in fields(self):  # type: ignore[arg-type]
            value = getattr(self, f.name)
            key = f"{self.GROUP}.{f.name}"
            kind = type(f.default)
            if kind is bool:
                if not isinstance(value, bool):
                    raise ValueError(f"{key} must be true or false, got {value!r}")
                continue
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"{key} must be a number, got {value!r}")
            if kind is int and value != int(value):
                raise ValueError(f"{key} must be an integer, got {value!r}")
            if not math.isfinite(value):
                raise ValueError(f"{key} must be finite, got {value!r}")
            if f.metadata["positive"] and value <= 0:
                raise ValueError(f"{key} must be > 0, got {value!r}")
            if not f.metadata["signed"] and value < 0:
                raise ValueError(f"{key} must be >= 0, got {value!r}")


# The paper's bench (§IV): two PI M-111.1DG linear stages (X below, Y on it), a
# SmarAct SR-3610-S rotary stage on Y, the tool (a 200.9 µm glass sphere on a
# holder) on the rotary table, an Opto zoom 70XL lens on an AVT Stingray F-125.
# "DS" below: the PI M-110/M-111/M-112 data sheet figure for the M-111.1DG (15 mm
# travel, DC motor, leadscrew, crossed-roller guides) as the team recorded it;
# check it against the current PI data sheet, it was not available offline.


@dataclass(frozen=True)
class LinearAxesBudget(_Group):
    """Both linear axes (same make; each draws its own shapes from the seed)."""

    GROUP = "linear"

    # Closed-loop end-of-move scatter (1 sigma). DS: unidirectional repeatability 0.1 µm.
    repeatability_m: float = _term(0.1e-6)
    # Encoder quantum of the readings. DS: design resolution 0.0069 µm.
    resolution_m: float = _term(6.9e-9)
    # Lost motion on reversal: the encoder is on the motor, the leadscrew/nut play is
    # after it. DS: backlash 2 µm.
    backlash_m: float = _term(2.0e-6)
    # Angular guide errors along the travel (peak of a smooth shape over the travel),
    # acting on the tool tip through the Abbe offsets below. DS: pitch ±150 µrad.
    pitch_rad: float = _term(150e-6)
    # DS: yaw ±150 µrad. Acts through the in-plane lever from the carriage to the tip.
    yaw_rad: float = _term(150e-6)
    # Not in the DS; engineering estimate: a third of pitch/yaw, as crossed-roller
    # guides are stiffer in roll (two rails far apart).
    roll_rad: float = _term(50e-6)
    # Lateral straightness (peak deviation over the travel, line through the ends
    # removed). Not in the DS; engineering estimate for 15 mm crossed-roller guides
    # (PI quotes ~1 µm class for its small precision stages).
    straightness_m: float = _term(1.0e-6)
    # Axial scale error of the leadscrew (lead error), m/m. Not in the DS; engineering
    # estimate: a precision rolled/ground screw's cumulative lead error ~50 µm/m.
    scale_error: float = _term(50e-6, signed=True)
    # Height of the tool tip above the X guides (X below, Y, rotary, holder above).
    # Engineering estimate from the stack: ~60 mm.
    abbe_offset_x_m: float = _term(60e-3, "geometry")
    # Height of the tool tip above the Y guides. Engineering estimate: ~35 mm.
    abbe_offset_y_m: float = _term(35e-3, "geometry")
    # Travel over which the shapes are drawn (centred on 0). DS: 15 mm.
    travel_m: float = _term(15e-3, "geometry", positive=True)


@dataclass(frozen=True)
class RotaryAxisBudget(_Group):
    """The rotary axis (SmarAct SR-3610-S with its sensor, MCS controller)."""

    GROUP = "rotary"

    # Stepping non-repeatability at the end of a closed-loop move (1 sigma); the
    # stick-slip drive stops within a few sensor counts. Engineering estimate
    # (today's simulator value): 2 µrad.
    repeatability_rad: float = _term(2e-6)
    # Reading quantum: the MCS ASCII protocol reports angles in µ° (1 µ° = 17.45 nrad).
    resolution_rad: float = _term(math.radians(1e-6))
    # Radial error motion of the rotation axis (amplitude per direction, fixed frame),
    # once and twice per revolution. No SR-3610 figure found; engineering estimate for
    # a miniature ball-bearing rotary stage: 1 µm and 0.3 µm.
    runout_1_m: float = _term(1.0e-6)
    runout_2_m: float = _term(0.3e-6)
    # Tilt error motion (wobble) of the axis, once and twice per revolution; it moves
    # the tip by wobble × tip height. Engineering estimate: 50 µrad and 10 µrad.
    wobble_1_rad: float = _term(50e-6)
    wobble_2_rad: float = _term(10e-6)
    # Height of the tool tip above the rotary bearing's tilt centre. Engineering
    # estimate: table (~10 mm) + tool holder (~10 mm).
    tip_height_m: float = _term(20e-3, "geometry")
    # Angular encoder error, first three harmonics (sensor scale mounted off the
    # bearing's axis gives the first). Engineering estimate: 100, 50, 20 µrad.
    angle_error_1_rad: float = _term(100e-6)
    angle_error_2_rad: float = _term(50e-6)
    angle_error_3_rad: float = _term(20e-6)


@dataclass(frozen=True)
class ThermalBudget(_Group):
    """Temperature history of the bench and what it moves."""

    GROUP = "thermal"

    # Temperature at which the bench is as assembled (ΔT = 0): 20 °C, the ISO 1
    # reference temperature for dimensional metrology.
    reference_k: float = _term(293.15, "geometry", positive=True)
    # Warm-up after power-on: the DC motors, the controllers and the lamp heat the
    # stack. Engineering estimate: +1 K ...
    warmup_k: float = _term(1.0, "condition", signed=True)
    # ... approached with a 30 min time constant (a few kg of aluminium, free air).
    warmup_time_constant_s: float = _term(1800.0, "geometry", positive=True)
    # Slow room cycle (day/night, air conditioning). Engineering estimate for a lab
    # without temperature control: ±0.5 K ...
    room_amplitude_k: float = _term(0.5, "condition")
    # ... over a day. The phase is drawn from the seed.
    room_period_s: float = _term(86400.0, "geometry", positive=True)
    # Time since power-on at simulated time 0 (start a session warm; negative: power-on
    # that much later, the bench staying as at power-on until then, e.g. a warm-up step).
    start_s: float = _term(0.0, "geometry", signed=True)
    # Drift of the tool tip relative to the rotary axis per kelvin (direction drawn from
    # the seed): expansion of the holder arm, α_Al = 23e-6 /K (handbook value for
    # aluminium alloys) × ~20 mm arm = 0.46 µm/K.
    tool_drift_m_per_k: float = _term(0.46e-6)
    # Rotation of the tool about the rotary axis per kelvin (bimetal bending of the
    # glued holder). Engineering estimate: 5 µrad/K.
    tool_rotation_rad_per_k: float = _term(5e-6, signed=True)
    # Relative expansion of L per kelvin: α of the holder, aluminium 23e-6 /K (handbook).
    tool_expansion_per_k: float = _term(23e-6, signed=True)
    # In-plane drift of the camera relative to the stage base per kelvin (direction from
    # the seed): differential expansion of the ~100 mm microscope column and the stage
    # stack (aluminium 23e-6 /K vs steel 11.7e-6 /K). Engineering estimate: 1 µm/K.
    camera_drift_m_per_k: float = _term(1.0e-6)
    # Expansion of the steel leadscrews per kelvin (handbook: steel 11.7e-6 /K): the
    # encoder counts screw turns, so the axial scale grows with ΔT.
    screw_expansion_per_k: float = _term(11.7e-6, signed=True)
    # Today's constant-rate drift of the tool tip in the robot frame [m/s]; kept for the
    # ideal budget and old parameters (off on the bench: the thermal model replaces it).
    drift_x_m_s: float = _term(0.0, signed=True)
    drift_y_m_s: float = _term(0.0, signed=True)


@dataclass(frozen=True)
class CameraBudget(_Group):
    """The camera's departures from eq. 8 and the render figures passed to the renderer."""

    GROUP = "camera"

    # Radial distortion about the optical centre, Δw = (k1 ρ² + k2 ρ⁴)(w − c), ρ = |w − c|
    # over the half-diagonal. Microscope lenses are less corrected for distortion than
    # photographic ones and it is the dominant error of metrology under them (Liu et
    # al., Opt. Lasers Eng. 103:119, 2018); engineering estimate: 0.1 % at the corner.
    distortion_k1: float = _term(1e-3, signed=True)
    distortion_k2: float = _term(2e-4, signed=True)
    # Linear gradient of the scale over the field (object plane tilted to the focal
    # plane, non-telecentric lens): relative scale change at the half-diagonal, direction
    # from the seed. Engineering estimate: 2e-4.
    scale_gradient: float = _term(2e-4)
    # Render figures (for MicroscopeRenderer): Gaussian PSF sigma. At λ = 0.94 µm/px and
    # NA ≈ 0.1 the diffraction blur is sigma ≈ 0.21 λ_light/NA ≈ 1.2 µm ≈ 1.2 px.
    blur_sigma_px: float = _term(1.2)
    # Read noise and full well of the Sony ICX445 CCD of the Stingray F-125
    # (engineering estimate, the simulator's current values).
    read_noise_e: float = _term(12.0)
    full_well_e: float = _term(10000.0, "geometry", positive=True)
    photon_noise: bool = _term(True, "geometry")


GROUPS: dict[str, type[_Group]] = {
    "linear": LinearAxesBudget,
    "rotary": RotaryAxisBudget,
    "thermal": ThermalBudget,
    "camera": CameraBudget,
}


@dataclass(frozen=True)
class ErrorBudget:
    """The whole bench's error budget; the defaults are the `bench` budget."""

    linear: LinearAxesBudget = field(default_factory=LinearAxesBudget)
    rotary: RotaryAxisBudget = field(default_factory=RotaryAxisBudget)
    thermal: ThermalBudget = field(default_factory=ThermalBudget)
    camera: CameraBudget = field(default_factory=CameraBudget)
    name: str = "defaults"

    def terms(self) -> dict[str, float | int | bool]:
        """Every term as a flat mapping 'group.term' -> value."""
        return {
            f"{g}.{f.name}": getattr(getattr(self, g), f.name)
            for g in GROUPS
            for f in fields(getattr(self, g))
        }

    def with_terms(self, values: Mapping[str, Any]) -> ErrorBudget:
        """A copy with some terms replaced ('group.term' -> value); unknown keys refused."""
        changes: dict[str, dict[str, Any]] = {}
        for key, value in values.items():
            group, term = _split_key(key)
            changes.setdefault(group, {})[term] = value
        out = self
        for group, kw in changes.items():
            out = replace(out, **{group: replace(getattr(out, group), **kw)})
        return out

    def scaled(self, factors: float | Mapping[str, float]) -> ErrorBudget:
        """A copy with error magnitudes multiplied: a number scales every error term;
        a mapping scales groups ('thermal') or single terms ('rotary.runout_1_m')."""
        if not isinstance(factors, Mapping):
            factors = {g: factors for g in GROUPS}
        values: dict[str, float] = {}
        current = self.terms()
        for key, factor in factors.items():
            factor = _number(f"scale.{key}", factor)
            if factor < 0:
                raise ValueError(f"scale.{key} must be >= 0, got {factor!r}")
            if "." in key:
                group, term = _split_key(key)
                role = _field(group, term).metadata["role"]
                if role == "geometry":
                    raise ValueError(f"scale.{key}: {key} is bench geometry, override it instead")
                names = [term]
            elif key in GROUPS:
                group = key
                names = [f.name for f in fields(GROUPS[group]) if f.metadata["role"] == "error"]
            else:
                raise ValueError(f"unknown key 'scale.{key}'")
            for term in names:
                k = f"{group}.{term}"
                values[k] = values.get(k, current[k]) * factor
        return self.with_terms(values)


def _split_key(key: str) -> tuple[str, str]:
    group, _, term = key.partition(".")
    if group not in GROUPS or not term:
        raise ValueError(f"unknown key '{key}'")
    _field(group, term)
    return group, term


def _field(group: str, term: str) -> dataclasses.Field:
    for f in fields(GROUPS[group]):
        if f.name == term:
            return f
    raise ValueError(f"unknown key '{group}.{term}'")


def _number(key: str, value: Any) -> float:
    if isinstance(value, str):  # YAML 1.1 reads 1e-6 (no dot) as a string
        try:
            return float(value)
        except ValueError:
            pass
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"{key} must be a number, got {value!r}")
    return float(value)


def _coerce(key: str, value: Any) -> Any:
    group, term = _split_key(key)
    kind = type(_field(group, term).default)
    if kind is bool:
        return value
    if kind is int and isinstance(value, int) and not isinstance(value, bool):
        return value
    return _number(key, value)


def zero_budget() -> ErrorBudget:
    """Every error term and temperature swing off (zero / false); geometry as the bench."""
    values: dict[str, Any] = {}
    for g, cls in GROUPS.items():
        for f in fields(cls):
            if f.metadata["role"] != "geometry":
                values[f"{g}.{f.name}"] = 0.0
            elif isinstance(f.default, bool):
                values[f"{g}.{f.name}"] = False
    return replace(ErrorBudget().with_terms(values), name="zero")


def budget_dir() -> Path:
    """Directory of the packaged budgets: the installed share/xyt_sim/config, else the source's."""
    try:
        from ament_index_python.packages import get_package_share_directory

        installed = Path(get_package_share_directory("xyt_sim")) / "config"
        if installed.is_dir():
            return installed
    except Exception:  # noqa: BLE001 - no ament index (plain source tree): use the source
        pass
    return Path(__file__).resolve().parent.parent / "config"


def budget_path(name_or_path: str | Path) -> Path:
    """The file of a budget given by name ('bench') or path; FileNotFoundError if none."""
    text = str(name_or_path)
    if text.endswith((".yaml", ".yml")) or "/" in text or "\\" in text:
        path = Path(text)
    else:
        path = budget_dir() / f"{text}.yaml"
    if not path.is_file():
        known = sorted(p.stem for p in budget_dir().glob("*.yaml"))
        raise FileNotFoundError(f"error budget {text!r}: no file {path} (known names: {known})")
    return path


_TOP_KEYS = ("base", "description", "scale", *GROUPS)


def _flatten(where: str, data: Any) -> dict[str, Any]:
    """{'rotary': {'runout_1_m': 1}} or {'rotary.runout_1_m': 1} -> {'rotary.runout_1_m': 1}."""
    if not isinstance(data, Mapping):
        raise ValueError(f"{where} must be a mapping, got {data!r}")
    out: dict[str, Any] = {}
    for key, value in data.items():
        key = str(key)
        if key in GROUPS:
            if not isinstance(value, Mapping):
                raise ValueError(f"{key} must be a mapping of terms, got {value!r}")
            for term, v in value.items():
                out[f"{key}.{term}"] = v
        else:
            out[key] = value
    return out


def _apply(budget: ErrorBudget, overrides: Mapping[str, Any]) -> ErrorBudget:
    values = {}
    for key, value in overrides.items():
        _split_key(key)
        values[key] = _coerce(key, value)
    return budget.with_terms(values)


def _load_file(path: Path, seen: tuple[Path, ...]) -> ErrorBudget:
    if path.resolve() in seen:
        raise ValueError(f"base: budgets include each other ({' -> '.join(p.name for p in seen)})")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ValueError(f"not valid YAML ({exc})") from None
    data = {} if data is None else data
    if not isinstance(data, Mapping):
        raise ValueError(f"must be a mapping of groups, got {type(data).__name__}")
    for key in data:
        if key not in _TOP_KEYS:
            raise ValueError(f"unknown key '{key}'")
    base = data.get("base", "defaults")
    if base == "defaults":
        budget = ErrorBudget()
    elif base == "zero":
        budget = zero_budget()
    else:
        text = str(base)
        if text.endswith((".yaml", ".yml")) or "/" in text:
            base_path = path.parent / text  # a path: relative to this file
            if not base_path.is_file():
                raise ValueError(f"base: no file {text!r} beside {path.name}")
        else:
            base_path = budget_path(text)
        budget = _load_file(base_path, (*seen, path.resolve()))
    groups = {k: v for k, v in data.items() if k in GROUPS}
    budget = _apply(budget, _flatten("groups", groups))
    if "scale" in data:
        scale = data["scale"]
        budget = budget.scaled(scale if isinstance(scale, Mapping) else _number("scale", scale))
    return replace(budget, name=path.stem)


def load_budget(
    name_or_path: str | Path,
    overrides: Mapping[str, Any] | None = None,
    scale: float | Mapping[str, float] | None = None,
) -> ErrorBudget:
    """Load a budget by name ('ideal', 'bench') or file path, then apply overrides and scale.

    overrides: {'group.term': value} or {'group': {'term': value}}, applied after the
    file; scale: a number or {'group' | 'group.term': factor}, applied last.
    Raises ValueError "error budget <file>: <what>" naming the bad key.
    """
    path = budget_path(name_or_path)
    try:
        budget = _load_file(path, ())
        if overrides:
            budget = _apply(budget, _flatten("overrides", overrides))
        if scale is not None:
            budget = budget.scaled(scale)
    except ValueError as exc:
        raise ValueError(f"error budget {path.name}: {exc}") from None
    return budget


def budget_from_parameters(name_or_path: object, seed: object) -> ErrorBudget:
    """The budget a simulated node's `error_budget` / `budget_seed` parameters select.

    One rule for sim_stage and sim_camera (they must see one bench). Raises
    ValueError "parameter 'error_budget': <file>: <what>" naming the bad key.
    """
    if not isinstance(seed, int) or isinstance(seed, bool):
        raise ValueError(f"parameter 'budget_seed' must be an integer (got {seed!r})")
    if not isinstance(name_or_path, str) or not name_or_path.strip():
        raise ValueError(f"parameter 'error_budget' must be a name or a file, got {name_or_path!r}")
    try:
        return load_budget(name_or_path.strip())
    except (ValueError, OSError) as exc:
        raise ValueError(f"parameter 'error_budget': {exc}") from None
