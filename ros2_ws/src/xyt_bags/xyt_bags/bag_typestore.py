"""The message types of xyt's bags: ROS 2 Jazzy's and xyt_interfaces' (no ROS import).

- `session_typestore()`: the ROS 2 Jazzy types plus the project's own messages,
  services and actions, registered from the ``.msg`` / ``.srv`` / ``.action``
  files of ``xyt_interfaces`` (installed share directory or source tree).
- `default_message` builds a message (a `rosbags` dataclass of the typestore:
  ``msg.header.stamp.sec`` ...) with every field at its zero value;
  `message_definition` gives a type's ``ros2msg`` text (an MCAP schema),
  `types_from_definition` parses one back; `trim_cdr` checks CDR bytes against a type.
"""

from __future__ import annotations

import functools
import os
import re
from pathlib import Path, PurePosixPath
from typing import Any

import numpy as np
from rosbags.interfaces import Nodetype
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from .bag_format import INTERFACE_PACKAGE, BagDecodeError, UnknownMessageTypeError

__all__ = [
    "ARRAY_DTYPES",
    "default_message",
    "find_interface_dir",
    "interface_types",
    "message_definition",
    "normalize_msgtype",
    "ns_to_stamp",
    "session_typestore",
    "stamp_to_ns",
    "trim_cdr",
    "types_from_definition",
]


def normalize_msgtype(name: str) -> str:
    """``pkg/Type`` or ``pkg/msg/Type`` -> ``pkg/msg/Type`` (srv and action names kept)."""
    parts = name.strip().split("/")
    if len(parts) == 2 and all(parts):
        return f"{parts[0]}/msg/{parts[1]}"
    if len(parts) == 3 and all(parts):
        return name.strip()
    raise ValueError(f"not a ROS 2 type name: {name!r} (expected pkg/msg/Type)")


def find_interface_dir(package: str = INTERFACE_PACKAGE) -> Path:
    """Folder holding ``msg/``, ``srv/``, ``action/`` of an interface package.

    Looked for in order: ``$XYT_INTERFACES_DIR``; ``share/<package>`` of every
    prefix in ``$AMENT_PREFIX_PATH`` (an installed workspace); the source tree
    beside this package (``ros2_ws/src/<package>``).
    """
    candidates: list[Path] = []
    if env := os.environ.get("XYT_INTERFACES_DIR"):
        candidates.append(Path(env))
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        if prefix:
            candidates.append(Path(prefix) / "share" / package)
    here = Path(__file__).resolve()
    for parent in here.parents:
        candidates.append(parent / package)
        candidates.append(parent / "src" / package)
        candidates.append(parent / "ros2_ws" / "src" / package)
    for cand in candidates:
        if (cand / "msg").is_dir() and any((cand / "msg").glob("*.msg")):
            return cand
    raise FileNotFoundError(
        f"interface definitions of {package!r} not found: set XYT_INTERFACES_DIR, source the "
        f"workspace (AMENT_PREFIX_PATH) or run from the source tree; looked in "
        f"{[str(c) for c in candidates[:6]]} ..."
    )


_SEPARATOR = re.compile(r"^---\s*$", re.MULTILINE)


def _split_sections(text: str, count: int, source: Path) -> list[str]:
    sections = _SEPARATOR.split(text)
    if len(sections) != count:
        raise ValueError(f"{source}: expected {count} sections separated by '---'")
    return sections


def _fix_srv_names(typs: dict[str, Any]) -> dict[str, Any]:
    """rosbags' msg parser files ``pkg/srv/T`` under ``pkg/srv/msg/T``: undo that."""

    def fix(name: str) -> str:
        return name.replace("/srv/msg/", "/srv/")

    def fix_desc(desc: Any) -> Any:
        kind, args = desc
        if kind == Nodetype.NAME:
            return (kind, fix(args))
        if kind in (Nodetype.ARRAY, Nodetype.SEQUENCE):
            sub, num = args
            return (kind, (fix_desc(sub), num))
        return desc

    return {
        fix(name): (consts, [(fname, fix_desc(desc)) for fname, desc in fields])
        for name, (consts, fields) in typs.items()
    }


