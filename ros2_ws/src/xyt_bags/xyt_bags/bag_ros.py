"""ROS glue shared by the recorder and the player: message classes, QoS, definitions.

- `message_class("pkg/msg/Type")`: the rclpy (rosidl Python) class of a type name as
  bags spell it, also for service and action parts (``pkg/srv/T_Request``,
  ``pkg/action/T_FeedbackMessage``, ...).
- `qos_from_rclpy` / `offered_qos_profiles`: offered QoS as the graph reports it
  (``get_publishers_info_by_topic``), in the bag's representation.
- `playback_qos`: the profile a player offers for a recorded topic, from the
  offers recorded in the bag (what ``ros2 bag play`` does: a latched topic stays
  latched, best-effort stays best-effort).
- `definition_from_class`: a ``ros2msg`` definition built from a rosidl Python
  class, for recording a type the typestore does not know.
"""

from __future__ import annotations

import importlib
import re
from collections.abc import Sequence
from typing import Any

from rclpy.node import Node
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
)
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)

from .bag_format import INFINITE, UnknownMessageTypeError
from .bag_reader import BagTopic
from .bag_typestore import normalize_msgtype

__all__ = [
    "definition_from_class",
    "message_class",
    "offered_qos_profiles",
    "playback_qos",
    "qos_from_rclpy",
]

_SRV_PARTS = {"_Request": "Request", "_Response": "Response", "_Event": "Event"}
_ACTION_PARTS = {
    "_SendGoal_Request": ("Impl", "SendGoalService", "Request"),
    "_SendGoal_Response": ("Impl", "SendGoalService", "Response"),
    "_GetResult_Request": ("Impl", "GetResultService", "Request"),
    "_GetResult_Response": ("Impl", "GetResultService", "Response"),
    "_FeedbackMessage": ("Impl", "FeedbackMessage"),
    "_Goal": ("Goal",),
    "_Result": ("Result",),
    "_Feedback": ("Feedback",),
}


def message_class(msgtype: str, topic: str = "<none>") -> type:
    """The rosidl Python class of a type name; `UnknownMessageTypeError` if not importable."""
    name = normalize_msgtype(msgtype)
    pkg, kind, base = name.split("/")
    attrs: tuple[str, ...]
    if kind == "msg":
        attrs = (base,)
    elif kind == "srv":
        suffix = next((s for s in _SRV_PARTS if base.endswith(s)), None)
        if suffix is None:
            raise UnknownMessageTypeError(name, topic, "not a service part (_Request, ...)")
        attrs = (base[: -len(suffix)], _SRV_PARTS[suffix])
    elif kind == "action":
        suffix = next((s for s in _ACTION_PARTS if base.endswith(s)), None)
        if suffix is None:
            raise UnknownMessageTypeError(name, topic, "not an action part (_Goal, ...)")
        attrs = (base[: -len(suffix)], *_ACTION_PARTS[suffix])
    else:
        raise UnknownMessageTypeError(name, topic, f"unknown interface kind {kind!r}")
    try:
        obj: Any = importlib.import_module(f"{pkg}.{kind}")
        for attr in attrs:
            obj = getattr(obj, attr)
    except (ImportError, AttributeError) as exc:
        raise UnknownMessageTypeError(
            name, topic, f"its Python module is not installed or sourced ({exc})"
        ) from None
    return obj


def _time(duration: Any) -> QosTime:
    ns = int(getattr(duration, "nanoseconds", 0))
    if ns >= 2**63 - 1:
        return INFINITE
    sec, nsec = divmod(ns, 1_000_000_000)
    return QosTime(sec, nsec)


def _enum(cls: Any, value: int, unknown: Any) -> Any:
    try:
        return cls(int(value))
    except ValueError:
        return unknown


def qos_from_rclpy(profile: QoSProfile) -> Qos:
    """An rclpy QoS profile (as the graph reports a publisher's) in the bag's form."""
    return Qos(
        _enum(QosHistory, profile.history, QosHistory.UNKNOWN),
        int(profile.depth),
        _enum(QosReliability, profile.reliability, QosReliability.UNKNOWN),
        _enum(QosDurability, profile.durability, QosDurability.UNKNOWN),
        _time(profile.deadline),
        _time(profile.lifespan),
        _enum(QosLiveliness, profile.liveliness, QosLiveliness.UNKNOWN),
        _time(profile.liveliness_lease_duration),
        bool(profile.avoid_ros_namespace_conventions),
    )


