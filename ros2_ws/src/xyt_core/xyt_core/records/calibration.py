"""The calibration record and its YAML file (no ROS import).

One `Calibration` record in SI units (m, rad; pixels for u0, v0) holds the
parameters of eqs. 1 and 8, their standard deviations and covariance, the
residuals, and where they came from. `write_calibration` writes it atomically
(temporary file, fsync, rename), so a crash leaves either the old or the new
file, never half of one; `xyt_core.records.store.CalibrationStore` keeps the
active one, its URDF and every saved version.

Only physical calibrations exist: every `Calibration` is checked when it is made
(read from a file, built from an identification or a message, or changed with
`with_updates`, by `xyt_core.records.calibration_checks.validate`), and
`CalibrationError` names the first field at fault:

* parameters are numbers, never ±inf; NaN means "not determined" and is refused for
  a parameter the method determines (self: γ, L, τ; classical: all but none of
  λ, ζ, u0, v0 too) or one listed in ``parameter_names``;
* L > 0 [m] and λ > 0 [m/px] when known; γ in (−π/2, π/2) [rad] (the X-Y
  squareness error, not periodic);
* angles are wrapped: τ into [0, 2π), ζ into [−π, π) (``ANGLE_INTERVALS``);
* std_dev ≥ 0 per identified parameter (inf: undetermined by the data); covariance
  n × n for the n identified parameters, symmetric positive semi-definite, NaN only
  in the rows and columns of undetermined parameters;
* residuals ≥ 0 or NaN; measurement_count an integer in [0, 2³² − 1]; ``extra`` a
  small mapping (at most ``MAX_EXTRA_NODES`` values).

`read_calibration` reads at most ``MAX_FILE_BYTES`` of a regular UTF-8 file and
raises only `CalibrationFileError` (a `CalibrationError`, itself a ValueError), with
a message of at most 200 characters that never quotes the file.
"""

from __future__ import annotations

import math
import os
from dataclasses import asdict, dataclass, field, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import yaml

from xyt_core.model.parameters import PARAMETER_NAMES, PARAMETER_UNITS
from xyt_core.records.calibration_checks import (
    MAX_COUNT,
    METHODS,
    CalibrationError,
    kind_of,
    validate,
)
from xyt_core.records.data_roots import DataPathError, DataRoots, atomic_write
from xyt_core.records.errors import read_text_file
from xyt_core.records.text import bounded, bounded_path
from xyt_core.records.yaml_files import YamlFileError, load_yaml

if TYPE_CHECKING:
    from xyt_core.identification.extended_model import ExtendedModel
    from xyt_core.protocol.drift import DriftModel

__all__ = [
    "FORMAT",
    "MAX_FILE_BYTES",
    "Calibration",
    "CalibrationFileError",
    "calibration_yaml",
    "read_calibration",
    "write_calibration",
]

FORMAT = "xyt_calibration/1"
#: Largest calibration file read (bytes); a calibration is about 2 kB.
MAX_FILE_BYTES = 1 << 20


class CalibrationFileError(CalibrationError):
    """A calibration file is missing, unreadable or malformed (names the file and key)."""


def _utc_now() -> str:
    return datetime.now(UTC).isoformat(timespec="microseconds").replace("+00:00", "Z")


