"""Calibration record <-> xyt_interfaces/Calibration message: the one conversion.

`calibration_fields` gives every field of the message as plain values, so an rclpy
message (`calibration_to_msg`, which imports the message class when called) and a bag's
rosbags message are filled by the same code; `calibration_from_msg` reads attributes
only, so it takes an rclpy message and a message decoded from a bag alike. The module
needs no ROS to import. The extended model rides in the appended model_version / term_*
fields (older clients ignore them); a record read back from a message is the plain
calibration (the full section, with its covariance and model selection, is in the
calibration YAML).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from datetime import UTC, datetime
from typing import Any

from xyt_core.records.calibration import Calibration
from xyt_core.records.calibration_checks import METHODS

_VALUES = ("gamma", "length", "tau", "scale", "zeta", "u0", "v0")
#: the message's METHOD_NONE (a record without parameters)
METHOD_NONE = "none"


class CalibrationMessageError(ValueError):
    """A Calibration message that does not describe a calibration record."""


def _iso(stamp_ns: int) -> str:
    return datetime.fromtimestamp(stamp_ns / 1e9, UTC).isoformat(timespec="microseconds")


def calibration_fields(cal: Calibration | None, drift: Any = None) -> dict[str, Any]:
    """Every field of the xyt_interfaces/Calibration message of `cal` but the header (SI as
    stored), as plain Python values: the one conversion, for an rclpy message
    (`calibration_to_msg`) and a bag's rosbags message (``xyt_bags.bag_dataset``) alike.

    None: method ``none`` and every value NaN. drift: the drift model's current estimate
    (offset (4,), covariance (4, 4)), or None; the drift fields hold it with the number of
    re-anchors of the model. The extended model rides in model_version / term_* (see
    `extended_terms`)."""
    if cal is None:
        return {
            "method": METHOD_NONE,
            **{name: math.nan for name in _VALUES},
            "residual_rms_m": math.nan,
            "residual_rms_px": math.nan,
        }
    fields: dict[str, Any] = {
        "method": cal.method,
        **{name: float(value) for name, value in cal.parameters.items()},
        "parameter_names": list(cal.parameter_names),
        "std_dev": [float(v) for v in cal.std_dev],
        "covariance": [float(v) for row in cal.covariance for v in row],
        "residual_rms_m": float(cal.residual_rms_m),
        "residual_rms_px": float(cal.residual_rms_px),
        "measurement_count": int(cal.measurement_count),
        "identifiability": cal.identifiability,
        "dataset_path": cal.dataset_path,
    }
    model = cal.drift()
    if model is not None:
        from xyt_core.protocol.drift import DRIFT_COMPONENTS

        fields["drift_components"] = list(DRIFT_COMPONENTS)
        fields["drift_observations"] = len(model.observations)
        if drift is not None:
            fields["drift_offset"] = [float(v) for v in drift[0]]
            fields["drift_covariance"] = [float(v) for row in drift[1] for v in row]
    version, names, values, sigmas = extended_terms(cal)
    fields.update(model_version=version, term_names=names, term_values=values, term_std_dev=sigmas)
    return fields


def calibration_to_msg(cal: Calibration | None, stamp: Any = None, drift: Any = None) -> Any:
    """The xyt_interfaces/Calibration message (rclpy) of a calibration record
    (`calibration_fields`), stamped `stamp` if given."""
    from xyt_interfaces.msg import Calibration as CalibrationMsg

    msg = CalibrationMsg()
    if stamp is not None:
        msg.header.stamp = stamp
    for name, value in calibration_fields(cal, drift).items():
        setattr(msg, name, value)
    return msg


def extended_terms(cal: Calibration) -> tuple[str, list[str], list[float], list[float]]:
    """(model_version, term_names, term_values, term_std_dev) of the extended model, empty for
    a plain calibration: the joint fit's base ("base.gamma", ...), the normalisation
    ("reference.x_ref", ..., σ 0) and each kept term's coefficients ("lens_k1.k1", ...)."""
    model = cal.extended()
    if model is None:
        return "", [], [], []
    std = dict(zip(model.names, model.std_dev, strict=True))
    names, values, sigmas = [], [], []
    for name, value in zip(model.names[:6], model.base, strict=True):
        names.append(f"base.{name}")
        values.append(float(value))
        sigmas.append(float(std[name]))
    for key, value in model.reference.__dict__.items():
        names.append(f"reference.{key}")
        values.append(float(value))
        sigmas.append(0.0)
    for name, value in zip(model.names[6:], model.coefficients, strict=True):
        names.append(name)
        values.append(float(value))
        sigmas.append(float(std[name]))
    return model.version, names, values, sigmas


def calibration_from_msg(
    msg: Any, *, extra: Mapping[str, Any] | None = None, source: str = "message"
) -> Calibration:
    """A calibration record from a Calibration message (rclpy or rosbags object).

    Raises CalibrationMessageError naming what is wrong (method, covariance size).
    """
    names = tuple(str(n) for n in msg.parameter_names)
    n = len(names)
    cov = [float(v) for v in msg.covariance]
    if cov and len(cov) != n * n:
        raise CalibrationMessageError(
            f"{source}: calibration covariance has {len(cov)} values for {n} parameters"
        )
    method = str(msg.method) or "none"
    if method not in METHODS:
        raise CalibrationMessageError(
            f"{source}: calibration method {method[:40]!r} is not one of {METHODS}"
        )
    stamp = getattr(getattr(msg, "header", None), "stamp", None)
    stamp_ns = int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec) if stamp is not None else 0
    return Calibration(
        method=method,
        **{name: float(getattr(msg, name)) for name in _VALUES},
        parameter_names=names,
        std_dev=tuple(float(v) for v in msg.std_dev),
        covariance=tuple(tuple(cov[i * n : (i + 1) * n]) for i in range(n)) if cov else (),
        residual_rms_m=float(msg.residual_rms_m),
        residual_rms_px=float(msg.residual_rms_px),
        measurement_count=int(msg.measurement_count),
        identifiability=str(msg.identifiability),
        dataset_path=str(msg.dataset_path),
        identified_at=_iso(stamp_ns) if stamp_ns else "",
        extra=dict(extra or {}),
    )
