"""Record a session's topics into a rosbag2 bag (``ros2 run xyt_calibration record_session``).

`SessionRecorder` subscribes to the session's topics with raw (serialized)
subscriptions, so messages are stored as the CDR bytes that came over DDS, never
re-serialized. (``rclpy.serialization.serialize_message`` is not a substitute:
for sensor_msgs/JointState it returns 8 bytes more than the message, trailing
bytes a strict rosbag2 reader refuses.) Each message is checked against its
type before it is written, and cut after its last field should more than the
alignment padding follow it; `RecordingReport` counts both.

The subscription callbacks only stamp a message with the node's clock and queue
it; a writer thread writes the bag. The queue is bounded (by count, and by bytes
for image topics): when the writer cannot keep up, new images are dropped, and
counted, rather than stalling the executor or growing memory without limit.
Messages lost before they reach the recorder (best-effort images under load, a
subscription history overwritten before the executor took it) are counted as
"lost in transport" from gaps in the publisher's sequence numbers and from the
middleware's message-lost events.

Embedding in a node (the calibration node records its sequences)::

    recorder = SessionRecorder(node, "runs/…/session", images=False).start()
    recorder.set_metadata("seed", "42")  # custom_data xyt_calibration.seed
    ...
    report = recorder.stop()  # closes the bag; report.dropped, report.summary()

The node must be spun by an executor (callbacks run there). A topic is subscribed
to once it has a publisher (looked for every 0.1 s), with the QoS rosbag2's recorder
requests: adapted to the publishers present then (reliable only if all are,
transient-local only if all are); so a reliable camera that comes up after the
recorder is still recorded reliably. A reliable subscription keeps all its samples
(`_subscription_qos`): nothing is lost on the way. The offered QoS
profiles and type hash written into the bag are those the graph reports for the
topic's publishers when its first message arrives.
"""

from __future__ import annotations

import argparse
import collections
import functools
import signal
import sys
import threading
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

import rclpy
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.event_handler import SubscriptionEventCallbacks, UnsupportedEventTypeError
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rclpy.utilities import remove_ros_args
from rosbags.interfaces import QosDurability, QosReliability
from rosbags.typesys.store import Typestore

from .bag_dataset import METADATA_PREFIX
from .bag_format import (
    SESSION_TOPICS,
    STORAGES,
    BagDecodeError,
    BagError,
    UnknownMessageTypeError,
    offered_qos,
)
from .bag_ros import definition_from_class, message_class, offered_qos_profiles
from .bag_typestore import normalize_msgtype, session_typestore, trim_cdr
from .bag_typestore import types_from_definition as _types_from_definition
from .bag_writer import BagWriter

__all__ = [
    "DEFAULT_TOPICS",
    "IMAGE_TOPIC",
    "RecordingReport",
    "SessionRecorder",
    "TopicStats",
    "main",
]

IMAGE_TOPIC = "/camera/image_raw"
DEFAULT_TOPICS: tuple[str, ...] = tuple(t for t, s in SESSION_TOPICS.items() if not s.optional)
BULK_BYTES = 64 * 1024  # messages larger than this count against the byte budget
SUBSCRIBE_PERIOD_S = 0.1  # [s] how often topics without a subscription yet are looked for


@dataclass
class TopicStats:
    """Counts for one topic: received, written, dropped (queue full), trimmed, invalid."""

    received: int = 0
    written: int = 0
    dropped: int = 0  # the writer could not keep up: not written
    lost: int = 0  # lost in the middleware before reaching the recorder (message_lost event)
    trimmed: int = 0  # written after cutting trailing bytes beyond the message
    invalid: int = 0  # not decodable as the topic's type: not written
    bytes: int = 0


