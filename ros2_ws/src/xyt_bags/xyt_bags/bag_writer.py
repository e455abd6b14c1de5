"""`BagWriter`: writes a new rosbag2 bag of a session (no ROS import).

It refuses to overwrite a bag. Crash-safe: what was written is put on disk at least
every `flush_period_s` (0.5 s) of wall or message time, as a closed MCAP chunk
(sqlite3: a commit), so a ``kill -9`` loses at most the messages of the last period
(call `flush_if_due` from a timer when messages may stop coming). The bag's layout:
`bag_format`.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

from rosbags.interfaces import Qos
from rosbags.rosbag2 import Writer, WriterError
from rosbags.typesys import TypesysError
from rosbags.typesys.store import Typestore

from .bag_format import (
    METADATA_VERSION,
    SESSION_TOPICS,
    STORAGE_PLUGINS,
    STORAGES,
    BagError,
    BagExistsError,
    UnknownMessageTypeError,
    UnsupportedStorageError,
    offered_qos,
)
from .bag_recovery import XYT_CUSTOM_DATA_RECORD
from .bag_typestore import message_definition, normalize_msgtype, session_typestore

__all__ = ["BagWriter"]


class BagWriter:
    """Writes one new rosbag2 bag (metadata version 9, cdr), MCAP by default.

    Use as a context manager, or `open()` / `close()`. Topics are declared with
    `add_topic` (type, offered QoS), then messages are written as typestore
    objects (`write`) or as CDR bytes (`write_raw`). The folder must not exist:
    bags are never overwritten. If the block raises, what was written is still
    closed into a readable bag.

    Crash safety: a message is on disk (MCAP: in a closed chunk, with its
    schema and channel; sqlite3: committed) at the latest when a later write
    or `flush_if_due` finds `flush_period_s` [s] elapsed since the last flush,
    in wall time or in message receive time; `flush()` forces it. The
    ``custom_data`` is also written into the MCAP file at each flush (a
    metadata record), since metadata.yaml only appears at `close()`. fsync:
    also ``fsync`` at each flush (survives a power cut, not only a kill).
    """

    def __init__(
        self,
        path: Path | str,
        *,
        storage: str = "mcap",
        typestore: Typestore | None = None,
        custom_data: Mapping[str, str] | None = None,
        flush_period_s: float = 0.5,
        fsync: bool = False,
    ) -> None:
        self.path = Path(path)
        if not (isinstance(flush_period_s, int | float) and 0 <= flush_period_s < math.inf):
            raise ValueError(f"flush_period_s must be a finite number >= 0, got {flush_period_s!r}")
        if storage not in STORAGE_PLUGINS:
            raise UnsupportedStorageError(
                f"storage {storage!r} is not supported; choose one of {STORAGES}"
            )
        if self.path.exists() or self.path.is_symlink():
            raise BagExistsError(
                f"{self.path} exists already; a bag is never overwritten (choose a new path)"
            )
        self.storage = storage
        self.typestore = typestore or session_typestore()
        self._writer: Writer | None = None
        self._closed = False
        self._connections: dict[str, Any] = {}
        self._custom = dict(custom_data or {})
        self._custom_dirty = True
        self.flush_period_s = float(flush_period_s)
        self.fsync = bool(fsync)
        self._last_flush = 0.0  # time.monotonic() of the last flush
        self._unflushed = 0  # messages written since
        self._unflushed_since_ns = 0  # receive time of the first of them
        self.message_count = 0
        self.bytes_written = 0
        self.flush_count = 0

    # -- lifecycle ---------------------------------------------------------------------

    def open(self) -> BagWriter:
        """Create the bag folder and its storage file."""
        if self._writer is not None or self._closed:
            raise BagError(f"{self.path}: writer already opened")
        writer = Writer(
            self.path, version=METADATA_VERSION, storage_plugin=STORAGE_PLUGINS[self.storage]
        )
        try:
            writer.open()
        except WriterError as exc:
            raise BagExistsError(f"{self.path}: {exc}") from None
        for key, value in self._custom.items():
            writer.set_custom_data(key, value)
        self._writer = writer
        self.flush()  # the MCAP header and the recording metadata are on disk at once
        return self

    def flush(self) -> None:
        """Put every message written so far on disk (as a ``kill -9`` sees it)."""
        writer = self._require_open()
        storage = writer.storage
        try:
            if self.storage == "mcap":
                bio = storage.bio  # rosbags' McapWriter (0.11): file object, pending chunk
                if self._custom_dirty and self._custom:
                    _write_metadata_record(bio, XYT_CUSTOM_DATA_RECORD, self._custom)
                if storage.chunk.msgs:
                    storage.close_chunk()
                bio.flush()
                if self.fsync:
                    os.fsync(bio.fileno())
            else:
                storage.conn.commit()
        except OSError as exc:
            raise BagError(f"{self.path}: cannot write the bag to disk ({exc})") from exc
        self._custom_dirty = False
        self._last_flush = time.monotonic()
        self._unflushed = 0
        self.flush_count += 1

    def flush_if_due(self, now_ns: int | None = None) -> bool:
        """Flush when `flush_period_s` passed since the last flush; True if it flushed.

        now_ns: the current receive time [ns] (message time); wall time is checked too.
        """
        if self._writer is None or not (self._unflushed or self._custom_dirty):
            return False
        due = time.monotonic() - self._last_flush >= self.flush_period_s
        if not due and now_ns is not None and self._unflushed:
            due = now_ns - self._unflushed_since_ns >= self.flush_period_s * 1e9
        if due:
            self.flush()
        return due

    def close(self) -> None:
        """Write the storage index and metadata.yaml; the bag is complete after this."""
        if self._writer is None:
            return
        writer, self._writer = self._writer, None
        self._closed = True
        try:
            writer.close()
        except Exception:
            writer.abort()
            raise

    def __enter__(self) -> BagWriter:
        return self.open()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # -- content -----------------------------------------------------------------------

    @property
    def topics(self) -> dict[str, str]:
        """Declared topics and their types."""
        return {topic: conn.msgtype for topic, conn in self._connections.items()}

    def set_custom_data(self, key: str, value: str) -> None:
        """A ``custom_data`` entry of metadata.yaml (``ros2 bag record --custom-data``)."""
        if not isinstance(value, str):
            raise TypeError(f"custom_data[{key!r}] must be a string, got {value!r}")
        self._custom[key] = value
        self._custom_dirty = True
        if self._writer is not None:
            self._writer.set_custom_data(key, value)

    def add_topic(
        self,
        topic: str,
        msgtype: str,
        *,
        qos: Sequence[Qos] | Qos | None = None,
        msgdef: str | None = None,
        type_hash: str | None = None,
    ) -> None:
        """Declare a topic with its type and the QoS profiles its publishers offered.

        `qos` defaults to the session topic's profile (`SESSION_TOPICS`), else
        reliable/volatile. A type unknown to the typestore needs `msgdef` and
        `type_hash` (as a recorder gets them from the graph).
        """
        writer = self._require_open()
        if topic in self._connections:
            raise BagError(f"{self.path}: topic {topic!r} declared twice")
        name = normalize_msgtype(msgtype)
        if qos is None:
            qos = [SESSION_TOPICS[topic].qos] if topic in SESSION_TOPICS else [offered_qos()]
        elif isinstance(qos, Qos):
            qos = [qos]
        if name in self.typestore.fielddefs:
            msgdef = msgdef if msgdef is not None else message_definition(self.typestore, name)
            type_hash = type_hash or self._hash(name)
        elif msgdef is None or type_hash is None:
            raise UnknownMessageTypeError(name, topic, "give msgdef and type_hash to write it")
        self._connections[topic] = writer.add_connection(
            topic, name, msgdef=msgdef, rihs01=type_hash, offered_qos_profiles=list(qos)
        )

    def _hash(self, name: str) -> str:
        try:
            return self.typestore.hash_rihs01(name)
        except (TypesysError, KeyError, AssertionError):
            return ""

    def write(self, topic: str, message: Any, timestamp_ns: int) -> None:
        """Serialize a typestore message (little-endian CDR) and write it."""
        conn = self._connection(topic)
        try:
            data = self.typestore.serialize_cdr(message, conn.msgtype)
        except (AttributeError, TypeError, ValueError, KeyError) as exc:
            raise BagError(f"cannot serialize {conn.msgtype} for {topic!r}: {exc}") from exc
        self._write(conn, data, timestamp_ns)

    def write_raw(self, topic: str, data: bytes | memoryview, timestamp_ns: int) -> None:
        """Write CDR bytes (with their 4-byte encapsulation header) as received."""
        self._write(self._connection(topic), data, timestamp_ns)

    def _write(self, conn: Any, data: bytes | memoryview, timestamp_ns: int) -> None:
        writer = self._require_open()
        if timestamp_ns < 0:
            raise ValueError(f"timestamp must be >= 0 ns, got {timestamp_ns}")
        writer.write(conn, int(timestamp_ns), data)
        self.message_count += 1
        self.bytes_written += len(data)
        if not self._unflushed:
            self._unflushed_since_ns = int(timestamp_ns)
        self._unflushed += 1
        self.flush_if_due(int(timestamp_ns))

    def _connection(self, topic: str) -> Any:
        try:
            return self._connections[topic]
        except KeyError:
            raise BagError(
                f"{self.path}: topic {topic!r} was not declared (add_topic first); "
                f"declared: {sorted(self._connections)}"
            ) from None

    def _require_open(self) -> Writer:
        if self._writer is None:
            state = "closed" if self._closed else "not opened"
            raise BagError(f"{self.path}: bag writer is {state}")
        return self._writer


def _write_metadata_record(bio: Any, name: str, values: Mapping[str, str]) -> None:
    """An MCAP metadata record (op 0x0C: name, map<string, string>) at the file's end."""

    def string(text: str) -> bytes:
        raw = text.encode()
        return len(raw).to_bytes(4, "little") + raw

    entries = b"".join(string(str(k)) + string(str(v)) for k, v in values.items())
    body = string(name) + len(entries).to_bytes(4, "little") + entries
    bio.write(b"\x0c" + len(body).to_bytes(8, "little") + body)
