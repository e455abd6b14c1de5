"""What makes a calibration physical: the checks every `Calibration` passes (no ROS import).

`validate` checks (and wraps the angles of) a calibration record when it is made;
`CalibrationError` names the first field at fault. The rules are listed in
`xyt_core.records.calibration`.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from xyt_core.model.parameters import PARAMETER_NAMES
from xyt_core.records.text import bounded

if TYPE_CHECKING:
    from xyt_core.identification.extended_model import ExtendedModel
    from xyt_core.protocol.drift import DriftModel

__all__ = [
    "ANGLE_INTERVALS",
    "MAX_COUNT",
    "MAX_EXTRA_NODES",
    "MAX_SECTION_NODES",
    "METHODS",
    "CalibrationError",
    "kind_of",
    "validate",
]

METHODS = ("none", "self", "classical")
#: Interval each periodic angle is wrapped into, [lower, upper) [rad].
ANGLE_INTERVALS = {"tau": (0.0, 2.0 * math.pi), "zeta": (-math.pi, math.pi)}
#: Largest number of values (mapping entries, list items, scalars) in ``extra``.
MAX_EXTRA_NODES = 10_000
#: Largest number of values in each optional section (``extended_model``, ``drift_model``).
MAX_SECTION_NODES = 200_000
MAX_COUNT = 2**32 - 1  # Calibration.msg measurement_count is uint32
_REQUIRED = {
    "none": (),
    "self": ("gamma", "length", "tau"),
    "classical": ("gamma", "length", "tau", "scale", "zeta", "u0", "v0"),
}


class CalibrationError(ValueError):
    """A calibration is not physical or not well formed; the message names the field."""


_KINDS = {dict: "mapping", list: "list", str: "string"}


def kind_of(value: Any) -> str:
    """What a YAML value is, without quoting it."""
    if value is None:
        return "nothing"
    for kind, name in ((bool, "a boolean"), (int, "an integer"), (float, "a number")):
        if isinstance(value, kind):
            return name
    if isinstance(value, str):
        return f"a string of {len(value)} characters"
    if isinstance(value, dict):
        return "a mapping"
    if isinstance(value, (list, tuple)):
        return "a list"
    return f"a {type(value).__name__}"


def _real(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise CalibrationError(f"{name} must be a number, got {kind_of(value)}")
    try:
        return float(value)
    except OverflowError:
        raise CalibrationError(f"{name} is too large for a float") from None


def _wrap(value: float, lo: float, hi: float) -> float:
    wrapped = lo + (value - lo) % (hi - lo)
    return lo if wrapped >= hi else wrapped


def validate(cal: Any) -> tuple[ExtendedModel | None, DriftModel | None]:
    """Check (and wrap the angles of) a Calibration; CalibrationError names the field.

    Returns its extended and drift models parsed (None: the section is absent), which the
    record keeps as its typed views (`Calibration.extended`, `Calibration.drift`)."""
    put = object.__setattr__  # the dataclass is frozen
    if not isinstance(cal.method, str) or cal.method not in METHODS:
        raise CalibrationError(f"method must be one of {METHODS}")
    names = tuple(cal.parameter_names)
    if any(not isinstance(n, str) or n not in PARAMETER_NAMES for n in names):
        raise CalibrationError(f"parameter_names must be among {PARAMETER_NAMES}")
    if len(set(names)) != len(names):
        raise CalibrationError("parameter_names lists a parameter twice")
    put(cal, "parameter_names", names)
    n = len(names)
    if len(cal.std_dev) != n:
        raise CalibrationError(f"std_dev has {len(cal.std_dev)} values for {n} parameter_names")
    needed = set(_REQUIRED[cal.method]) | set(names)
    for name in PARAMETER_NAMES:
        value = _real(name, getattr(cal, name))
        if math.isinf(value):
            raise CalibrationError(f"{name} must be finite (NaN if not determined), got {value}")
        if math.isnan(value):
            if name in needed:
                what = "listed in parameter_names" if name in names else f"a {cal.method} result"
                raise CalibrationError(f"{name} is NaN but must be known ({what})")
        elif name in ("length", "scale") and not value > 0.0:
            unit = "m" if name == "length" else "m/px"
            raise CalibrationError(f"{name} must be > 0 {unit}, got {value}")
        elif name == "gamma" and not abs(value) < math.pi / 2:
            raise CalibrationError(f"gamma must be in (-pi/2, pi/2) rad, got {value}")
        elif name in ANGLE_INTERVALS:
            value = _wrap(value, *ANGLE_INTERVALS[name])
        put(cal, name, value)
    std = tuple(_real(f"std_dev[{i}]", v) for i, v in enumerate(cal.std_dev))
    for i, v in enumerate(std):
        if not v >= 0.0:  # NaN or negative; inf: undetermined
            raise CalibrationError(f"std_dev[{i}] ({names[i]}) must be >= 0, got {v}")
    put(cal, "std_dev", std)
    put(cal, "covariance", _checked_covariance(cal.covariance, std, names))
    for name in ("residual_rms_m", "residual_rms_px"):
        value = _real(name, getattr(cal, name))
        if not (math.isnan(value) or 0.0 <= value < math.inf):
            raise CalibrationError(f"{name} must be >= 0 and finite (or NaN), got {value}")
        put(cal, name, value)
    count = cal.measurement_count
    if isinstance(count, bool) or not isinstance(count, (int, np.integer)):
        raise CalibrationError(f"measurement_count must be an integer, got {kind_of(count)}")
    if not 0 <= int(count) <= MAX_COUNT:
        raise CalibrationError(f"measurement_count must be in [0, {MAX_COUNT}]")
    put(cal, "measurement_count", int(count))
    for name in ("identifiability", "dataset_path", "identified_at"):
        if not isinstance(getattr(cal, name), str):
            raise CalibrationError(f"{name} must be a string")
    if not isinstance(cal.extra, dict):
        raise CalibrationError(f"extra must be a mapping, got {kind_of(cal.extra)}")
    _check_extra(cal.extra)
    return _check_sections(cal, put)


def _check_sections(cal: Any, put: Any) -> tuple[ExtendedModel | None, DriftModel | None]:
    """The optional extended_model / drift_model sections parse (their own checks).

    Each is bounded like ``extra`` and then kept as its model writes it: a key the
    model does not know is dropped, never kept and written back.
    """
    from xyt_core.identification.extended_basis import ExtendedModelError
    from xyt_core.identification.extended_model import ExtendedModel
    from xyt_core.protocol.drift import DriftError, DriftModel

    extended = drift = None
    if cal.extended_model is not None:
        if cal.method != "classical":
            raise CalibrationError("extended_model needs a classical calibration (image terms)")
        _check_extra(cal.extended_model, MAX_SECTION_NODES, "extended_model")
        try:
            extended = ExtendedModel.from_dict(cal.extended_model)
        except ExtendedModelError as exc:
            raise CalibrationError(bounded(f"extended_model: {exc}")) from None
        put(cal, "extended_model", extended.to_dict())
    if cal.drift_model is not None:
        _check_extra(cal.drift_model, MAX_SECTION_NODES, "drift_model")
        try:
            drift = DriftModel.from_dict(cal.drift_model)
        except DriftError as exc:
            raise CalibrationError(bounded(f"drift_model: {exc}")) from None
        put(cal, "drift_model", drift.to_dict())
    return extended, drift


def _checked_covariance(
    cov: Any, std: tuple[float, ...], names: tuple[str, ...]
) -> tuple[tuple[float, ...], ...]:
    n = len(names)
    rows = tuple(cov)
    if not rows:
        return ()
    if len(rows) != n or any(len(tuple(r)) != n for r in rows):
        raise CalibrationError(f"covariance must be {n} x {n} for parameter_names")
    out = tuple(
        tuple(_real(f"covariance[{i}][{j}]", v) for j, v in enumerate(r))
        for i, r in enumerate(rows)
    )
    c = np.array(out, dtype=float).reshape(n, n)
    if np.isinf(c).any():
        raise CalibrationError("covariance must not hold inf (NaN marks undetermined parameters)")
    undetermined = np.array([math.isinf(s) for s in std], dtype=bool)
    allowed = undetermined[:, None] | undetermined[None, :]
    stray = np.isnan(c) & ~allowed
    if stray.any():
        k = int(np.flatnonzero(stray.any(axis=1))[0])
        raise CalibrationError(
            f"covariance has NaN for {names[k]}, whose std_dev is finite (NaN only for "
            "undetermined parameters, std_dev inf)"
        )
    keep = ~undetermined
    block = c[np.ix_(keep, keep)]
    if block.size:
        d = np.diag(block)
        if (d < 0.0).any():
            k = int(np.flatnonzero(keep)[np.flatnonzero(d < 0.0)[0]])
            raise CalibrationError(f"covariance: variance of {names[k]} is negative")
        scale = np.sqrt(np.where(d > 0.0, d, 1.0))
        corr = block / np.outer(scale, scale)
        if not np.allclose(corr, corr.T, rtol=0.0, atol=1e-9):
            raise CalibrationError("covariance is not symmetric")
        smallest = float(np.linalg.eigvalsh(0.5 * (corr + corr.T)).min())
        if smallest < -1e-6:
            raise CalibrationError(
                f"covariance is not positive semi-definite (smallest eigenvalue of the "
                f"correlation matrix {smallest:.3g})"
            )
    return out


def _check_extra(extra: Any, limit: int = MAX_EXTRA_NODES, name: str = "extra") -> None:
    """At most `limit` values in `extra` (aliases counted each time they appear)."""
    stack: list[Any] = [extra]
    count = 0
    while stack:
        value = stack.pop()
        count += 1
        if count > limit:
            what = "MAX_EXTRA_NODES" if name == "extra" else "MAX_SECTION_NODES"
            raise CalibrationError(f"{name} holds more than {limit} values ({what})")
        if isinstance(value, dict):
            stack.extend(value.keys())
            stack.extend(value.values())
        elif isinstance(value, (list, tuple, set, frozenset)):
            stack.extend(value)
        elif isinstance(value, np.ndarray):
            count += int(value.size)