@dataclass(frozen=True)
class Calibration:
    """A calibration of the micropositioner and its camera, SI units (eqs. 1, 8).

    Parameters a method did not determine are NaN (e.g. zeta, u0, v0 after a
    self-calibration, until the robot frame has been located in the image).
    """

    method: str = "none"
    gamma: float = 0.0  # [rad]
    length: float = math.nan  # [m] L
    tau: float = math.nan  # [rad]
    scale: float = math.nan  # [m/px] lambda
    zeta: float = math.nan  # [rad]
    u0: float = math.nan  # [px]
    v0: float = math.nan  # [px]
    parameter_names: tuple[str, ...] = ()  # identified parameters, order of std_dev/covariance
    std_dev: tuple[float, ...] = ()
    covariance: tuple[tuple[float, ...], ...] = ()
    residual_rms_m: float = math.nan
    residual_rms_px: float = math.nan
    measurement_count: int = 0
    identifiability: str = ""
    dataset_path: str = ""
    identified_at: str = field(default_factory=_utc_now)  # ISO 8601, UTC
    extra: dict[str, Any] = field(default_factory=dict)  # free-form metadata (seed, cost, ...)
    #: Optional sections, absent in a plain calibration: the extended error
    #: model (``extended_model.ExtendedModel.to_dict``) and the drift history and model
    #: (``drift.DriftModel.to_dict``). A client that ignores them gets the plain model.
    #: Their YAML form, as the record was made: use the typed views `extended()` and
    #: `drift()`, and `with_updates` to change one (the record is immutable; a dict
    #: changed in place changes neither view nor the file written).
    extended_model: dict[str, Any] | None = None
    drift_model: dict[str, Any] | None = None

    def __post_init__(self) -> None:
        # both sections parsed once, when the record is made (each dict is its YAML)
        extended, drift = validate(self)
        object.__setattr__(self, "_extended", extended)
        object.__setattr__(self, "_drift", drift)

    # -- views --------------------------------------------------------------------------

    @property
    def parameters(self) -> dict[str, float]:
        """All seven parameters by name, SI (NaN = not determined)."""
        return {name: float(getattr(self, name)) for name in PARAMETER_NAMES}

    @property
    def has_kinematics(self) -> bool:
        """True when gamma, L and tau are known (robot-frame forward/inverse kinematics)."""
        return self.method != "none" and all(
            math.isfinite(v) for v in (self.gamma, self.length, self.tau)
        )

    @property
    def has_image(self) -> bool:
        """True when lambda, zeta, u0, v0 relate the robot frame and the image (eq. 8)."""
        return all(math.isfinite(v) for v in (self.scale, self.zeta, self.u0, self.v0))

    def extended(self) -> ExtendedModel | None:
        """The extended error model (``extended_model.ExtendedModel``), or None (plain):
        parsed once when the record was made (an ExtendedModel is immutable)."""
        return self.__dict__["_extended"]

    def drift(self) -> DriftModel | None:
        """The drift history and model (``drift.DriftModel``), or None (no re-anchor yet):
        parsed once when the record was made. A copy each call: a DriftModel takes
        observations (``add``), and adding to it never changes this record."""
        model = self.__dict__["_drift"]
        return None if model is None else replace(model, observations=list(model.observations))

    def sigma(self, name: str) -> float:
        """Standard deviation of one identified parameter (NaN when not identified)."""
        try:
            return float(self.std_dev[self.parameter_names.index(name)])
        except ValueError:
            return math.nan

    def covariance_matrix(self) -> np.ndarray:
        """Covariance as an n x n array in `parameter_names` order (NaN-filled if absent)."""
        n = len(self.parameter_names)
        if not self.covariance:
            return np.full((n, n), math.nan)
        return np.array(self.covariance, dtype=float).reshape(n, n)

    @classmethod
    def from_identification(
        cls,
        result: Any,
        *,
        scale: float = math.nan,
        dataset_path: str = "",
        extra: dict[str, Any] | None = None,
    ) -> Calibration:
        """The record of an `identification.IdentificationResult` (self or classical).

        `scale` (lambda, m/px) is kept with a self-calibration, whose result has no
        camera; a classical result carries its own.
        """
        values = dict(zip(result.names, (float(v) for v in result.values), strict=True))
        camera = result.camera
        fields: dict[str, float] = {
            "gamma": values["gamma"],
            "length": values["length"],
            "tau": values["tau"],
            "scale": float(camera.scale) if camera is not None else float(scale),
        }
        if camera is not None:
            fields.update(zeta=float(camera.zeta), u0=float(camera.u0), v0=float(camera.v0))
        meta = {
            "seed": result.seed,
            "cost": float(result.cost),
            "cost_form": result.cost_form,
            "identifiable": bool(result.identifiable),
            "condition_number": float(result.condition_number),
            "de_generations": int(result.de_generations),
            "identification_s": float(result.seconds),
        }
        if result.fixed_point_m is not None:
            meta["fixed_point_m"] = [float(v) for v in result.fixed_point_m]
        meta.update(extra or {})
        cov = np.asarray(result.covariance, dtype=float)
        return cls(
            method=result.method,
            **fields,
            parameter_names=tuple(result.names),
            std_dev=tuple(float(v) for v in result.std_dev),
            covariance=tuple(tuple(float(v) for v in row) for row in cov),
            residual_rms_m=float(result.residual_rms_m),
            residual_rms_px=float(result.residual_rms_px),
            measurement_count=int(result.n_measurements),
            identifiability=result.identifiability,
            dataset_path=str(dataset_path),
            extra=meta,
        )

    def with_updates(self, **changes: Any) -> Calibration:
        """A copy with some fields changed."""
        return replace(self, **changes)

    # -- plain-data conversion -----------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        """The YAML document for this calibration."""
        d = asdict(self)
        return {
            "format": FORMAT,
            "method": self.method,
            "identified_at": self.identified_at,
            "units": dict(PARAMETER_UNITS),
            "parameters": {name: _num(d[name]) for name in PARAMETER_NAMES},
            "identified": {
                "names": list(self.parameter_names),
                "std_dev": [_num(v) for v in self.std_dev],
                "covariance": [[_num(v) for v in row] for row in self.covariance],
            },
            "residuals": {"rms_m": _num(self.residual_rms_m), "rms_px": _num(self.residual_rms_px)},
            "measurement_count": int(self.measurement_count),
            "identifiability": self.identifiability,
            "dataset_path": self.dataset_path,
            "extra": _plain(self.extra),
            **_section("extended_model", self.extended()),
            **_section("drift_model", self.__dict__["_drift"]),
        }

    @classmethod
    def from_dict(cls, doc: Any, source: str = "<dict>") -> Calibration:
        """Parse a YAML document; `CalibrationFileError` names the offending key."""
        source = bounded_path(source)
        if not isinstance(doc, dict):
            raise CalibrationFileError(
                f"{source}: expected a mapping at top level, got {kind_of(doc)}"
            )
        fmt = doc.get("format")
        if fmt != FORMAT:
            raise CalibrationFileError(f"{source}: key 'format' must be {FORMAT!r}")
        method = _get(doc, "method", str, source)
        if method not in METHODS:
            raise CalibrationFileError(f"{source}: key 'method' must be one of {METHODS}")
        params = _get(doc, "parameters", dict, source)
        values = {}
        for name in PARAMETER_NAMES:
            values[name] = _float(params, name, f"{source}: parameters.{name}")
        ident = _get(doc, "identified", dict, source)
        names = _get(ident, "names", list, source, "identified.names")
        for i, name in enumerate(names):
            if not isinstance(name, str) or name not in PARAMETER_NAMES:
                raise CalibrationFileError(
                    f"{source}: identified.names[{i}] is not one of {PARAMETER_NAMES}"
                )
        if len(set(names)) != len(names):
            raise CalibrationFileError(f"{source}: identified.names lists a parameter twice")
        std = _get(ident, "std_dev", list, source, "identified.std_dev")
        if len(std) != len(names):
            raise CalibrationFileError(
                f"{source}: identified.std_dev has {len(std)} values for {len(names)} names"
            )
        std_dev = tuple(
            _float({"v": v}, "v", f"{source}: identified.std_dev[{i}]") for i, v in enumerate(std)
        )
        cov = _get(ident, "covariance", list, source, "identified.covariance")
        if cov and len(cov) != len(names):
            raise CalibrationFileError(
                f"{source}: identified.covariance must be a {len(names)} x {len(names)} list"
            )
        covariance = []
        for i, row in enumerate(cov):
            if not isinstance(row, list) or len(row) != len(names):
                raise CalibrationFileError(
                    f"{source}: identified.covariance[{i}] has {len(row)} values, "
                    f"expected {len(names)}"
                )
            covariance.append(
                tuple(
                    _float({"v": v}, "v", f"{source}: identified.covariance[{i}][{j}]")
                    for j, v in enumerate(row)
                )
            )
        res = _get(doc, "residuals", dict, source)
        count = doc.get("measurement_count")
        if not isinstance(count, int) or isinstance(count, bool) or not 0 <= count <= MAX_COUNT:
            raise CalibrationFileError(
                f"{source}: key 'measurement_count' must be an integer in [0, {MAX_COUNT}]"
            )
        extra = doc.get("extra", {}) or {}
        if not isinstance(extra, dict):
            raise CalibrationFileError(
                f"{source}: key 'extra' must be a mapping, got {kind_of(extra)}"
            )
        identified_at = doc.get("identified_at")
        if not isinstance(identified_at, str):
            if isinstance(identified_at, datetime):  # YAML timestamps parse as datetime
                identified_at = identified_at.isoformat()
            else:
                raise CalibrationFileError(
                    f"{source}: key 'identified_at' must be an ISO 8601 time, "
                    f"got {kind_of(identified_at)}"
                )
        if len(identified_at) > 64:
            raise CalibrationFileError(
                f"{source}: key 'identified_at' is longer than 64 characters"
            )
        for key in ("identifiability", "dataset_path"):
            value = doc.get(key, "")
            if value is not None and not isinstance(value, str):
                raise CalibrationFileError(
                    f"{source}: key '{key}' must be a string, got {kind_of(value)}"
                )
        try:
            return cls(
                method=method,
                **values,
                parameter_names=tuple(names),
                std_dev=std_dev,
                covariance=tuple(covariance),
                residual_rms_m=_float(res, "rms_m", f"{source}: residuals.rms_m"),
                residual_rms_px=_float(res, "rms_px", f"{source}: residuals.rms_px"),
                measurement_count=count,
                identifiability=str(doc.get("identifiability", "") or ""),
                dataset_path=str(doc.get("dataset_path", "") or ""),
                identified_at=identified_at,
                extra=extra,
                extended_model=doc.get("extended_model"),
                drift_model=doc.get("drift_model"),
            )
        except CalibrationFileError:
            raise
        except CalibrationError as exc:
            raise CalibrationFileError(bounded(f"{source}: {exc}")) from None