def interface_types(directory: Path, package: str = INTERFACE_PACKAGE) -> dict[str, Any]:
    """Parse trees of every message, service and action of an interface package.

    Services give ``_Request``, ``_Response`` and ``_Event``; actions give
    ``_Goal``, ``_Result``, ``_Feedback``, ``_FeedbackMessage`` and the
    ``_SendGoal`` / ``_GetResult`` requests and responses, as rosidl generates them.
    """
    typs: dict[str, Any] = {}
    for path in sorted((directory / "msg").glob("*.msg")):
        typs.update(get_types_from_msg(path.read_text(), f"{package}/msg/{path.stem}"))
    for path in sorted((directory / "srv").glob("*.srv")):
        req, res = _split_sections(path.read_text(), 2, path)
        base = f"{package}/srv/{path.stem}"
        parts = {
            f"{base}_Request": req,
            f"{base}_Response": res,
            f"{base}_Event": (
                f"service_msgs/ServiceEventInfo info\n"
                f"{base}_Request[<=1] request\n{base}_Response[<=1] response\n"
            ),
        }
        for name, text in parts.items():
            typs.update(_fix_srv_names(get_types_from_msg(text, name)))
    for path in sorted((directory / "action").glob("*.action")):
        goal, result, feedback = _split_sections(path.read_text(), 3, path)
        base = f"{package}/action/{path.stem}"
        uuid = "unique_identifier_msgs/UUID goal_id\n"
        parts = {
            f"{base}_Goal": goal,
            f"{base}_Result": result,
            f"{base}_Feedback": feedback,
            f"{base}_FeedbackMessage": f"{uuid}{base}_Feedback feedback\n",
            f"{base}_SendGoal_Request": f"{uuid}{base}_Goal goal\n",
            f"{base}_SendGoal_Response": "bool accepted\nbuiltin_interfaces/Time stamp\n",
            f"{base}_GetResult_Request": uuid,
            f"{base}_GetResult_Response": f"int8 status\n{base}_Result result\n",
        }
        for name, text in parts.items():
            typs.update(get_types_from_msg(text, name))
    if not typs:
        raise FileNotFoundError(f"no .msg/.srv/.action files under {directory}")
    return typs


@functools.lru_cache(maxsize=4)
def _cached_typestore(directory: str) -> Typestore:
    store = get_typestore(Stores.ROS2_JAZZY)
    store.register(interface_types(Path(directory)))
    return store


def session_typestore(interface_dir: Path | str | None = None) -> Typestore:
    """The ROS 2 Jazzy typestore with the ``xyt_interfaces`` types registered (cached)."""
    directory = Path(interface_dir) if interface_dir else find_interface_dir()
    return _cached_typestore(str(directory.resolve()))


def _field_zero(store: Typestore, desc: Any) -> Any:
    kind, args = desc
    if kind == Nodetype.BASE:
        base = args[0]
        if base == "string" or base == "wstring":
            return ""
        if base == "bool":
            return False
        return 0.0 if base.startswith("float") else 0
    if kind == Nodetype.NAME:
        return default_message(args, store)
    sub, num = args
    sub_kind, sub_args = sub
    if kind == Nodetype.SEQUENCE:
        num = 0
    if sub_kind == Nodetype.BASE and sub_args[0] not in ("string", "wstring"):
        return np.zeros(num, dtype=ARRAY_DTYPES[sub_args[0]])
    return [_field_zero(store, sub) for _ in range(num)]


#: numpy dtype of an array of each ROS base type (rosbags holds such arrays as numpy)
ARRAY_DTYPES: dict[str, type] = {
    "bool": np.bool_,
    "byte": np.uint8,
    "char": np.uint8,
    "int8": np.int8,
    "uint8": np.uint8,
    "int16": np.int16,
    "uint16": np.uint16,
    "int32": np.int32,
    "uint32": np.uint32,
    "int64": np.int64,
    "uint64": np.uint64,
    "float32": np.float32,
    "float64": np.float64,
}


def default_message(msgtype: str, typestore: Typestore | None = None, **fields: Any) -> Any:
    """A message of `msgtype` with every field at its zero value, overridden by `fields`
    (a sequence of numbers for an array of numbers becomes the numpy array rosbags needs)."""
    store = typestore or session_typestore()
    name = normalize_msgtype(msgtype)
    if name not in store.fielddefs:
        raise UnknownMessageTypeError(name, "<none>")
    _, defs = store.fielddefs[name]
    values = {fname: _field_zero(store, desc) for fname, desc in defs}
    unknown = set(fields) - set(values)
    if unknown:
        raise TypeError(f"{name} has no field(s) {sorted(unknown)}; fields: {sorted(values)}")
    for fname in fields:  # a list of numbers for an array of numbers: its numpy form
        if isinstance(values[fname], np.ndarray):
            fields[fname] = np.asarray(fields[fname], dtype=values[fname].dtype)
    values.update(fields)
    return store.types[name](**values)


