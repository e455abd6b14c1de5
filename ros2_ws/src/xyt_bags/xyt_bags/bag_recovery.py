"""Recovering what a damaged MCAP storage file holds, record by record (no ROS import).

A bag whose recorder was killed has no MCAP summary and footer (and no
rosbag2 ``metadata.yaml``: rosbag2 and rosbags write it at close), its last
chunk may be cut, and a copy may be truncated anywhere. `scan_mcap` reads such a
file from its start record by record, as the MCAP format lets a reader do
without the index, and keeps every complete message before the first damaged
record:

- schema, channel and message records at the top level or inside chunks
  (uncompressed, zstd or lz4); a chunk cut by the end of the file gives the
  complete messages it holds (for compressed chunks, those that decompress);
- a complete chunk whose CRC or inner records are wrong is skipped whole and
  scanning goes on after it (its record length still frames it);
- metadata records are kept, so the recording metadata (``custom_data``) that
  `xyt_bags.bag_writer.BagWriter` writes at each flush survive a kill;
- scanning stops at the first record that is cut or not framed (a length past
  the end of the file); everything from there on is discarded and counted.

`BagRecovery` says what was recovered and how much was lost. Memory: message
bytes of uncompressed chunks are not copied (the file is memory-mapped and
read on demand); those of compressed chunks are held decompressed.
"""

from __future__ import annotations

import mmap
import struct
import sys
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["MCAP_MAGIC", "BagRecovery", "McapChannel", "McapScan", "McapScanError", "scan_mcap"]

MCAP_MAGIC = b"\x89MCAP0\r\n"
XYT_CUSTOM_DATA_RECORD = "xyt_calibration.custom_data"  # metadata record name, see BagWriter

_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 1, 2, 3, 4, 5, 6
_OP_METADATA, _OP_DATA_END = 0x0C, 0x0F
_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_MSG_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_CHUNK_HEAD = struct.Struct("<QQQI")  # start, end, uncompressed size, crc


class McapScanError(ValueError):
    """The file is not an MCAP file at all (bad magic) or holds nothing recoverable."""


@dataclass(frozen=True)
class BagRecovery:
    """What reading a damaged or unindexed bag recovered, and what it lost.

    messages: complete messages recovered; messages_skipped: messages seen but
    dropped (in a corrupt chunk, or on a channel never declared); bytes_total:
    size of the storage file(s); bytes_discarded: bytes not used (from the
    first damaged record to the end, plus skipped chunks); first_ns / last_ns:
    receive time of the first / last recovered message [ns] (None if none);
    indexed: the file ended with a valid footer (only its index was missing or
    not trusted); reasons: why each file needed recovery (short texts).
    """

    files: tuple[str, ...]
    messages: int
    messages_skipped: int
    bytes_total: int
    bytes_discarded: int
    first_ns: int | None
    last_ns: int | None
    indexed: bool
    reasons: tuple[str, ...] = ()

    @property
    def lossless(self) -> bool:
        """Nothing was discarded: every byte of the file(s) belonged to a good record."""
        return self.bytes_discarded == 0 and self.messages_skipped == 0

    def summary(self) -> str:
        """One line for logs and service responses."""
        last = "none" if self.last_ns is None else f"{self.last_ns / 1e9:.3f} s"
        why = "; ".join(self.reasons)
        return (
            f"recovered {self.messages} message(s) up to receive time {last}; "
            f"{self.bytes_discarded} of {self.bytes_total} bytes discarded, "
            f"{self.messages_skipped} message(s) skipped" + (f" ({why})" if why else "")
        )


@dataclass(frozen=True)
class McapChannel:
    """A channel record with its schema: topic, type, encodings, definition, metadata."""

    id: int
    topic: str
    msgtype: str
    message_encoding: str
    schema_encoding: str
    definition: str
    metadata: bytes