@dataclass(frozen=True)
class RecordingReport:
    """What a recording wrote and lost, per topic."""

    path: Path
    storage: str
    seconds: float
    topics: dict[str, TopicStats] = field(default_factory=dict)
    error: str = ""
    notes: tuple[str, ...] = ()  # e.g. a publisher whose QoS the subscription cannot match

    @property
    def written(self) -> int:
        return sum(s.written for s in self.topics.values())

    @property
    def dropped(self) -> int:
        """Messages not recorded: writer behind, middleware losses, invalid bytes."""
        return sum(s.dropped + s.lost + s.invalid for s in self.topics.values())

    @property
    def bytes(self) -> int:
        return sum(s.bytes for s in self.topics.values())

    @property
    def mb_per_s(self) -> float:
        """Recording throughput [MB/s] over the recording's duration."""
        return self.bytes / 1e6 / self.seconds if self.seconds > 0 else 0.0

    def summary(self) -> str:
        """Lines a person reads."""
        lines = [
            f"bag {self.path} ({self.storage}): {self.written} messages, "
            f"{self.bytes / 1e6:.1f} MB in {self.seconds:.1f} s"
        ]
        for topic, s in self.topics.items():
            extra = "".join(
                f", {n} {label}"
                for n, label in ((s.dropped, "dropped"), (s.lost, "lost in transport"),
                                 (s.trimmed, "trimmed"), (s.invalid, "invalid"))
                if n
            )  # fmt: skip
            lines.append(f"  {topic}: {s.written}/{s.received} written{extra}")
        if self.dropped:
            lines.append(f"WARNING: {self.dropped} messages were not recorded (see above)")
        lines += [f"WARNING: {note}" for note in self.notes]
        if self.error:
            lines.append(f"ERROR: {self.error}")
        return "\n".join(lines)


