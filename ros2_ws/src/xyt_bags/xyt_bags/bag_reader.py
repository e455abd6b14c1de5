"""`BagReader`: reads a rosbag2 bag, intact or damaged (no ROS import).

It opens a bag folder, a ``.mcap`` or a ``.db3`` file, lists its topics, iterates its
messages in time order and decodes them; every failure is a `bag_format.BagError`
subclass whose message names the file, topic or type. With ``recover=True`` a
truncated or unindexed MCAP bag (a killed recording: no footer, no metadata.yaml, a
cut last chunk) is read record by record (`xyt_bags.bag_recovery`) and
`BagReader.recovery` says what was lost.
"""

from __future__ import annotations

import functools
import heapq
import math
import os
import stat
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from types import TracebackType
from typing import Any, NamedTuple

from rosbags.interfaces import Qos, QosDurability
from rosbags.rosbag2 import Reader, ReaderError
from rosbags.serde import SerdeError
from rosbags.typesys import TypesysError
from rosbags.typesys.store import Typestore
from xyt_core.records.data_roots import FileRefused, read_regular_fd
from xyt_core.records.safe_files import open_beneath
from xyt_core.records.text import bounded
from xyt_core.records.yaml_files import YamlFileError, load_yaml

from .bag_format import (
    METADATA_VERSION,
    STORAGE_PLUGINS,
    STORAGE_SUFFIX,
    STORAGES,
    BagDecodeError,
    BagError,
    BagMetadataError,
    BagNotFoundError,
    BagStorageError,
    UnknownMessageTypeError,
    UnsupportedStorageError,
)
from .bag_recovery import XYT_CUSTOM_DATA_RECORD, BagRecovery, McapScan, McapScanError, scan_mcap
from .bag_typestore import normalize_msgtype, session_typestore, types_from_definition

__all__ = ["BagMessage", "BagReader", "BagTopic"]


@dataclass(frozen=True)
class BagTopic:
    """A topic of a bag: its type, message count and the QoS its publishers offered."""

    name: str
    msgtype: str
    message_count: int
    serialization_format: str
    qos: tuple[Qos, ...]
    type_hash: str
    definition: str = field(repr=False, default="")

    @property
    def latched(self) -> bool:
        """True when every recorded publisher offered TRANSIENT_LOCAL durability."""
        return bool(self.qos) and all(
            q.durability == QosDurability.TRANSIENT_LOCAL for q in self.qos
        )


class BagMessage(NamedTuple):
    """One message: topic, type, receive time [ns], CDR bytes, decoded message (or None)."""

    topic: str
    msgtype: str
    timestamp_ns: int
    data: bytes | memoryview
    message: Any


_MAX_METADATA_BYTES = 16 << 20  # a metadata.yaml is KB; anything this large is not one
#: the longest cause a bag error quotes (`xyt_core.records.text.bounded`)
BAG_TEXT_LIMIT = 200


def _split_index(path: Path) -> tuple[int, str]:
    """Sort key of rosbag2's split files ``name_0.mcap``, ``name_1.mcap``, ..."""
    head, _, tail = path.stem.rpartition("_")
    return (int(tail), head) if tail.isdigit() else (-1, path.stem)


@functools.lru_cache(maxsize=64)
def _mcap_qos(metadata: bytes) -> tuple[Qos, ...]:
    """Offered QoS profiles of an MCAP channel's metadata (YAML text, parsed once)."""
    from rosbags.rosbag2.storage_mcap import get_qos

    return tuple(get_qos(metadata))


def _storage_error(files: Sequence[Path], exc: BaseException, storage: str = "") -> BagStorageError:
    where = str(files[0]) if len(files) == 1 else f"one of {[str(f) for f in files]}"
    hint = "; BagReader(..., recover=True) reads the messages before the damage"
    return BagStorageError(
        f"{where}: storage file is truncated or corrupt ({bounded(exc, BAG_TEXT_LIMIT)})"
        + (hint if storage == "mcap" else "")
    )