def offered_qos_profiles(node: Node, topic: str) -> tuple[list[Qos], str]:
    """The QoS each current publisher of a topic offers, and their type hash ('' if none)."""
    infos = node.get_publishers_info_by_topic(topic)
    hashes = {str(getattr(i, "topic_type_hash", "")) for i in infos}
    hashes.discard("")
    return [qos_from_rclpy(i.qos_profile) for i in infos], (
        hashes.pop() if len(hashes) == 1 else ""
    )


def playback_qos(topic: BagTopic, depth: int = 100) -> QoSProfile:
    """What to offer when replaying a recorded topic (from its recorded offers).

    Reliability and durability are those every recorded publisher offered
    (mixed or unknown offers give reliable / volatile, as ``ros2 bag play``).
    History is keep-last: the recorded depth if known, else 1 for a latched
    topic (the latest value) and `depth` for the others.
    """
    offers = list(topic.qos)
    reliability = ReliabilityPolicy.RELIABLE
    durability = DurabilityPolicy.VOLATILE
    if offers and all(q.reliability == QosReliability.BEST_EFFORT for q in offers):
        reliability = ReliabilityPolicy.BEST_EFFORT
    latched = bool(offers) and all(q.durability == QosDurability.TRANSIENT_LOCAL for q in offers)
    if latched:
        durability = DurabilityPolicy.TRANSIENT_LOCAL
    known = [q.depth for q in offers if q.history == QosHistory.KEEP_LAST and q.depth > 0]
    keep = max(known) if known else (1 if latched else depth)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=keep,
        reliability=reliability,
        durability=durability,
    )


# ------------------------------------------------------------------------------ definitions

_PRIMITIVES = {
    "boolean": "bool",
    "octet": "byte",
    "char": "char",
    "float": "float32",
    "double": "float64",
    "long double": "float128",
    "int8": "int8",
    "uint8": "uint8",
    "int16": "int16",
    "uint16": "uint16",
    "int32": "int32",
    "uint32": "uint32",
    "int64": "int64",
    "uint64": "uint64",
    "string": "string",
    "wstring": "wstring",
}
_SEQUENCE = re.compile(r"^sequence<(.+?)(?:,\s*(\d+))?>$")
_ARRAY = re.compile(r"^(.+)\[(\d+)\]$")
_BOUNDED = re.compile(r"^(w?string)<(\d+)>$")


def _field_type(text: str, deps: list[str]) -> str:
    text = text.strip()
    if m := _SEQUENCE.match(text):
        inner = _field_type(m.group(1), deps)
        return f"{inner}[<={m.group(2)}]" if m.group(2) else f"{inner}[]"
    if m := _ARRAY.match(text):
        return f"{_field_type(m.group(1), deps)}[{m.group(2)}]"
    if m := _BOUNDED.match(text):
        return f"{m.group(1)}<={m.group(2)}"
    if text in _PRIMITIVES:
        return _PRIMITIVES[text]
    if "/" in text:
        deps.append(text)
        return text
    raise ValueError(f"unsupported field type {text!r}")


def definition_from_class(cls: type) -> str:
    """``ros2msg`` definition (with dependencies) of a rosidl Python message class.

    Fields only: constants are not part of the class's field list (they do not
    change the wire format).
    """

    def body(klass: type, deps: list[str]) -> str:
        fields = klass.get_fields_and_field_types()
        return "".join(f"{_field_type(t, deps)} {n}\n" for n, t in fields.items())

    pending: list[str] = []
    text = body(cls, pending)
    done: set[str] = set()
    while pending:
        dep = pending.pop(0)
        if dep in done:
            continue
        done.add(dep)
        text += f"{'=' * 80}\nMSG: {dep}\n{body(message_class(dep), pending)}"
    return text


def qos_depth(profiles: Sequence[Qos], default: int) -> int:
    """Largest recorded keep-last depth, else `default`."""
    known = [q.depth for q in profiles if q.history == QosHistory.KEEP_LAST and q.depth > 0]
    return max(known) if known else default
