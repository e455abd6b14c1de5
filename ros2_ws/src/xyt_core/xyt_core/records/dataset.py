"""Calibration dataset files: one CSV row per collected sample, written as collected.

Format (version 1)::

    # format_version: 1
    # sequence: self
    # scale_m_per_px: 9.379e-07
    # created: 2025-01-31T14:03:12.123456+00:00
    # units: x_m y_m [m]; theta_rad [rad]; u_px v_px servo_error_px [px]; stamp_s [s]
    # any_other_key: free text
    index,sequence,pose,cycle,x_m,y_m,theta_rad,u_px,v_px,servo_error_px,stamp_s
    0,self,0,0,0.000309,0.000213,0.0,511.62,383.41,0.21,1738332192.5
    1,self,1,0,0.000312,0.000206,0.0872664626,,,,1738332199.1

* Metadata: lines ``# key: value`` before the header row (keys: letters, digits,
  ``_``, ``-``, ``.``). ``format_version``, ``sequence``, ``created`` (ISO 8601) and
  ``units`` are always written; ``scale_m_per_px`` (λ, eq. 7) when known; free keys
  are allowed. Other ``#`` lines are comments.
* Columns: ``index`` running sample number from 0; ``sequence`` ("scale", "self",
  "classical", "validate", ...); ``pose`` pose / test-point number; ``cycle``
  repetition; joints ``x_m``, ``y_m`` [m], ``theta_rad`` [rad] (encoder readings);
  centroid ``u_px``, ``v_px`` [px], **empty when not measured**; ``servo_error_px``
  distance to the servo target [px], empty if not servoed; ``stamp_s`` time [s]
  (POSIX), empty if unknown. Floats are written with ``repr`` (exact round trip).
* ``DatasetWriter`` appends each row, flushes and fsyncs it before returning, so an
  interrupted sequence loses at most the sample in progress. ``read_dataset`` ignores
  a last line left incomplete by such an interruption (no trailing newline and not
  parseable) and says so in ``Dataset.truncated``; any other malformed line is an
  error naming the line.

Import format (read, never written): a bench export with a header row naming some of
the columns above in any order, at least ``x_m, y_m, theta_rad`` and optionally
``u_px, v_px`` (both or neither), e.g. ``x_m, y_m, theta_rad, u_px, v_px``. Names may
be padded with spaces or double quotes; ``# key: value`` lines before the header are
metadata as above (``scale_m_per_px`` for instance). Absent columns read as: index
and pose the row number from 0, cycle 0, sequence "" (unnamed: usable by either
method), the rest NaN. ``Dataset.columns`` says which columns the file had. Without
``u_px, v_px`` the file is a self-calibration dataset (joints at the fixed image
point); classical calibration needs them (``rows_for_method`` says so).

Limits, checked before parsing: ``MAX_FILE_BYTES``, ``MAX_ROWS``; only regular
UTF-8 files are read (a BOM is dropped). Errors are `DatasetFormatError` (a
`DatasetError`, a ValueError) of at most 200 characters naming the file and line;
nothing of a file is quoted before its header row shows it is a dataset, and then at
most a 20-character cell.
"""

from __future__ import annotations

import datetime as _dt
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

from xyt_core.records.data_roots import DataPathError, DataRoots
from xyt_core.records.errors import read_text_file
from xyt_core.records.text import bounded, bounded_path