def _open_in_bag(folder: Path, name: str) -> int:
    """A descriptor of the file `name` directly in the bag folder, never through a link.

    Hidden names alike (`.x.mcap`). Raises BagStorageError for a link, a folder or any
    other non-regular entry, and FileNotFoundError when there is none.
    """
    top = Path(os.path.realpath(folder))
    where = bounded(str(folder / name), BAG_TEXT_LIMIT)
    try:
        fd = open_beneath(top, top / name, os.O_RDONLY)
    except FileNotFoundError:
        raise
    except OSError as exc:
        raise BagStorageError(
            f"{where}: cannot be opened in the bag folder ({exc.strerror}; a bag's files are "
            f"regular files, never symbolic links): refused"
        ) from None
    st = os.fstat(fd)
    if not stat.S_ISREG(st.st_mode):
        os.close(fd)
        raise BagStorageError(f"{where}: not a regular file: refused")
    return fd


def _bag_file(folder: Path, name: str) -> Path | None:
    """folder/name if it is a regular file there (not a link: BagStorageError), else None."""
    try:
        os.close(_open_in_bag(folder, name))
    except FileNotFoundError:
        return None
    return folder / name


class BagReader:
    """Reads a rosbag2 bag: a folder with metadata.yaml, or one ``.mcap`` / ``.db3`` file.

    Bags written by ``ros2 bag record`` (MCAP or sqlite3, metadata version <= 9)
    and by `BagWriter` are read alike. Messages are decoded with the session
    typestore; a type the typestore lacks (or defines differently, by type hash)
    is decoded with the definition the bag carries, when it carries one.

    recover: read a damaged MCAP bag as far as it is readable instead of
    refusing it: a folder without metadata.yaml (a killed recording), a
    storage file without summary or footer, truncated anywhere, or whose index
    cannot be read is scanned record by record; every complete message before
    the damage is read, and `recovery` (a `BagRecovery`, None for an intact
    bag) says how many messages and bytes were recovered and lost. An empty
    file, or one that is not MCAP, is still refused (`BagStorageError`).
    """

    def __init__(
        self, path: Path | str, *, typestore: Typestore | None = None, recover: bool = False
    ) -> None:
        self.path = Path(path)
        self.typestore = typestore or session_typestore()
        self.recover = bool(recover)
        self.recovery: BagRecovery | None = None
        self.metadata: dict[str, Any] = {}
        self.storage_files: list[Path] = []
        self._scan_only = False  # no usable metadata.yaml: go straight to the scan
        self._scans: list[McapScan] = []
        self._scan_topics: dict[str, list[int]] = {}  # topic -> (scan index << 16 | channel)
        self.storage = self._check_layout()
        self._reader: Reader | None = None
        self._decoders: dict[str, tuple[Typestore, str] | UnknownMessageTypeError] = {}
        self.topics: dict[str, BagTopic] = {}

    # -- layout checks (before rosbags sees the bag, so errors name the problem) --------

    def _check_layout(self) -> str:
        path = self.path
        if not path.exists():
            raise BagNotFoundError(f"bag {path} does not exist")
        if path.is_file():
            storage = STORAGE_SUFFIX.get(path.suffix)
            if storage is None:
                raise UnsupportedStorageError(
                    f"{path}: unsupported storage file {path.suffix!r}; expected a bag folder, "
                    f"a .mcap or a .db3 file"
                )
            if path.stat().st_size == 0:
                raise BagStorageError(f"{path}: storage file is empty (truncated)")
            self.storage_files = [path]
            return storage
        meta_path = path / "metadata.yaml"
        if os.path.lexists(meta_path):
            _bag_file(path, meta_path.name)  # a link or a folder is refused
        if not meta_path.is_file():
            found = sorted(p.name for p in path.iterdir() if p.suffix in STORAGE_SUFFIX)
            if self.recover and self._scan_folder():
                return "mcap"
            hint = (
                f"; the folder holds {found}: open that file directly, read it with "
                f"recover=True (a killed recording), or run `ros2 bag reindex {path}` to "
                f"rebuild metadata.yaml"
                if found
                else "; the folder holds no .mcap or .db3 file either"
            )
            raise BagMetadataError(f"{path}: metadata.yaml is missing, not a rosbag2 bag{hint}")
        try:
            fd = _open_in_bag(path, meta_path.name)
            try:
                text = read_regular_fd(fd, _MAX_METADATA_BYTES).decode("utf-8")
            except FileRefused:
                raise BagMetadataError(
                    f"{meta_path}: larger than {_MAX_METADATA_BYTES} bytes, not a metadata.yaml"
                ) from None
            finally:
                os.close(fd)
            doc = load_yaml(text, meta_path)
        except (OSError, UnicodeDecodeError, YamlFileError, ValueError) as exc:
            if self.recover and self._scan_folder():
                return "mcap"
            if isinstance(exc, BagMetadataError):
                raise
            # the file and the problem, never the file's text (it may be any file)
            why = (
                str(exc)
                if isinstance(exc, YamlFileError)
                else f"{meta_path}: not UTF-8 text"
                if isinstance(exc, UnicodeDecodeError)
                else f"{meta_path}: {getattr(exc, 'strerror', None) or type(exc).__name__}"
            )
            raise BagMetadataError(bounded(f"cannot be read as YAML: {why}", 300)) from None
        if not isinstance(doc, dict) or not isinstance(
            doc.get("rosbag2_bagfile_information"), dict
        ):
            raise BagMetadataError(f"{meta_path}: no 'rosbag2_bagfile_information' mapping")
        info = doc["rosbag2_bagfile_information"]
        self.metadata = info
        for key in ("version", "storage_identifier", "relative_file_paths"):
            if key not in info:
                raise BagMetadataError(f"{meta_path}: key {key!r} is missing")
        version = info["version"]
        if not isinstance(version, int) or version > METADATA_VERSION:
            raise BagMetadataError(
                f"{meta_path}: metadata version {version!r} not supported (<= {METADATA_VERSION})"
            )
        storage = info["storage_identifier"]
        if (
            storage == "mcap"
            and self.recover
            and not all(
                _bag_file(path, PurePosixPath(str(rel)).name) is not None
                for rel in info["relative_file_paths"]
                if isinstance(info["relative_file_paths"], list)
            )
        ):
            if self._scan_folder():
                return "mcap"
        if storage not in STORAGE_PLUGINS:
            raise UnsupportedStorageError(
                f"{meta_path}: storage_identifier {storage!r} is not supported; "
                f"readable: {STORAGES}"
            )
        files = info["relative_file_paths"]
        if not isinstance(files, list) or not files:
            raise BagMetadataError(f"{meta_path}: relative_file_paths lists no storage file")
        for rel in files:
            fpath = path / PurePosixPath(str(rel)).name
            if _bag_file(path, fpath.name) is None:
                raise BagStorageError(
                    f"{path}: storage file {fpath.name} listed in metadata.yaml is missing"
                )
            if fpath.stat().st_size == 0:
                raise BagStorageError(f"{fpath}: storage file is empty (truncated)")
            self.storage_files.append(fpath)
        return storage

    def _scan_folder(self) -> bool:
        """Recover mode, folder without usable metadata.yaml: scan its .mcap files."""
        files = sorted(
            (
                p
                for p in self.path.iterdir()  # hidden names too; a link is refused
                if p.suffix == ".mcap" and _bag_file(self.path, p.name) is not None
            ),
            key=_split_index,
        )
        if not files:
            return False
        self.storage_files = files
        self._scan_only = True
        return True

    # -- lifecycle ---------------------------------------------------------------------

    def open(self) -> BagReader:
        """Open the storage and read the topic list."""
        if self._reader is not None or self._scans:
            return self
        if self._scan_only:
            return self._open_scan("no usable metadata.yaml")
        try:
            reader = Reader(self.path)
            reader.open()
        except ReaderError as exc:
            text = str(exc)
            if self.recover and self.storage == "mcap":
                return self._open_scan(text)
            if "metadata" in text.lower() and "storage" not in text.lower():
                raise BagMetadataError(f"{self.path}: {text}") from None
            if "not supported" in text or "Unrecognized" in text:
                raise UnsupportedStorageError(f"{self.path}: {text}") from None
            raise _storage_error(self.storage_files, exc, self.storage) from None
        except Exception as exc:  # noqa: BLE001 - rosbags fails on damage with any type
            if self.recover and self.storage == "mcap":
                return self._open_scan(str(exc))
            raise _storage_error(self.storage_files, exc, self.storage) from None
        self._reader = reader
        topics: dict[str, BagTopic] = {}
        for conn in reader.connections:
            ext = conn.ext
            prev = topics.get(conn.topic)
            qos = tuple(getattr(ext, "offered_qos_profiles", ()) or ())
            if prev is not None:
                if prev.msgtype != conn.msgtype:
                    raise BagError(
                        f"{self.path}: topic {conn.topic!r} has two types, "
                        f"{prev.msgtype!r} and {conn.msgtype!r}"
                    )
                topics[conn.topic] = BagTopic(
                    prev.name,
                    prev.msgtype,
                    prev.message_count + conn.msgcount,
                    prev.serialization_format,
                    prev.qos + qos,
                    prev.type_hash,
                    prev.definition,
                )
                continue
            topics[conn.topic] = BagTopic(
                conn.topic,
                conn.msgtype,
                conn.msgcount,
                getattr(ext, "serialization_format", "cdr"),
                qos,
                conn.digest or "",
                conn.msgdef.data or "",
            )
        self.topics = dict(sorted(topics.items()))
        return self

    def _open_scan(self, why: str) -> BagReader:
        """Recover mode: read the storage file(s) record by record (`scan_mcap`)."""
        scans: list[McapScan] = []
        reasons: list[str] = []
        try:
            for file in self.storage_files:
                try:
                    scan = scan_mcap(file)
                except McapScanError as exc:
                    raise BagStorageError(
                        f"{file}: storage file is truncated or corrupt, nothing to recover ({exc})"
                    ) from None
                except OSError as exc:
                    raise BagStorageError(f"{file}: cannot be read ({exc.strerror})") from None
                scans.append(scan)
                reasons.append(f"{file.name}: {scan.reason or bounded(why, BAG_TEXT_LIMIT)}")
        except BaseException:
            for scan in scans:
                scan.close()
            raise
        self._scans = scans
        topics: dict[str, BagTopic] = {}
        self._scan_topics = {}
        for k, scan in enumerate(scans):
            counts: dict[int, int] = {}
            for entry in scan.entries:
                counts[entry[2]] = counts.get(entry[2], 0) + 1
            for cid, chan in scan.channels.items():
                try:
                    qos = tuple(_mcap_qos(chan.metadata))
                except Exception:  # noqa: BLE001 - a damaged QoS text costs the QoS only
                    qos = ()
                prev = topics.get(chan.topic)
                if prev is not None and prev.msgtype != chan.msgtype:
                    self.close()
                    raise BagError(
                        f"{self.path}: topic {chan.topic!r} has two types, "
                        f"{prev.msgtype!r} and {chan.msgtype!r}"
                    )
                definition = chan.definition if chan.schema_encoding == "ros2msg" else ""
                topics[chan.topic] = BagTopic(
                    chan.topic,
                    chan.msgtype,
                    (prev.message_count if prev else 0) + counts.get(cid, 0),
                    chan.message_encoding or "cdr",
                    (prev.qos if prev else ()) + qos,
                    "",
                    prev.definition if prev and prev.definition else definition,
                )
                self._scan_topics.setdefault(chan.topic, []).append(k << 16 | cid)
            if not self.metadata:
                self._custom_from_scan(scan)
        self.topics = dict(sorted(topics.items()))
        stamps = [e[0] for scan in scans for e in scan.entries]
        self.recovery = BagRecovery(
            files=tuple(str(f) for f in self.storage_files),
            messages=len(stamps),
            messages_skipped=sum(scan.messages_skipped for scan in scans),
            bytes_total=sum(scan.size for scan in scans),
            bytes_discarded=sum(scan.bytes_discarded for scan in scans),
            first_ns=min(stamps) if stamps else None,
            last_ns=max(stamps) if stamps else None,
            indexed=all(scan.indexed for scan in scans),
            reasons=tuple(reasons),
        )
        return self

    def _custom_from_scan(self, scan: McapScan) -> None:
        """custom_data of a bag without metadata.yaml: from the file's metadata records."""
        custom: dict[str, str] = {}
        serialized = scan.metadata.get("rosbag2", {}).get("serialized_metadata")
        if serialized:
            try:
                doc = load_yaml(serialized, f"{self.path} (serialized metadata)")
                info = doc.get("rosbag2_bagfile_information", doc) if isinstance(doc, dict) else {}
                custom.update({str(k): str(v) for k, v in (info.get("custom_data") or {}).items()})
            except (YamlFileError, AttributeError, ValueError):
                pass
        custom.update(scan.metadata.get(XYT_CUSTOM_DATA_RECORD, {}))
        if custom:
            self.metadata = {"custom_data": custom}

    def close(self) -> None:
        """Close the storage."""
        if self._reader is not None:
            reader, self._reader = self._reader, None
            reader.close()
        scans, self._scans = self._scans, []
        for scan in scans:
            scan.close()

    def __enter__(self) -> BagReader:
        return self.open()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # -- properties --------------------------------------------------------------------

    def _open_reader(self) -> Reader:
        if self._reader is None:
            raise BagError(f"{self.path}: reader is not open (use `with BagReader(...)`)")
        return self._reader

    def _recovered(self) -> BagRecovery | None:
        """The recovery report when the bag is read by scanning, None when by its index."""
        if self._scans:
            return self.recovery
        self._open_reader()
        return None

    @property
    def start_ns(self) -> int:
        """Receive time of the first message [ns]."""
        if (rec := self._recovered()) is not None:
            return rec.first_ns if rec.first_ns is not None else 0
        return self._open_reader().start_time

    @property
    def end_ns(self) -> int:
        """Receive time of the last message [ns]."""
        if (rec := self._recovered()) is not None:
            return rec.last_ns if rec.last_ns is not None else 0
        reader = self._open_reader()
        return max(reader.start_time, reader.end_time - 1)

    @property
    def duration_ns(self) -> int:
        """Time between the first and last message [ns]."""
        return max(0, self.end_ns - self.start_ns) if self.message_count else 0

    @property
    def message_count(self) -> int:
        """Messages in the bag."""
        if (rec := self._recovered()) is not None:
            return rec.messages
        return self._open_reader().message_count

    @property
    def ros_distro(self) -> str:
        """The distribution that wrote the bag (``jazzy``; ``rosbags`` for this module)."""
        if self._recovered() is not None:
            return str(self.metadata.get("ros_distro") or "")
        return self._open_reader().ros_distro or ""

    @property
    def custom_data(self) -> dict[str, str]:
        """``custom_data`` of metadata.yaml (empty for a bare storage file)."""
        custom = self.metadata.get("custom_data") if self.metadata else None
        return {str(k): str(v) for k, v in (custom or {}).items()}

    # -- decoding ----------------------------------------------------------------------

    def _decoder(self, topic: str) -> tuple[Typestore, str]:
        """The typestore and type name that decode a topic (bag's definition if needed)."""
        cached = self._decoders.get(topic)
        if isinstance(cached, UnknownMessageTypeError):
            raise cached
        if cached is not None:
            return cached
        info = self.topics[topic]
        try:
            name = normalize_msgtype(info.msgtype)
        except ValueError as exc:
            err = UnknownMessageTypeError(info.msgtype, topic, str(exc))
            self._decoders[topic] = err
            raise err from None
        known = name in self.typestore.fielddefs
        result: tuple[Typestore, str] | None = None
        if known:
            ours = ""
            if info.type_hash:
                try:
                    ours = self.typestore.hash_rihs01(name)
                except (TypesysError, KeyError, AssertionError):
                    ours = info.type_hash
            if not info.type_hash or ours == info.type_hash or not info.definition:
                result = (self.typestore, name)
        if result is None and info.definition:
            try:
                store = Typestore()
                store.register(types_from_definition(info.definition, name))
                store.get_msgdef(name)
                result = (store, name)
            except Exception as exc:  # a malformed embedded definition
                if known:
                    result = (self.typestore, name)
                else:
                    err = UnknownMessageTypeError(
                        name, topic, f"its definition in the bag does not parse: {exc}"
                    )
                    self._decoders[topic] = err
                    raise err from None
        if result is None:
            err = UnknownMessageTypeError(name, topic, "and the bag carries no definition")
            self._decoders[topic] = err
            raise err
        self._decoders[topic] = result
        return result

    def decode(self, topic: str, data: bytes | memoryview) -> Any:
        """Decode one message of `topic` from CDR; `BagDecodeError` names topic and type."""
        store, name = self._decoder(topic)
        try:
            return store.deserialize_cdr(data, name)
        except (SerdeError, AssertionError, IndexError) as exc:
            raise BagDecodeError(
                f"{self.path}: a {name} message on {topic!r} is not valid CDR ({exc})"
            ) from None
        except Exception as exc:  # noqa: BLE001 - struct.error, ValueError, ... of damaged bytes
            raise BagDecodeError(
                f"{self.path}: a {name} message on {topic!r} is not valid CDR "
                f"({type(exc).__name__}: {bounded(exc, BAG_TEXT_LIMIT)})"
            ) from None

    def messages(
        self,
        topics: Iterable[str] | None = None,
        *,
        start_ns: int | None = None,
        stop_ns: int | None = None,
        decode: bool = True,
    ) -> Iterator[BagMessage]:
        """Messages in receive-time order, optionally of some topics and a time window.

        With `decode`, the selected topics' types are checked first, so an
        unknown type raises `UnknownMessageTypeError` before any message is read.
        """
        reader = None if self._recovered() is not None else self._open_reader()
        selected = list(self.topics) if topics is None else list(topics)
        missing = [t for t in selected if t not in self.topics]
        if missing:
            raise BagError(
                f"{self.path}: no topic(s) {missing} in the bag; it has {list(self.topics)}"
            )
        if decode:
            for t in selected:
                self._decoder(t)
        if reader is None:
            yield from self._scanned_messages(selected, start_ns, stop_ns, decode)
            return
        conns = [c for c in reader.connections if c.topic in set(selected)]
        if not conns:
            return
        try:
            for conn, stamp, data in reader.messages(conns, start=start_ns, stop=stop_ns):
                msg = self.decode(conn.topic, data) if decode else None
                yield BagMessage(conn.topic, conn.msgtype, stamp, data, msg)
        except BagError:
            raise
        except Exception as exc:  # noqa: BLE001 - damaged storage fails with any type
            raise _storage_error(self.storage_files, exc, self.storage) from None

    def _scanned_messages(
        self, selected: list[str], start_ns: int | None, stop_ns: int | None, decode: bool
    ) -> Iterator[BagMessage]:
        """Recovered messages of the selected topics, in receive-time order."""
        wanted = {key for t in selected for key in self._scan_topics.get(t, ())}
        lo = -1 if start_ns is None else start_ns
        hi = math.inf if stop_ns is None else stop_ns
        merged = heapq.merge(
            *(
                ((e[0], k, e[1], e) for e in scan.entries if (k << 16 | e[2]) in wanted)
                for k, scan in enumerate(self._scans)
            )
        )
        for stamp, k, _, entry in merged:
            if not lo <= stamp < hi:
                continue
            scan = self._scans[k]
            topic = scan.channels[entry[2]].topic
            data = scan.data(entry)
            msg = self.decode(topic, data) if decode else None
            yield BagMessage(topic, self.topics[topic].msgtype, stamp, data, msg)
