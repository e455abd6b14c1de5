"""A recorded session's measurements and calibration, from and to a bag (no ROS import).

- `measurements_from_bag(path)`: the ``/xyt_calibration/measurements`` messages
  as the `xyt_core.dataset.Dataset` that `read_dataset` returns for the
  session's CSV file (same columns, SI units, NaN where a value is absent).
- `calibration_from_bag(path)`: the last calibration published on
  ``/xyt_calibration/calibration`` (the live result) as a
  `xyt_core.records.calibration.Calibration`, with the recording metadata
  (seed, ...) in its ``extra``.
- `read_session(path)`: both, with the bag's metadata.
- `reidentify_from_bag(path, seed)`: the science core's identification re-run
  offline on the recorded measurements (no hardware, no simulator, no ROS).
- `write_session_bag(path, dataset, calibration)`: the inverse, for tests,
  benchmarks and converting an old CSV session into a bag.

Recording metadata are the bag's ``custom_data`` (``ros2 bag record --custom-data``):
keys ``xyt_calibration.<name>`` (e.g. ``xyt_calibration.seed``), or
``xyt_calibration.<method>.<name>`` for one method of a multi-sequence session.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from xyt_common.calibration_msg import calibration_fields, calibration_from_msg
from xyt_core.records.calibration import Calibration
from xyt_core.records.calibration_checks import METHODS
from xyt_core.records.dataset import FORMAT_VERSION, UNITS, Dataset

from .bag_format import BagError
from .bag_reader import BagReader
from .bag_recovery import BagRecovery
from .bag_typestore import default_message, ns_to_stamp, stamp_to_ns
from .bag_writer import BagWriter

if TYPE_CHECKING:
    from xyt_core.identification.result import IdentificationResult

__all__ = [
    "CALIBRATION_TOPIC",
    "MEASUREMENT_TOPIC",
    "METADATA_PREFIX",
    "RecordedSession",
    "calibration_from_bag",
    "calibration_from_message",
    "calibration_message",
    "measurement_message",
    "measurements_from_bag",
    "read_session",
    "recorded_seed",
    "reidentify_from_bag",
    "write_session_bag",
]

MEASUREMENT_TOPIC = "/xyt_calibration/measurements"
CALIBRATION_TOPIC = "/xyt_calibration/calibration"
MEASUREMENT_TYPE = "xyt_interfaces/msg/Measurement"
CALIBRATION_TYPE = "xyt_interfaces/msg/Calibration"
METADATA_PREFIX = "xyt_calibration."


def _iso(ns: int) -> str:
    return datetime.fromtimestamp(ns / 1e9, UTC).isoformat(timespec="microseconds")


def session_metadata(custom_data: Mapping[str, str], method: str | None = None) -> dict[str, str]:
    """The ``xyt_calibration.*`` entries of custom_data, method-specific ones winning."""
    plain: dict[str, str] = {}
    specific: dict[str, str] = {}
    for key, value in custom_data.items():
        if not key.startswith(METADATA_PREFIX):
            continue
        name = key[len(METADATA_PREFIX) :]
        head, _, rest = name.partition(".")
        if rest and head in METHODS:
            if head == method:
                specific[rest] = value
        else:
            plain[name] = value
    return {**plain, **specific}


def recorded_seed(custom_data: Mapping[str, str], method: str | None = None) -> int | None:
    """The differential evolution seed recorded with the session, None if absent."""
    text = session_metadata(custom_data, method).get("seed", "").strip()
    if not text:
        return None
    try:
        return int(text)
    except ValueError:
        raise BagError(f"recorded seed {text!r} is not an integer") from None


# ------------------------------------------------------------------------------ reading


def _dataset(
    rows: list[Any],
    path: Path,
    metadata: dict[str, str],
    ordinals: list[int],
    truncated: bool = False,
) -> Dataset:
    def col(get: Any, dtype: type) -> np.ndarray:
        return np.asarray([get(m) for m in rows], dtype=dtype)

    def centroid(m: Any, value: float) -> float:
        return float(value) if m.has_centroid else math.nan

    def stamp(m: Any) -> float:
        sec, nanosec = int(m.header.stamp.sec), int(m.header.stamp.nanosec)
        return sec + nanosec / 1e9 if sec or nanosec else math.nan

    return Dataset(
        metadata=metadata,
        index=col(lambda m: int(m.index), int),
        sequence=np.asarray([str(m.sequence) for m in rows], dtype=str)
        if rows
        else np.empty(0, dtype=str),
        pose=col(lambda m: int(m.pose), int),
        cycle=col(lambda m: int(m.cycle), int),
        x=col(lambda m: float(m.x), float),
        y=col(lambda m: float(m.y), float),
        theta=col(lambda m: float(m.theta), float),
        u=col(lambda m: centroid(m, m.u), float),
        v=col(lambda m: centroid(m, m.v), float),
        servo_error=col(lambda m: float(m.servo_error), float),
        stamp=col(stamp, float),
        path=path,
        truncated=truncated,
        lines=np.asarray(ordinals, dtype=int),
    )


def calibration_from_message(
    msg: Any, *, extra: Mapping[str, Any] | None = None, source: str = ""
) -> Calibration:
    """A Calibration message (rosbags or rclpy object) -> a `Calibration` record.

    The conversion is `xyt_common.calibration_msg.calibration_from_msg`; a
    message that is no physical calibration is a BagError of this bag.
    """
    try:
        return calibration_from_msg(msg, extra=extra, source=source)
    except ValueError as exc:  # CalibrationMessageError, CalibrationError
        raise BagError(str(exc)) from exc


@dataclass(frozen=True)
class RecordedSession:
    """What a session bag holds for identification: measurements, live result, metadata."""

    path: Path
    dataset: Dataset
    calibrations: tuple[Calibration, ...]  # in the order published
    custom_data: dict[str, str] = field(default_factory=dict)
    recovery: BagRecovery | None = None  # set when the bag was damaged and read by scanning

    @property
    def calibration(self) -> Calibration | None:
        """The last calibration published during the session (the live result)."""
        return self.calibrations[-1] if self.calibrations else None

    def calibration_of(self, method: str) -> Calibration | None:
        """The last calibration of one method ("self" / "classical"), None if none."""
        found = [c for c in self.calibrations if c.method == method]
        return found[-1] if found else None

    def seed(self, method: str | None = None) -> int | None:
        """The recorded differential evolution seed (of `method` if recorded per method)."""
        return recorded_seed(self.custom_data, method)


def read_session(
    path: Path | str, *, sequence: str | None = None, recover: bool = True
) -> RecordedSession:
    """Measurements (optionally of one sequence) and calibrations of a session bag.

    recover: a truncated or unindexed MCAP bag (a killed session) is read up
    to its damage (`BagReader` ``recover``); ``recovery`` of the result then
    says what was lost (``metadata["recovered"]`` of the dataset too).
    """
    path = Path(path)
    rows: list[Any] = []
    ordinals: list[int] = []
    calibrations: list[Calibration] = []
    with BagReader(path, recover=recover) as reader:
        recovery = reader.recovery
        custom = reader.custom_data
        if MEASUREMENT_TOPIC not in reader.topics:
            raise BagError(
                f"{path}: no {MEASUREMENT_TOPIC} topic (the session's measurements); "
                f"topics: {list(reader.topics)}"
            )
        topics = [MEASUREMENT_TOPIC]
        if CALIBRATION_TOPIC in reader.topics:
            topics.append(CALIBRATION_TOPIC)
        for topic in topics:
            msgtype = reader.topics[topic].msgtype
            expected = MEASUREMENT_TYPE if topic == MEASUREMENT_TOPIC else CALIBRATION_TYPE
            if msgtype != expected:
                raise BagError(f"{path}: topic {topic!r} has type {msgtype!r}, expected {expected}")
        count = 0
        start_ns = reader.start_ns if reader.message_count else 0
        for item in reader.messages(topics):
            if item.topic == MEASUREMENT_TOPIC:
                count += 1
                if sequence is None or item.message.sequence == sequence:
                    rows.append(item.message)
                    ordinals.append(count)
            else:
                method = str(item.message.method) or "none"
                extra = {
                    "source_bag": str(path),
                    "received_ns": int(item.timestamp_ns),
                    **session_metadata(custom, method),
                }
                if "seed" in extra:
                    extra["seed"] = recorded_seed(custom, method)
                calibrations.append(
                    calibration_from_message(item.message, extra=extra, source=str(path))
                )
    sequences = list(dict.fromkeys(str(m.sequence) for m in rows))
    method = sequences[0] if len(sequences) == 1 else None
    meta: dict[str, str] = {
        "format_version": FORMAT_VERSION,
        "sequence": ",".join(sequences),
        "created": _iso(start_ns) if start_ns else "",
        "units": UNITS,
        "source_bag": str(path),
    }
    scale = session_metadata(custom, method).get("scale_m_per_px")
    cal_scales = [c.scale for c in calibrations if math.isfinite(c.scale) and c.scale > 0]
    if scale is None and cal_scales:
        scale = repr(float(cal_scales[-1]))
    if scale is not None:
        meta["scale_m_per_px"] = scale
    for key, value in session_metadata(custom, method).items():
        meta.setdefault(key, value)
    if recovery is not None:
        meta["recovered"] = recovery.summary()
    lost = recovery is not None and not recovery.lossless
    dataset = _dataset(rows, path, meta, ordinals, truncated=lost)
    return RecordedSession(path, dataset, tuple(calibrations), custom, recovery)


def measurements_from_bag(path: Path | str, *, sequence: str | None = None) -> Dataset:
    """The session's measurements as the `Dataset` `read_dataset` gives for its CSV file.

    Taken from ``/xyt_calibration/measurements`` in receive order. ``metadata``
    holds ``scale_m_per_px`` (from the recording metadata, else the last
    calibration's λ), the recording metadata (``seed``, ...) and ``source_bag``;
    ``lines`` holds each sample's 1-based position on the topic.
    """
    return read_session(path, sequence=sequence).dataset


def calibration_from_bag(path: Path | str, *, method: str | None = None) -> Calibration | None:
    """The last calibration (of `method`, if given) published in the session, or None."""
    session = read_session(path)
    return session.calibration if method is None else session.calibration_of(method)


def _identification_data(session: RecordedSession, method: str) -> Dataset:
    data = session.dataset.select(session.dataset.sequence == method)
    if method == "classical":
        data = data.select(data.has_centroid)
    return data


def reidentify_from_bag(
    path: Path | str,
    seed: int | None = None,
    *,
    method: str | None = None,
    scale: float | None = None,
    session: RecordedSession | None = None,
    **options: Any,
) -> IdentificationResult:
    """Identify again, offline, from a session bag's measurements (§II-D).

    method: "self" or "classical"; default: the method of the last calibration
    recorded in the bag, else the only one of the two sequences it holds.
    seed: the differential evolution seed; default: the seed recorded with the
    session (``xyt_calibration[.<method>].seed``), else the identification's own
    default. scale (classical, λ [m/px]): default the λ of the recorded classical
    calibration, else the session's ``scale_m_per_px``. options go to
    `identify_self_calibration` / `identify_classical` (bounds, cost, popsize, ...).

    Uses every ``Measurement`` of the method's sequence in receive order (classical:
    those with a centroid), the samples the calibration node identified from, so
    the same seed reproduces the live result. Raises `BagError` when the bag does
    not say what to identify, `DatasetError` when the samples cannot be used.
    """
    from xyt_core.identification.solver import identify_classical, identify_self_calibration
    from xyt_core.protocol.servo import servoed_joints

    if session is None:  # (a caller that read it already, e.g. for its recovery, passes it)
        session = read_session(path)
    present = [m for m in ("self", "classical") if m in session.dataset.sequences]
    if method is None:
        recorded = [c.method for c in session.calibrations if c.method in ("self", "classical")]
        if recorded:
            method = recorded[-1]
        elif len(present) == 1:
            method = present[0]
        else:
            raise BagError(
                f"{path}: say which method to identify; the bag holds sequences "
                f"{session.dataset.sequences} and no calibration telling which was identified"
            )
    if method not in ("self", "classical"):
        raise ValueError(f"method must be 'self' or 'classical', got {method!r}")
    if method not in present:
        raise BagError(
            f"{path}: no {method!r} measurements on {MEASUREMENT_TOPIC}; "
            f"sequences: {session.dataset.sequences}"
        )
    if seed is None:
        seed = session.seed(method)
    if seed is not None:
        options["seed"] = int(seed)
    data = _identification_data(session, method)
    if method == "self":
        x, y, _ = servoed_joints(data.x, data.y, data.u, data.v, data.metadata)
        return identify_self_calibration(x, y, data.theta, **options)
    if scale is None:
        live = session.calibration_of("classical")
        if live is not None and math.isfinite(live.scale) and live.scale > 0:
            scale = live.scale
        else:
            scale = session.dataset.scale_m_per_px
    if scale is None:
        raise BagError(
            f"{path}: no scale λ recorded (no classical calibration, no scale_m_per_px); "
            "give scale= [m/px]"
        )
    return identify_classical(data.x, data.y, data.theta, data.u, data.v, scale, **options)


# ------------------------------------------------------------------------------ writing


def _seconds_stamp(seconds: float, typestore: Any) -> Any:
    """POSIX seconds -> Time, split so that sec + nanosec / 1e9 gives the float back."""
    if not math.isfinite(seconds) or seconds <= 0:
        return ns_to_stamp(0, typestore)
    sec = math.floor(seconds)
    nanosec = round((seconds - sec) * 1e9)
    if nanosec >= 1_000_000_000:
        sec, nanosec = sec + 1, nanosec - 1_000_000_000
    return ns_to_stamp(sec * 1_000_000_000 + nanosec, typestore)


def measurement_message(dataset: Dataset, i: int, typestore: Any = None) -> Any:
    """Sample `i` of a dataset as an ``xyt_interfaces/msg/Measurement`` (rosbags object)."""
    u, v = float(dataset.u[i]), float(dataset.v[i])
    has = math.isfinite(u) and math.isfinite(v)
    header = default_message(
        "std_msgs/msg/Header", typestore, stamp=_seconds_stamp(float(dataset.stamp[i]), typestore)
    )
    return default_message(
        MEASUREMENT_TYPE,
        typestore,
        header=header,
        sequence=str(dataset.sequence[i]),
        index=int(dataset.index[i]),
        pose=int(dataset.pose[i]),
        cycle=int(dataset.cycle[i]),
        x=float(dataset.x[i]),
        y=float(dataset.y[i]),
        theta=float(dataset.theta[i]),
        has_centroid=has,
        u=u if has else math.nan,
        v=v if has else math.nan,
        servo_error=float(dataset.servo_error[i]),
    )


def calibration_message(
    cal: Calibration | None, typestore: Any = None, stamp_ns: int = 0, drift: Any = None
) -> Any:
    """A `Calibration` record as an ``xyt_interfaces/msg/Calibration`` (rosbags
    object): the fields of `xyt_common.calibration_msg.calibration_fields`, the one
    conversion, so the extended model and the drift fields are kept; `drift`: the drift
    model's current estimate (offset, covariance), or None."""
    return default_message(
        CALIBRATION_TYPE,
        typestore,
        header=default_message(
            "std_msgs/msg/Header", typestore, stamp=ns_to_stamp(stamp_ns, typestore)
        ),
        **calibration_fields(cal, drift),
    )


