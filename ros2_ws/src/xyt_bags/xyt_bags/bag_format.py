"""What xyt's rosbag2 bags are, shared by `bag_reader` and `bag_writer`: the errors,
the storages, the offered QoS profiles and the session's topics (no ROS import).

A session bag is a rosbag2 folder (``metadata.yaml`` + one storage file, MCAP by
default or sqlite3) as ``ros2 bag record`` on ROS 2 Jazzy writes it: metadata
version 9, serialization format ``cdr``, the offered QoS profiles of each topic
in ``metadata.yaml`` (a YAML list with string enums) and in the storage file
(MCAP channel metadata / sqlite3 ``topics`` table), the type description hash
(RIHS01) and, in MCAP, the message definitions as ``ros2msg`` schemas.

The bag modules: `bag_typestore` (the types: ROS 2 Jazzy's and xyt_interfaces'),
`bag_writer` (`BagWriter`), `bag_reader` (`BagReader`), `bag_recovery` (a damaged
MCAP file read record by record), `bag_dataset` (a session's measurements and
calibration), `bag_ros` (rclpy message classes and QoS).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import StoragePlugin

__all__ = [
    "INFINITE",
    "INTERFACE_PACKAGE",
    "METADATA_VERSION",
    "SESSION_TOPICS",
    "STORAGES",
    "BagDecodeError",
    "BagError",
    "BagExistsError",
    "BagMetadataError",
    "BagNotFoundError",
    "BagStorageError",
    "SessionTopic",
    "UnknownMessageTypeError",
    "UnsupportedStorageError",
    "offered_qos",
]

INTERFACE_PACKAGE = "xyt_interfaces"
STORAGES = ("mcap", "sqlite3")
STORAGE_PLUGINS = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}
STORAGE_SUFFIX = {".mcap": "mcap", ".db3": "sqlite3"}
METADATA_VERSION = 9  # rosbag2 on Jazzy

# rmw's "infinite" duration as the graph reports it (RMW_DURATION_INFINITE) and
# as `ros2 bag record` on Jazzy writes it for deadline, lifespan and lease duration.
INFINITE = QosTime(9223372036, 854775807)


# ------------------------------------------------------------------------------ errors


class BagError(Exception):
    """A bag cannot be read or written; the message names the file, topic or type."""


class BagNotFoundError(BagError, FileNotFoundError):
    """The bag path does not exist."""


class BagExistsError(BagError, FileExistsError):
    """The bag to write exists already (bags are never overwritten)."""


class BagMetadataError(BagError):
    """metadata.yaml is missing, unreadable or malformed."""


class BagStorageError(BagError):
    """A storage file (.mcap / .db3) is missing, truncated or corrupt."""


class UnsupportedStorageError(BagError):
    """The storage plugin or file kind is not one this module reads or writes."""


class UnknownMessageTypeError(BagError):
    """A topic's message type is unknown and the bag carries no definition for it."""

    def __init__(self, msgtype: str, topic: str, detail: str = "") -> None:
        self.msgtype = msgtype
        self.topic = topic
        text = (
            f"unknown message type {msgtype!r} on topic {topic!r}: not a ROS 2 Jazzy or "
            f"{INTERFACE_PACKAGE} type"
        )
        super().__init__(text + (f" ({detail})" if detail else ""))


class BagDecodeError(BagError):
    """A message's bytes are not valid CDR for its type."""


# ------------------------------------------------------------------------------ QoS

_RELIABILITY = {e.name.lower(): e for e in QosReliability}
_DURABILITY = {e.name.lower(): e for e in QosDurability}
_HISTORY = {e.name.lower(): e for e in QosHistory}


def offered_qos(
    reliability: str = "reliable",
    durability: str = "volatile",
    history: str = "unknown",
    depth: int = 0,
) -> Qos:
    """One offered QoS profile as ``ros2 bag record`` on Jazzy stores it.

    The graph reports a publisher's reliability and durability; DDS discovery
    does not carry history and depth, which it reports as ``unknown`` / 0.
    Durations are rmw's infinite.
    """
    try:
        return Qos(
            _HISTORY[history],
            int(depth),
            _RELIABILITY[reliability],
            _DURABILITY[durability],
            INFINITE,
            INFINITE,
            QosLiveliness.AUTOMATIC,
            INFINITE,
            False,
        )
    except KeyError as exc:
        raise ValueError(
            f"unknown QoS policy value {exc.args[0]!r}: reliability in {sorted(_RELIABILITY)}, "
            f"durability in {sorted(_DURABILITY)}, history in {sorted(_HISTORY)}"
        ) from None


@dataclass(frozen=True)
class SessionTopic:
    """A topic of a recorded session: its type, the QoS its publisher offers, if optional."""

    msgtype: str
    qos: Qos
    optional: bool = False  # recorded only on request (large or simulation-only streams)


# The session's topics (docs/conventions.md, "ROS names").
SESSION_TOPICS: Mapping[str, SessionTopic] = {
    "/xyt/joint_states": SessionTopic("sensor_msgs/msg/JointState", offered_qos()),
    "/xyt/centroid": SessionTopic("xyt_interfaces/msg/Centroid", offered_qos()),
    "/xyt_calibration/measurements": SessionTopic("xyt_interfaces/msg/Measurement", offered_qos()),
    "/xyt_calibration/calibration": SessionTopic(
        "xyt_interfaces/msg/Calibration", offered_qos(durability="transient_local")
    ),
    "/diagnostics": SessionTopic("diagnostic_msgs/msg/DiagnosticArray", offered_qos()),
    # each frame's header (and AOI): a replay gives calibration_node's pipelined path its
    # "frame taken" and vision_node its AOI offsets, as the live camera did
    "/camera/camera_info": SessionTopic("sensor_msgs/msg/CameraInfo", offered_qos()),
    "/camera/image_raw": SessionTopic(
        "sensor_msgs/msg/Image", offered_qos(reliability="best_effort"), optional=True
    ),
    "/xyt/sim/ground_truth/tool_tip": SessionTopic(
        "geometry_msgs/msg/PointStamped", offered_qos(), optional=True
    ),
}