@dataclass
class McapScan:
    """The records recovered from one MCAP file (see `scan_mcap`)."""

    path: Path
    channels: dict[int, McapChannel] = field(default_factory=dict)
    # (log time [ns], order in file, channel id, buffer index, offset, length)
    entries: list[tuple[int, int, int, int, int, int]] = field(default_factory=list)
    buffers: list[bytes | mmap.mmap] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    library: str = ""
    size: int = 0
    good_end: int = 0  # end of the last byte used
    skipped_bytes: int = 0
    messages_skipped: int = 0
    indexed: bool = False
    reason: str = ""

    def data(self, entry: tuple[int, int, int, int, int, int]) -> bytes:
        """The CDR bytes of one message entry."""
        _, _, _, buf, off, length = entry
        return bytes(self.buffers[buf][off : off + length])

    @property
    def bytes_discarded(self) -> int:
        return self.size - self.good_end + self.skipped_bytes

    def close(self) -> None:
        """Release the memory map."""
        for buf in self.buffers:
            if isinstance(buf, mmap.mmap):
                buf.close()
        self.buffers.clear()


def _decompressor(compression: str) -> Callable[[bytes, bool], bytes]:
    """(data, complete) -> decompressed bytes; incomplete data gives what decodes."""
    if compression == "":
        return lambda data, _complete: data
    if compression == "zstd":
        if sys.version_info >= (3, 14):
            from compression import zstd  # type: ignore[import-not-found]
        else:
            from backports import zstd

        def unzstd(data: bytes, complete: bool) -> bytes:
            if complete:
                return zstd.decompress(data)
            return zstd.ZstdDecompressor().decompress(data)

        return unzstd
    if compression == "lz4":
        import lz4.frame

        def unlz4(data: bytes, complete: bool) -> bytes:
            if complete:
                return lz4.frame.decompress(data)
            return lz4.frame.LZ4FrameDecompressor().decompress(data)

        return unlz4
    raise McapScanError(f"chunk compression {compression[:40]!r} is not supported")


class _Cut(Exception):
    """A record runs past the end of its buffer."""


def _string(buf: bytes | mmap.mmap, pos: int, end: int) -> tuple[str, int]:
    if pos + 4 > end:
        raise _Cut
    (n,) = _U32.unpack_from(buf, pos)
    pos += 4
    if pos + n > end:
        raise _Cut
    return bytes(buf[pos : pos + n]).decode("utf-8"), pos + n


def _bytes(buf: bytes | mmap.mmap, pos: int, end: int) -> tuple[bytes, int]:
    if pos + 4 > end:
        raise _Cut
    (n,) = _U32.unpack_from(buf, pos)
    pos += 4
    if pos + n > end:
        raise _Cut
    return bytes(buf[pos : pos + n]), pos + n