def _ref_name(name: str) -> str:
    path = PurePosixPath(name)
    return f"{path.parent.parent}/{path.name}" if path.parent.name == "msg" else name


def message_definition(typestore: Typestore, msgtype: str) -> str:
    """The ``ros2msg`` definition text of a type with its dependencies (MCAP schema form).

    Same layout as rosbag2's: the type's fields, then for each dependency a line
    of 80 ``=``, ``MSG: pkg/Type`` and its fields. Unlike ``generate_msgdef`` of
    rosbags it also handles service and action types.
    """

    def field_type(desc: Any, deps: list[str]) -> str:
        kind, args = desc
        if kind == Nodetype.BASE:
            base, bound = args
            return f"{base}<={bound}" if base == "string" and bound else base
        if kind == Nodetype.NAME:
            deps.append(args)
            return _ref_name(args)
        sub, num = args
        inner = field_type(sub, deps)
        count = "" if num == 0 else str(num) if kind == Nodetype.ARRAY else f"<={num}"
        return f"{inner}[{count}]"

    def body(name: str, deps: list[str]) -> str:
        consts, fields = typestore.fielddefs[name]
        lines = [f"{typ} {cname}={value}" for cname, typ, value in consts]
        for fname, desc in fields:
            if fname == "structure_needs_at_least_one_member":
                continue
            lines.append(f"{field_type(desc, deps)} {fname}")
        return "\n".join(lines) + "\n"

    name = normalize_msgtype(msgtype)
    if name not in typestore.fielddefs:
        raise UnknownMessageTypeError(name, "<none>")
    pending: list[str] = []
    text = body(name, pending)
    done: set[str] = {name}
    while pending:
        dep = pending.pop(0)
        if dep in done:
            continue
        done.add(dep)
        text += f"{'=' * 80}\nMSG: {_ref_name(dep)}\n{body(dep, pending)}"
    return text


def types_from_definition(text: str, msgtype: str) -> dict[str, Any]:
    """Parse trees from an embedded ``ros2msg`` definition (schema of an MCAP channel)."""
    return _fix_srv_names(get_types_from_msg(text, msgtype))


def trim_cdr(
    typestore: Typestore, data: bytes | memoryview, msgtype: str
) -> tuple[bytes | memoryview, int]:
    """Check CDR bytes against a type; drop bytes after the message's end.

    Returns the bytes (cut after the last field when more than the 3 bytes of
    alignment padding follow it, which strict readers refuse) and how many were
    cut. `BagDecodeError` if the bytes are not a message of that type.
    """
    name = normalize_msgtype(msgtype)
    if len(data) < 4 or bytes(data[:2]) not in (b"\x00\x00", b"\x00\x01"):
        raise BagDecodeError(f"{name}: not CDR (encapsulation header {bytes(data[:4])!r})")
    msgdef = typestore.get_msgdef(name)
    func = msgdef.deserialize_cdr_le if data[1] else msgdef.deserialize_cdr_be
    try:
        _, pos = func(memoryview(data)[4:], 0, msgdef.cls, typestore)
    except Exception as exc:  # struct.error, IndexError, UnicodeDecodeError, ValueError
        raise BagDecodeError(f"{name}: bytes are not a valid message ({exc})") from None
    end = 4 + pos
    if end > len(data):
        raise BagDecodeError(f"{name}: message ends after its {len(data)} bytes")
    if len(data) - end <= 3:
        return data, 0
    return data[:end], len(data) - end


def stamp_to_ns(stamp: Any) -> int:
    """builtin_interfaces/Time -> integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(ns: int, typestore: Typestore | None = None) -> Any:
    """Integer nanoseconds -> builtin_interfaces/Time of the typestore."""
    store = typestore or session_typestore()
    sec, nanosec = divmod(int(ns), 1_000_000_000)
    return store.types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec)