FORMAT_VERSION = "1"
COLUMNS = (
    "index",
    "sequence",
    "pose",
    "cycle",
    "x_m",
    "y_m",
    "theta_rad",
    "u_px",
    "v_px",
    "servo_error_px",
    "stamp_s",
)
UNITS = "x_m y_m [m]; theta_rad [rad]; u_px v_px servo_error_px [px]; stamp_s [s]"
_KEY = re.compile(r"^[A-Za-z0-9_.\-]+$")
_SEQUENCE = re.compile(r"^[A-Za-z0-9_.\-]*$")
_OPTIONAL = ("u_px", "v_px", "servo_error_px", "stamp_s")
REQUIRED_COLUMNS = ("x_m", "y_m", "theta_rad")
#: Largest dataset file read (bytes); a written row is about 120 bytes.
MAX_FILE_BYTES = 64 * 2**20
#: Largest number of lines in a dataset file (rows, metadata and comments).
MAX_ROWS = 500_000
_MAX_INT = 2**31 - 1
_MAX_SEQUENCE = 64


class DatasetError(ValueError):
    """A dataset (file or arrays) cannot be used as given; the message says why."""


class DatasetFormatError(DatasetError):
    """A dataset file is malformed; the message names the file and line."""


@dataclass(frozen=True)
class Dataset:
    """Samples of a dataset file as numpy arrays (SI, px; NaN where a value is empty)."""

    metadata: dict[str, str]
    index: np.ndarray
    sequence: np.ndarray
    pose: np.ndarray
    cycle: np.ndarray
    x: np.ndarray
    y: np.ndarray
    theta: np.ndarray
    u: np.ndarray
    v: np.ndarray
    servo_error: np.ndarray
    stamp: np.ndarray
    path: Path | None = None
    truncated: bool = False
    lines: np.ndarray = field(default_factory=lambda: np.empty(0, dtype=int))
    columns: tuple[str, ...] = COLUMNS  # the columns the file had (import format: fewer)

    def __len__(self) -> int:
        return int(self.index.size)

    @property
    def _where(self) -> str:
        return bounded_path(self.path) if self.path else "dataset"

    @property
    def scale_m_per_px(self) -> float | None:
        """λ [m/px] from the metadata, None if absent or empty."""
        text = self.metadata.get("scale_m_per_px", "").strip()
        if not text:
            return None
        try:
            value = float(text)
        except ValueError:
            raise DatasetFormatError(
                bounded(f"{self._where}: metadata scale_m_per_px is not a number")
            ) from None
        if not math.isfinite(value):
            return None
        if value <= 0.0:
            raise DatasetFormatError(
                bounded(f"{self._where}: metadata scale_m_per_px must be > 0 m/px")
            )
        return value

    @property
    def has_centroid(self) -> np.ndarray:
        """True for samples with a measured centroid (u and v present)."""
        return np.isfinite(self.u) & np.isfinite(self.v)

    @property
    def sequences(self) -> list[str]:
        """Distinct sequence names, in order of first appearance."""
        return list(dict.fromkeys(self.sequence.tolist()))

    def select(self, mask: np.ndarray) -> Dataset:
        """The samples where mask is true (same metadata)."""
        mask = np.asarray(mask, dtype=bool)
        arrays = {
            name: getattr(self, name)[mask]
            for name in (
                "index", "sequence", "pose", "cycle", "x", "y", "theta",
                "u", "v", "servo_error", "stamp", "lines",
            )
        }  # fmt: skip
        return Dataset(
            metadata=dict(self.metadata),
            path=self.path,
            truncated=self.truncated,
            columns=self.columns,
            **arrays,
        )


def _format_float(value: float | None) -> str:
    if value is None:
        return ""
    value = float(value)
    return "" if math.isnan(value) else repr(value)