class _Scanner:
    def __init__(self, scan: McapScan) -> None:
        self.scan = scan
        self.schemas: dict[int, tuple[str, str, str]] = {}
        self.order = 0

    def schema(self, buf: bytes | mmap.mmap, pos: int, end: int) -> None:
        if pos + 2 > end:
            raise _Cut
        (sid,) = _U16.unpack_from(buf, pos)
        name, pos = _string(buf, pos + 2, end)
        encoding, pos = _string(buf, pos, end)
        data, pos = _bytes(buf, pos, end)
        self.schemas[sid] = (name, encoding, data.decode("utf-8", "replace"))

    def channel(self, buf: bytes | mmap.mmap, pos: int, end: int) -> None:
        if pos + 4 > end:
            raise _Cut
        cid, sid = struct.unpack_from("<HH", buf, pos)
        topic, pos = _string(buf, pos + 4, end)
        encoding, pos = _string(buf, pos, end)
        meta, pos = _bytes(buf, pos, end)
        name, sencoding, definition = self.schemas.get(sid, ("", "", ""))
        self.scan.channels.setdefault(
            cid,
            McapChannel(cid, topic, name, encoding, sencoding, definition, meta),
        )

    def message(self, buf_index: int, pos: int, end: int, pending: list) -> None:
        buf = self.scan.buffers[buf_index]
        if end - pos < _MSG_HEAD.size:
            raise _Cut
        cid, _seq, log_time, _pub = _MSG_HEAD.unpack_from(buf, pos)
        start = pos + _MSG_HEAD.size
        pending.append((log_time, self.order, cid, buf_index, start, end - start))
        self.order += 1

    def metadata(self, buf: bytes | mmap.mmap, pos: int, end: int) -> None:
        name, pos = _string(buf, pos, end)
        if pos + 4 > end:
            raise _Cut
        (n,) = _U32.unpack_from(buf, pos)
        pos += 4
        stop = pos + n
        if stop > end:
            raise _Cut
        values: dict[str, str] = {}
        while pos < stop:
            key, pos = _string(buf, pos, stop)
            value, pos = _string(buf, pos, stop)
            values[key] = value
        self.scan.metadata[name] = values

    def records(
        self, buf_index: int, pos: int, end: int, pending: list, *, in_chunk: bool
    ) -> tuple[int, bool]:
        """Parse records of buffers[buf_index][pos:end]; (end of last good record, cut?)."""
        buf = self.scan.buffers[buf_index]
        while pos < end:
            if end - pos < 9:
                return pos, True
            op = buf[pos]
            (length,) = _U64.unpack_from(buf, pos + 1)
            body = pos + 9
            if length > end - body:
                return pos, True
            stop = body + length
            if op == _OP_SCHEMA:
                self.schema(buf, body, stop)
            elif op == _OP_CHANNEL:
                self.channel(buf, body, stop)
            elif op == _OP_MESSAGE:
                self.message(buf_index, body, stop, pending)
            elif op == _OP_CHUNK and in_chunk:
                raise ValueError("nested chunk")
            elif not in_chunk:
                return pos, False  # the caller handles top-level-only records
            pos = stop
        return pos, False


def _accept(scan: McapScan, pending: list) -> None:
    for entry in pending:
        if entry[2] in scan.channels:
            scan.entries.append(entry)
        else:
            scan.messages_skipped += 1


def scan_mcap(path: Path | str) -> McapScan:
    """Every complete record of an MCAP file before its first damage (see module doc).

    Raises `McapScanError` if the file does not start with the MCAP magic and
    header record, and `OSError` if it cannot be read. Close the result
    (`McapScan.close`) when its messages are no longer needed.
    """
    path = Path(path)
    scan = McapScan(path)
    with path.open("rb") as fh:
        size = fh.seek(0, 2)
        scan.size = size
        if size < len(MCAP_MAGIC) + 9:
            raise McapScanError(f"{path.name}: {size} bytes, too short for an MCAP header")
        buf = mmap.mmap(fh.fileno(), size, access=mmap.ACCESS_READ)
    scan.buffers.append(buf)
    try:
        _scan(scan, buf, size)
    except BaseException:
        scan.close()
        raise
    return scan