# -- YAML helpers ----------------------------------------------------------------------------


def _num(value: Any) -> float:
    return float(value)


def _section(key: str, model: Any) -> dict[str, Any]:
    """An optional section of the YAML document, written from its typed view."""
    return {} if model is None else {key: _plain(model.to_dict())}


def _plain(value: Any) -> Any:
    """Convert numpy scalars / arrays and tuples to plain YAML-safe values."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    return value


def _get(doc: dict, key: str, kind: type, source: str, label: str | None = None) -> Any:
    label = label or key
    if key not in doc:
        raise CalibrationFileError(f"{source}: missing key '{label}'")
    value = doc[key]
    if kind is list and value is None:
        return []
    if not isinstance(value, kind):
        raise CalibrationFileError(
            f"{source}: key '{label}' must be a {_KIND_NAMES.get(kind, kind.__name__)}, "
            f"got {kind_of(value)}"
        )
    return value


_KIND_NAMES = {dict: "mapping", list: "list", str: "string"}


def _float(doc: dict, key: str, label: str) -> float:
    if key not in doc:
        raise CalibrationFileError(f"{label}: missing")
    value = doc[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        if isinstance(value, str) and value.strip().lower() in (".nan", "nan"):
            return math.nan
        raise CalibrationFileError(bounded(f"{label} must be a number, got {kind_of(value)}"))
    try:
        return float(value)
    except OverflowError:  # an integer with hundreds of digits
        raise CalibrationFileError(
            bounded(f"{label} is an integer too large for a float ({value.bit_length()} bits)")
        ) from None


def calibration_yaml(calibration: Calibration) -> str:
    """The YAML text `write_calibration` writes (for writers of their own, e.g. DataRoots)."""
    return "# xyt calibration: SI units (m, rad, m/px; u0, v0 in px)\n" + yaml.safe_dump(
        calibration.to_dict(), sort_keys=False, default_flow_style=False, width=100
    )


def write_calibration(path: str | os.PathLike[str], calibration: Calibration) -> Path:
    """Write `calibration` as YAML to `path` atomically (temp file + fsync + rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, calibration_yaml(calibration).encode("utf-8"))
    return path