def _subscription_qos(node: Node, topic: str, depth: int) -> QoSProfile:
    """rosbag2's recorder rule: request what every current publisher offers.

    A reliable subscription keeps all (`depth` is for best effort only): with keep-last,
    the middleware overwrote samples in the subscription's history whenever a burst
    outran the executor (28 of 150 1024 x 768 frames offered as fast as the player could
    publish them), on a topic whose publisher had delivered them reliably. Keep-all
    holds them, and when its resource limits are reached it stops acknowledging, so that
    the publisher sends them again: a reliable recording loses nothing the publisher
    still holds.
    """
    offers, _ = offered_qos_profiles(node, topic)
    if not offers:
        default = SESSION_TOPICS.get(topic)
        offers = [default.qos] if default else [offered_qos()]
    reliable = all(q.reliability == QosReliability.RELIABLE for q in offers)
    latched = all(q.durability == QosDurability.TRANSIENT_LOCAL for q in offers)
    return QoSProfile(
        history=HistoryPolicy.KEEP_ALL if reliable else HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


class _Topic:
    """A recorded topic's state (owned by the recorder)."""

    def __init__(self, name: str, msgtype: str) -> None:
        self.name = name
        self.msgtype = msgtype
        self.stats = TopicStats()
        self.subscription: Any = None
        self.offers: list[Any] | None = None
        self.type_hash = ""
        self.declared = False
        self.store: Typestore | None = None
        self.last_seq: int | None = None
        self.lost_gaps = 0
        self.lost_events = 0


class SessionRecorder:
    """Records topics of a running graph into a new bag; see the module docstring.

    topics: topic names (default `DEFAULT_TOPICS`); images adds ``/camera/image_raw``.
    Types come from `SESSION_TOPICS`, else from the graph (a topic not yet on the
    graph is subscribed to once it appears). max_queue_messages / max_queue_bytes
    bound what waits for the writer (bytes: messages over 64 KiB only).
    """

    def __init__(
        self,
        node: Node,
        path: Path | str,
        topics: Iterable[str] | None = None,
        images: bool = False,
        *,
        storage: str = "mcap",
        max_queue_messages: int = 100_000,
        max_queue_bytes: int = 256 * 2**20,
        custom_data: Mapping[str, str] | None = None,
        verify: bool = True,
        depth: int = 100,
    ) -> None:
        self.node = node
        self.path = Path(path)
        names = list(DEFAULT_TOPICS if topics is None else topics)
        if images and IMAGE_TOPIC not in names:
            names.append(IMAGE_TOPIC)
        if not names:
            raise ValueError("no topics to record")
        self.storage = storage
        self.verify = verify
        self.depth = depth
        self.max_queue_messages = max_queue_messages
        self.max_queue_bytes = max_queue_bytes
        self._custom = {k: str(v) for k, v in (custom_data or {}).items()}
        self._topics: dict[str, _Topic] = {}
        for name in dict.fromkeys(names):
            known = SESSION_TOPICS.get(name)
            self._topics[name] = _Topic(name, known.msgtype if known else "")
        self._store = session_typestore()
        self._queue: collections.deque[tuple[_Topic, int, bytes]] = collections.deque()
        self._queued_bytes = 0
        self._cond = threading.Condition()
        self._sub_lock = threading.Lock()
        self._accepting = False
        self._stopping = False
        self._writer: BagWriter | None = None
        self._thread: threading.Thread | None = None
        self._timer: Any = None
        self._group = MutuallyExclusiveCallbackGroup()
        self._started = 0.0
        self._stopped = 0.0
        self._error = ""
        self._notes: list[str] = []
        self._report: RecordingReport | None = None

    # -- lifecycle ---------------------------------------------------------------------

    def start(self) -> SessionRecorder:
        """Create the bag (never overwriting one), subscribe, start the writer thread."""
        if self._writer is not None:
            raise BagError(f"{self.path}: recorder already started")
        custom = {METADATA_PREFIX + "recorder": "xyt_bags.record_session"}
        custom.update(self._custom)
        self._writer = BagWriter(self.path, storage=self.storage, custom_data=custom)
        # The storage is opened, written and closed by the writer thread alone
        # (sqlite3 connections belong to the thread that made them).
        opened = threading.Event()
        failure: list[BaseException] = []
        self._thread = threading.Thread(
            target=self._write_loop, args=(opened, failure), name="bag-writer", daemon=True
        )
        self._thread.start()
        if not opened.wait(30.0):
            raise BagError(f"{self.path}: the bag could not be created within 30 s")
        if failure:
            self._writer = None
            raise failure[0]
        self._started = time.monotonic()
        self._accepting = True
        self._subscribe_known()
        if any(not t.subscription for t in self._topics.values()):
            self._timer = self.node.create_timer(
                SUBSCRIBE_PERIOD_S, self._subscribe_known, callback_group=self._group
            )
        return self

    def set_metadata(self, key: str, value: Any) -> None:
        """Record ``xyt_calibration.<key>: value`` in the bag's custom_data (before stop)."""
        full = key if key.startswith(METADATA_PREFIX) else METADATA_PREFIX + key
        if self._writer is None:
            self._custom[full] = str(value)
        else:
            self._writer.set_custom_data(full, str(value))

    def stop(self, timeout: float = 30.0, quiet: float = 0.2) -> RecordingReport:
        """Unsubscribe, write what is queued, close the bag; return the report.

        Messages already delivered to the subscriptions but not yet taken by the
        executor are recorded first: stop waits (at most 10 x `quiet` s) until
        no message arrived for `quiet` s. (From inside a callback of a
        single-threaded executor nothing arrives meanwhile: it costs `quiet` s.)
        """
        if self._report is not None:
            return self._report
        if self._writer is None:
            raise BagError(f"{self.path}: recorder was not started")
        if quiet > 0 and self._accepting:
            self._wait_quiet(quiet)
        with self._sub_lock:
            self._accepting = False
        self._stopped = time.monotonic()
        for t in self._topics.values():
            if t.subscription is not None:
                try:
                    self.node.destroy_subscription(t.subscription)
                except Exception:  # noqa: BLE001 - the context may be shut down already
                    pass
                t.subscription = None
        if self._timer is not None:
            try:
                self.node.destroy_timer(self._timer)
            except Exception:  # noqa: BLE001
                pass
            self._timer = None
        with self._cond:
            self._stopping = True
            self._cond.notify_all()
        assert self._thread is not None
        self._thread.join(timeout)
        if self._thread.is_alive():
            self._error = self._error or f"writer did not finish within {timeout:.0f} s"
            with self._cond:
                for topic, _, _ in self._queue:
                    topic.stats.dropped += 1
                self._queue.clear()
        self._report = self.report()
        return self._report

    def _wait_quiet(self, quiet: float) -> None:
        pause = threading.Event()
        deadline = time.monotonic() + 10 * quiet
        last = -1
        while time.monotonic() < deadline:
            count = sum(t.stats.received for t in self._topics.values())
            if count == last:
                return
            last = count
            pause.wait(quiet)

    def __enter__(self) -> SessionRecorder:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def report(self) -> RecordingReport:
        """Counts so far (final after `stop`)."""
        end = self._stopped or time.monotonic()
        return RecordingReport(
            path=self.path,
            storage=self.storage,
            seconds=max(0.0, end - self._started) if self._started else 0.0,
            topics={name: TopicStats(**vars(t.stats)) for name, t in self._topics.items()},
            error=self._error,
            notes=tuple(self._notes),
        )

    @property
    def topics(self) -> dict[str, str]:
        """Recorded topics and their types ('' while not yet discovered)."""
        return {name: t.msgtype for name, t in self._topics.items()}

    # -- subscriptions (executor threads) --------------------------------------------

    def _subscribe_known(self) -> None:
        with self._sub_lock:
            self._subscribe_locked()

    def _subscribe_locked(self) -> None:
        if not self._accepting:
            return
        graph: dict[str, list[str]] | None = None
        for t in self._topics.values():
            if t.subscription is not None:
                continue
            if self.node.count_publishers(t.name) == 0:
                # nothing to record yet, and the QoS to request is that of the publishers:
                # a subscription made now would fall back to the topic's default (best
                # effort for images) and stay best effort for a reliable camera found later
                continue
            if not t.msgtype:
                if graph is None:
                    graph = dict(self.node.get_topic_names_and_types())
                types = graph.get(t.name)
                if not types:
                    continue
                if len(types) > 1:
                    self._error = f"topic {t.name!r} has several types {types}; recording none"
                    continue
                t.msgtype = normalize_msgtype(types[0])
            try:
                cls = message_class(t.msgtype, t.name)
            except UnknownMessageTypeError as exc:
                self._error = str(exc)
                continue
            qos = _subscription_qos(self.node, t.name, self.depth)
            t.subscription = self._create_subscription(cls, t, qos)
        if self._timer is not None and all(t.subscription for t in self._topics.values()):
            self._timer.cancel()

    def _create_subscription(self, cls: type, t: _Topic, qos: QoSProfile) -> Any:
        def lost(info: Any, topic: _Topic = t) -> None:
            topic.lost_events += int(info.total_count_change)
            topic.stats.lost = max(topic.lost_events, topic.lost_gaps)

        def incompatible(info: Any, topic: _Topic = t) -> None:
            note = (
                f"{topic.name}: a publisher's QoS is incompatible with the recorder's "
                f"subscription (policy {info.last_policy_kind}); its messages are not recorded"
            )
            if note not in self._notes:
                self._notes.append(note)
                self.node.get_logger().warning(note)

        def create(events: SubscriptionEventCallbacks) -> Any:
            return self.node.create_subscription(
                cls,
                t.name,
                functools.partial(self._on_message, t),  # (data, message info)
                qos,
                callback_group=self._group,
                event_callbacks=events,
                raw=True,
            )

        try:
            return create(
                SubscriptionEventCallbacks(message_lost=lost, incompatible_qos=incompatible)
            )
        except UnsupportedEventTypeError:  # an rmw without message_lost events
            return create(SubscriptionEventCallbacks(incompatible_qos=incompatible))

    def _on_message(self, topic: _Topic, data: bytes, info: Mapping[str, Any]) -> None:
        if not self._accepting:
            return
        stamp = self.node.get_clock().now().nanoseconds
        stats = topic.stats
        stats.received += 1
        # A gap in the publisher's sequence numbers is a message lost in transport
        # (also one overwritten in the subscription's history before it was taken).
        # Only with one publisher: the numbers of several publishers interleave.
        seq = info.get("publication_sequence_number")
        if seq is not None:
            last, topic.last_seq = topic.last_seq, int(seq)
            sub = topic.subscription
            if last is not None and seq > last + 1 and sub is not None:
                try:
                    single = sub.get_publisher_count() == 1
                except Exception:  # noqa: BLE001 - destroyed meanwhile
                    single = False
                if single:
                    topic.lost_gaps += int(seq) - last - 1
                    stats.lost = max(topic.lost_events, topic.lost_gaps)
        if topic.offers is None:  # what ros2 bag record stores: the publishers' offers
            try:
                topic.offers, topic.type_hash = offered_qos_profiles(self.node, topic.name)
            except Exception:  # noqa: BLE001 - graph query during shutdown
                topic.offers = []
        size = len(data)
        with self._cond:
            if len(self._queue) >= self.max_queue_messages or (
                size > BULK_BYTES and self._queued_bytes + size > self.max_queue_bytes
            ):
                stats.dropped += 1
                return
            self._queue.append((topic, stamp, data))
            if size > BULK_BYTES:
                self._queued_bytes += size
            self._cond.notify()

    # -- writer thread ---------------------------------------------------------------

    def _declare(self, topic: _Topic) -> None:
        assert self._writer is not None
        offers = topic.offers or []
        if not offers:
            default = SESSION_TOPICS.get(topic.name)
            offers = [default.qos if default else offered_qos()]
        if topic.msgtype in self._store.fielddefs:
            topic.store = self._store
            self._writer.add_topic(topic.name, topic.msgtype, qos=offers)
        else:  # a type of another package: its definition from its Python class
            text = definition_from_class(message_class(topic.msgtype, topic.name))
            store = Typestore()
            store.register(_types_from_definition(text, topic.msgtype))
            topic.store = store
            self._writer.add_topic(
                topic.name, topic.msgtype, qos=offers, msgdef=text, type_hash=topic.type_hash
            )
        topic.declared = True

    def _write_loop(self, opened: threading.Event, failure: list[BaseException]) -> None:
        writer = self._writer
        assert writer is not None
        try:
            writer.open()
        except BaseException as exc:  # noqa: BLE001 - handed to start()
            failure.append(exc)
            opened.set()
            return
        opened.set()
        try:
            while True:
                with self._cond:
                    while not self._queue and not self._stopping:
                        self._cond.wait(0.25)
                        # messages stopped coming: what was written reaches the disk
                        # anyway within flush_period_s (a kill -9 loses at most that)
                        writer.flush_if_due()
                    if not self._queue:
                        break
                    topic, stamp, data = self._queue.popleft()
                    if len(data) > BULK_BYTES:
                        self._queued_bytes -= len(data)
                try:
                    if not topic.declared:
                        self._declare(topic)
                    if self.verify:
                        assert topic.store is not None
                        data, cut = trim_cdr(topic.store, data, topic.msgtype)
                        if cut:
                            topic.stats.trimmed += 1
                    writer.write_raw(topic.name, data, max(0, stamp))
                except BagDecodeError as exc:
                    topic.stats.invalid += 1
                    if topic.stats.invalid == 1:
                        self.node.get_logger().error(f"{topic.name}: not recorded: {exc}")
                    continue
                topic.stats.written += 1
                topic.stats.bytes += len(data)
        except Exception as exc:  # noqa: BLE001 - disk full, ...: reported, bag closed
            self._error = f"recording stopped: {exc}"
            self._accepting = False
            with self._cond:
                for queued, _, _ in self._queue:
                    queued.stats.dropped += 1
                self._queue.clear()
        finally:
            try:
                writer.close()
            except Exception as exc:  # noqa: BLE001
                self._error = self._error or f"closing the bag failed: {exc}"


# ------------------------------------------------------------------------------ command


def _custom_pairs(items: Sequence[str]) -> dict[str, str]:
    out: dict[str, str] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise argparse.ArgumentTypeError(f"--custom-data needs KEY=VALUE, got {item!r}")
        out[key if key.startswith(METADATA_PREFIX) else METADATA_PREFIX + key] = value
    return out


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="record_session",
        description="Record a calibration session's topics into a rosbag2 bag "
        "(MCAP by default). Stops on Ctrl-C or after --duration.",
    )
    p.add_argument("-o", "--output", help="bag folder to create (default: session_<date>_<time>)")
    p.add_argument("-s", "--storage", choices=STORAGES, default="mcap")
    p.add_argument(
        "--topics",
        nargs="+",
        metavar="TOPIC",
        help=f"topics to record (default: {' '.join(DEFAULT_TOPICS)})",
    )
    p.add_argument("--images", action="store_true", help=f"also record {IMAGE_TOPIC}")
    p.add_argument("--duration", type=float, default=0.0, help="stop after S seconds (wall)")
    p.add_argument(
        "--max-queue-mb",
        type=float,
        default=256.0,
        help="memory for images waiting to be written; beyond it new images are dropped",
    )
    p.add_argument(
        "--custom-data",
        nargs="+",
        default=[],
        metavar="KEY=VALUE",
        help="metadata stored in the bag's custom_data as xyt_calibration.KEY "
        "(e.g. seed=42, self.seed=42)",
    )
    p.add_argument(
        "--no-verify", action="store_true", help="write bytes as received, without checking"
    )
    return p