def write_session_bag(
    path: Path | str,
    dataset: Dataset,
    calibration: Calibration | None = None,
    *,
    storage: str = "mcap",
    start_ns: int = 1_700_000_000_000_000_000,
    period_s: float = 0.1,
    custom_data: Mapping[str, str] | None = None,
    drift: Any = None,
) -> Path:
    """A session bag holding a dataset's samples (and a calibration after them, with the
    drift estimate `drift` if given: `calibration_message`).

    A sample's receive time is its stamp; without one (or out of order) it is
    `period_s` after the previous sample's (the first at `start_ns`).
    ``custom_data`` keys without the prefix get ``xyt_calibration.``; λ of the
    dataset is recorded as ``scale_m_per_px``.
    """
    path = Path(path)
    custom = {
        (k if k.startswith(METADATA_PREFIX) else METADATA_PREFIX + k): str(v)
        for k, v in (custom_data or {}).items()
    }
    if dataset.scale_m_per_px is not None:
        custom.setdefault(METADATA_PREFIX + "scale_m_per_px", repr(dataset.scale_m_per_px))
    period_ns = round(period_s * 1e9)
    with BagWriter(path, storage=storage, custom_data=custom) as writer:
        writer.add_topic(MEASUREMENT_TOPIC, MEASUREMENT_TYPE)
        last = start_ns - period_ns
        for i in range(len(dataset)):
            msg = measurement_message(dataset, i, writer.typestore)
            stamp_ns = stamp_to_ns(msg.header.stamp)
            t = stamp_ns if stamp_ns > last else last + period_ns
            writer.write(MEASUREMENT_TOPIC, msg, t)
            last = t
        if calibration is not None:
            writer.add_topic(CALIBRATION_TOPIC, CALIBRATION_TYPE)
            t = last + round(period_s * 1e9)
            writer.write(
                CALIBRATION_TOPIC, calibration_message(calibration, writer.typestore, t, drift), t
            )
    return path