def read_calibration(
    path: str | os.PathLike[str], roots: DataRoots | None = None, root: str | None = None
) -> Calibration:
    """Read and check a calibration YAML file (see the module docstring).

    roots: read `path` inside these data roots (relative: in `root`, default the
    default root) through `DataRoots.read_text`, no link out of them followed; without
    it `path` is a file the user named. Raises `CalibrationFileError` only: missing, not
    a regular file, outside the roots, larger than MAX_FILE_BYTES, not UTF-8, not YAML
    (duplicate keys and alias bombs included, `yaml_files`), not a calibration or not
    physical.
    """
    where = bounded_path(path)
    if roots is None:
        text = read_text_file(
            path, max_bytes=MAX_FILE_BYTES, error=CalibrationFileError, what="calibration file"
        )
    else:
        try:
            text = roots.read_text(path, max_bytes=MAX_FILE_BYTES, root=root)
        except DataPathError as exc:
            raise CalibrationFileError(bounded(str(exc))) from None
    try:
        doc = load_yaml(text, where)
    except YamlFileError as exc:
        raise CalibrationFileError(bounded(str(exc))) from None
    try:
        return Calibration.from_dict(doc, where)
    except CalibrationFileError as exc:
        raise CalibrationFileError(bounded(str(exc))) from None
    except (ValueError, TypeError, RecursionError) as exc:
        raise CalibrationFileError(bounded(f"{where}: {exc}")) from None