_STOP = threading.Event()


def _interrupt(signum: int, frame: Any) -> None:
    _STOP.set()  # the spin loop ends within 0.1 s; no exception inside a callback


def _drain(executor: SingleThreadedExecutor, recorder: SessionRecorder, quiet: float = 0.3) -> None:
    """Take what the subscriptions still hold: spin until `quiet` s pass without a message."""
    if not rclpy.ok():
        return
    deadline = time.monotonic() + 10 * quiet
    report = recorder.report
    last, since = -1, time.monotonic()
    try:
        while time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
            count = sum(s.received for s in report().topics.values())
            if count != last:
                last, since = count, time.monotonic()
            elif time.monotonic() - since >= quiet:
                return
    except Exception:  # noqa: BLE001 - shutting down anyway
        return


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``record_session``."""
    argv = sys.argv if argv is None else argv
    args = _parser().parse_args(remove_ros_args(argv)[1:])
    try:
        custom = _custom_pairs(args.custom_data)
    except argparse.ArgumentTypeError as exc:
        print(f"record_session: {exc}", file=sys.stderr)
        return 2
    output = Path(args.output or datetime.now().strftime("session_%Y_%m_%d-%H_%M_%S"))
    if output.exists():
        print(f"record_session: {output} exists already; not overwriting it", file=sys.stderr)
        return 2
    # Ctrl-C / SIGTERM must not shut the context down before the messages still
    # waiting in the subscriptions have been taken: handle them here.
    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    signal.signal(signal.SIGTERM, _interrupt)
    signal.signal(signal.SIGINT, _interrupt)
    node = Node("session_recorder")
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    recorder = SessionRecorder(
        node,
        output,
        args.topics,
        images=args.images,
        storage=args.storage,
        max_queue_bytes=int(args.max_queue_mb * 2**20),
        custom_data=custom,
        verify=not args.no_verify,
    )
    try:
        recorder.start()
    except BagError as exc:
        print(f"record_session: {exc}", file=sys.stderr)
        node.destroy_node()
        rclpy.try_shutdown()
        return 2
    print(f"recording {', '.join(recorder.topics)} into {output} (Ctrl-C stops)", flush=True)
    deadline = time.monotonic() + args.duration if args.duration > 0 else None
    try:
        while (
            rclpy.ok() and not _STOP.is_set() and (deadline is None or time.monotonic() < deadline)
        ):
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        _drain(executor, recorder)
        report = recorder.stop(quiet=0.0)
        print(report.summary(), flush=True)
        try:
            node.destroy_node()
        except Exception:  # noqa: BLE001
            pass
        rclpy.try_shutdown()
    return 1 if report.error else 0


if __name__ == "__main__":
    sys.exit(main())