def _scan(scan: McapScan, buf: mmap.mmap, size: int) -> None:
    if buf[: len(MCAP_MAGIC)] != MCAP_MAGIC:
        raise McapScanError(f"{scan.path.name}: not an MCAP file (bad magic)")
    scanner = _Scanner(scan)
    pos = len(MCAP_MAGIC)
    if buf[pos] != _OP_HEADER:
        raise McapScanError(f"{scan.path.name}: first record is not an MCAP header")
    (length,) = _U64.unpack_from(buf, pos + 1)
    if length > size - pos - 9:
        raise McapScanError(f"{scan.path.name}: MCAP header record is cut")
    try:
        profile, p = _string(buf, pos + 9, pos + 9 + length)
        scan.library, _ = _string(buf, p, pos + 9 + length)
    except (_Cut, UnicodeDecodeError):
        raise McapScanError(f"{scan.path.name}: MCAP header record is malformed") from None
    if profile != "ros2":
        raise McapScanError(f"{scan.path.name}: MCAP profile {profile[:40]!r} is not ros2")
    pos += 9 + length
    scan.good_end = pos
    while True:
        if pos >= size:
            scan.reason = f"no MCAP footer: the file ends at byte {size}"
            break
        if size - pos < 9:
            scan.reason = f"record at byte {pos} is cut (file ends at byte {size})"
            break
        op = buf[pos]
        (length,) = _U64.unpack_from(buf, pos + 1)
        body = pos + 9
        complete = length <= size - body
        stop = body + length if complete else size
        if op == _OP_CHUNK:
            used = _chunk(scanner, buf, pos, body, stop, complete)
            if not complete:
                scan.good_end = max(scan.good_end, used)
                scan.reason = f"last chunk at byte {pos} is cut (file ends at byte {size})"
                break
        elif not complete:
            scan.reason = f"record 0x{op:02x} at byte {pos} is cut (file ends at byte {size})"
            break
        elif op == _OP_FOOTER:
            scan.indexed = buf[stop : stop + len(MCAP_MAGIC)] == MCAP_MAGIC
            pos = stop + (len(MCAP_MAGIC) if scan.indexed else 0)
            scan.good_end = pos
            if not scan.indexed:
                scan.reason = f"footer at byte {body - 9} lacks the closing magic"
            elif pos != size:
                scan.reason = f"{size - pos} byte(s) after the footer"
            break
        else:
            try:
                pending: list = []
                if op == _OP_METADATA:
                    scanner.metadata(buf, body, stop)
                elif op in (_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE):
                    scanner.records(0, pos, stop, pending, in_chunk=True)
                _accept(scan, pending)
            except (_Cut, ValueError, UnicodeDecodeError, struct.error):
                scan.reason = f"record 0x{op:02x} at byte {pos} is malformed"
                break
        pos = stop
        scan.good_end = pos
    scan.entries.sort()


def _chunk(
    scanner: _Scanner, buf: mmap.mmap, pos: int, body: int, stop: int, complete: bool
) -> int:
    """Parse one chunk record; the end of the last byte used (the chunk's end if whole)."""
    scan = scanner.scan
    try:
        if stop - body < _CHUNK_HEAD.size:
            raise _Cut
        _start, _end, usize, crc = _CHUNK_HEAD.unpack_from(buf, body)
        compression, p = _string(buf, body + _CHUNK_HEAD.size, stop)
        if p + 8 > stop:
            raise _Cut
        (rlen,) = _U64.unpack_from(buf, p)
        rstart = p + 8
        rend = rstart + rlen
        whole = complete and rend <= stop
        if not whole and complete:
            raise ValueError("chunk records overrun the chunk")
        rend = min(rend, stop)
        pending: list = []
        if compression == "":
            if whole and crc and zlib.crc32(buf[rstart:rend]) != crc:
                raise ValueError("chunk CRC mismatch")
            used, cut = scanner.records(0, rstart, rend, pending, in_chunk=True)
            if whole and cut:
                raise ValueError("a record inside the chunk overruns it")
        else:
            raw = _decompressor(compression)(bytes(buf[rstart:rend]), whole)
            if whole and (len(raw) != usize or (crc and zlib.crc32(raw) != crc)):
                raise ValueError("chunk size or CRC mismatch")
            scan.buffers.append(raw)
            index = len(scan.buffers) - 1
            done, cut = scanner.records(index, 0, len(raw), pending, in_chunk=True)
            if whole and cut:
                raise ValueError("a record inside the chunk overruns it")
            used = rend if done == len(raw) else rstart  # compressed bytes have no offsets
        _accept(scan, pending)
        return stop if whole else used
    except _Cut:
        return pos
    except Exception:  # noqa: BLE001 - any corrupt content: this chunk is lost
        if complete:
            scan.skipped_bytes += stop - pos
            return stop
        return pos