class DatasetWriter:
    """Append-only dataset CSV writer; each ``append`` is on disk (fsync) when it returns."""

    def __init__(
        self,
        path: str | Path,
        *,
        sequence: str,
        scale_m_per_px: float | None = None,
        metadata: dict[str, str] | None = None,
        created: _dt.datetime | None = None,
        overwrite: bool = False,
        sync_each: bool = True,
    ) -> None:
        """`sync_each` (default): every sample is on disk when `append` returns, as a
        sequence needs (a crash loses nothing). False for writing a whole dataset at
        once (an export, synthetic data): one fsync at close."""
        self.path = Path(path)
        self._sync_each = sync_each
        self.sequence = _check_sequence(sequence)
        created = created or _dt.datetime.now(_dt.UTC)
        header: dict[str, str] = {
            "format_version": FORMAT_VERSION,
            "sequence": sequence,
            "created": created.isoformat(),
            "units": UNITS,
        }
        if scale_m_per_px is not None:
            if not (math.isfinite(scale_m_per_px) and scale_m_per_px > 0):
                raise ValueError(f"scale_m_per_px must be finite and > 0, got {scale_m_per_px}")
            header["scale_m_per_px"] = repr(float(scale_m_per_px))
        for key, value in (metadata or {}).items():
            if not _KEY.match(key):
                raise ValueError(f"metadata key {key!r}: use letters, digits, '_', '-', '.'")
            if key in header:
                raise ValueError(f"metadata key {key!r} is written by DatasetWriter itself")
            text = str(value)
            if "\n" in text or "\r" in text:
                raise ValueError(f"metadata value of {key!r} must be one line")
            header[key] = text
        self._file = open(self.path, "w" if overwrite else "x", encoding="utf-8", newline="")
        self._index = 0
        self._file.write("".join(f"# {k}: {v}\n" for k, v in header.items()))
        self._file.write(",".join(COLUMNS) + "\n")
        self._sync()
        try:  # make the new directory entry durable too
            fd = os.open(self.path.parent, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        except OSError:
            pass

    def _sync(self) -> None:
        self._file.flush()
        os.fsync(self._file.fileno())

    @property
    def count(self) -> int:
        """Number of samples written."""
        return self._index

    def append(
        self,
        *,
        pose: int,
        x: float,
        y: float,
        theta: float,
        u: float | None = None,
        v: float | None = None,
        servo_error: float | None = None,
        cycle: int = 0,
        stamp: float | None = None,
        sequence: str | None = None,
    ) -> int:
        """Write one sample (joints m, rad; centroid px or None) and fsync; returns its index."""
        if self._file.closed:
            raise ValueError(f"{self.path}: writer is closed")
        for name, value in (("x", x), ("y", y), ("theta", theta)):
            if not math.isfinite(value):
                raise ValueError(f"sample {self._index}: joint {name} is not finite ({value})")
        seq = self.sequence if sequence is None else _check_sequence(sequence)
        row = [
            str(self._index),
            seq,
            str(int(pose)),
            str(int(cycle)),
            repr(float(x)),
            repr(float(y)),
            repr(float(theta)),
            _format_float(u),
            _format_float(v),
            _format_float(servo_error),
            _format_float(stamp),
        ]
        self._file.write(",".join(row) + "\n")
        if self._sync_each:
            self._sync()
        self._index += 1
        return self._index - 1

    def close(self) -> None:
        """Close the file (samples are already on disk)."""
        if not self._file.closed:
            self._sync()
            self._file.close()

    def __enter__(self) -> DatasetWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def _check_sequence(sequence: str) -> str:
    if not _SEQUENCE.match(sequence):
        raise ValueError(f"sequence name {sequence!r}: use letters, digits, '_', '-', '.'")
    return sequence


def _cell(text: str) -> str:
    """A short, printable quotation of one cell (at most 20 characters)."""
    return repr(bounded(text, 20))


def _parse_row(fields: list[str], columns: tuple[str, ...] = COLUMNS) -> tuple:
    """One data row → typed tuple in `columns` order; ValueError names the column at fault."""
    if len(fields) != len(columns):
        raise ValueError(f"expected {len(columns)} fields, got {len(fields)}")
    values: list = []
    for name, text in zip(columns, fields, strict=True):
        text = text.strip()
        if columns is not COLUMNS:
            text = text.strip('"').strip()
        if name == "sequence":
            if len(text) > _MAX_SEQUENCE or not _SEQUENCE.match(text):
                raise ValueError(
                    f"column sequence: use at most {_MAX_SEQUENCE} letters, digits, '_', '-', '.'"
                )
            values.append(text)
            continue
        if name in ("index", "pose", "cycle"):
            try:
                number = int(text)
            except ValueError:
                raise ValueError(f"column {name}: not an integer: {_cell(text)}") from None
            if number < 0:
                raise ValueError(f"column {name}: negative: {number}")
            if number > _MAX_INT:
                raise ValueError(f"column {name}: larger than {_MAX_INT}")
            values.append(number)
            continue
        if text == "" and name in _OPTIONAL:
            values.append(math.nan)
            continue
        try:
            number = float(text)
        except ValueError:
            raise ValueError(f"column {name}: not a number: {_cell(text)}") from None
        if not math.isfinite(number) and name not in _OPTIONAL:
            raise ValueError(f"column {name}: not finite: {_cell(text)}")
        values.append(number)
    return tuple(values)


def _header_columns(line: str) -> tuple[str, ...]:
    """The columns a header row names: the written format, or the import format."""
    names = tuple(h.strip().strip('"').strip() for h in line.split(","))
    if names == COLUMNS:
        return COLUMNS
    expected = "header row must be xyt's or name x_m, y_m, theta_rad[, u_px, v_px] in any order"
    unknown = [k for k, n in enumerate(names, start=1) if n not in COLUMNS]
    if unknown:
        raise ValueError(f"{expected}: column {unknown[0]} is none of them")
    if len(set(names)) != len(names):
        raise ValueError(f"{expected}: a column is named twice")
    missing = [n for n in REQUIRED_COLUMNS if n not in names]
    if missing:
        raise ValueError(f"{expected}: {', '.join(missing)} missing")
    if ("u_px" in names) != ("v_px" in names):
        raise ValueError(f"{expected}: u_px and v_px go together")
    return names


def read_dataset(
    path: str | Path, roots: DataRoots | None = None, root: str | None = None
) -> Dataset:
    """Read a dataset CSV: the format DatasetWriter writes, or the import format.

    roots: read `path` inside these data roots (relative: in `root`) through
    `DataRoots.read_text`, no link out of them followed. Raises DatasetFormatError (see
    the module docstring for the formats and limits).
    """
    path = Path(path)
    where = bounded_path(path)
    if roots is None:
        text = read_text_file(path, max_bytes=MAX_FILE_BYTES, error=DatasetFormatError, what="file")
    else:
        try:
            text = roots.read_text(path, max_bytes=MAX_FILE_BYTES, root=root)
        except DataPathError as exc:
            raise DatasetFormatError(bounded(str(exc))) from None
        if text.startswith("\ufeff"):
            text = text[1:]  # a UTF-8 BOM, as read_text_file drops it
    count = text.count("\n")
    if count > MAX_ROWS:
        raise DatasetFormatError(
            bounded(f"{where}: {count} lines is more than the limit of {MAX_ROWS} (MAX_ROWS)")
        )
    raw_lines = text.split("\n")
    ends_with_newline = text.endswith("\n")
    if ends_with_newline:
        raw_lines.pop()
    metadata: dict[str, str] = {}
    rows: list[tuple] = []
    line_numbers: list[int] = []
    columns: tuple[str, ...] = ()
    truncated = False
    for number, line in enumerate(raw_lines, start=1):
        line = line.rstrip("\r")
        if not columns:
            if line.startswith("#"):
                body = line[1:].strip()
                key, sep, value = body.partition(":")
                if sep and _KEY.match(key.strip()):
                    metadata[key.strip()] = value.strip()
                continue
            if not line.strip():
                continue
            try:
                columns = _header_columns(line)
            except ValueError as exc:
                raise DatasetFormatError(bounded(f"{where}:{number}: {exc}")) from None
            continue
        if not line.strip() or line.startswith("#"):
            continue
        try:
            rows.append(_parse_row(line.split(","), columns))
            line_numbers.append(number)
        except ValueError as exc:
            if number == len(raw_lines) and not ends_with_newline:
                truncated = True  # the sample in progress when the writer was interrupted
                continue
            raise DatasetFormatError(bounded(f"{where}:{number}: {exc}")) from None
    if not columns:
        raise DatasetFormatError(bounded(f"{where}: no header row ({','.join(COLUMNS)}) found"))
    version = metadata.get("format_version")
    if version is not None and version != FORMAT_VERSION:
        raise DatasetFormatError(
            bounded(
                f"{where}: format_version {_cell(version)} is not supported "
                f"(this reader: {FORMAT_VERSION})"
            )
        )
    n = len(rows)
    by_name = dict(zip(columns, zip(*rows, strict=True), strict=True)) if rows else {}

    def _col(name: str, dtype: type, default: Any) -> np.ndarray:
        if name in by_name:
            return np.asarray(by_name[name], dtype=dtype)
        if callable(default):
            return default()
        return np.full(n, default, dtype=dtype)

    index = _col("index", int, lambda: np.arange(n, dtype=int))
    return Dataset(
        metadata=metadata,
        index=index,
        sequence=_col("sequence", str, "") if n else np.empty(0, dtype=str),
        pose=_col("pose", int, lambda: np.arange(n, dtype=int)),
        cycle=_col("cycle", int, 0),
        x=_col("x_m", float, math.nan),
        y=_col("y_m", float, math.nan),
        theta=_col("theta_rad", float, math.nan),
        u=_col("u_px", float, math.nan),
        v=_col("v_px", float, math.nan),
        servo_error=_col("servo_error_px", float, math.nan),
        stamp=_col("stamp_s", float, math.nan),
        path=path,
        truncated=truncated,
        lines=np.asarray(line_numbers, dtype=int),
        columns=columns,
    )


_KNOWN_SEQUENCES = ("scale", "self", "classical", "validate")


def rows_for_method(data: Dataset, method: str) -> tuple[Dataset, list[str]]:
    """The rows of `data` a calibration `method` ("self" or "classical") identifies from.

    Rows of the sequence named like the method when the file names known sequences,
    else every row (import format: unnamed); classical keeps the rows with a measured
    centroid. Returns the rows and notes for people (what was skipped). Raises
    DatasetError when nothing usable is left (no such sequence, no centroid columns).
    """
    if method not in ("self", "classical"):
        raise DatasetError(f"method must be 'self' or 'classical', got {bounded(method, 20)!r}")
    where = bounded_path(data.path) if data.path else "dataset"
    notes: list[str] = []
    if method == "classical" and "u_px" not in data.columns:
        raise DatasetError(
            bounded(
                f"{where}: no u_px, v_px columns: a self-calibration dataset (joints at the "
                "fixed image point); classical calibration needs measured centroids"
            )
        )
    mine = data.sequence == method
    if not mine.any():
        names = data.sequences
        if any(n in _KNOWN_SEQUENCES for n in names):
            listing = ", ".join(bounded(n, 20) for n in names[:8]) or "none"
            raise DatasetError(
                bounded(f"{where}: no '{method}' samples (sequences in the file: {listing})")
            )
        mine = np.ones(len(data), dtype=bool)
    elif not mine.all():
        notes.append(f"using the {int(mine.sum())} '{method}' samples of {len(data)}")
    data = data.select(mine)
    if method == "classical":
        found = data.has_centroid
        if (~found).any():
            notes.append(f"skipped {int((~found).sum())} samples without a centroid")
            data = data.select(found)
    if len(data) == 0:
        what = "with a measured centroid " if method == "classical" else ""
        raise DatasetError(bounded(f"{where}: no '{method}' samples {what}to identify from"))
    if data.truncated:
        notes.append("ignored an incomplete last line (interrupted recording)")
    return data, notes
