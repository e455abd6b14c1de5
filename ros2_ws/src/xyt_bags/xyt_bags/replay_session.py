"""Replay a recorded session (``ros2 run xyt_calibration replay_session BAG``).

Publishes a bag's messages with their recorded timing, like ``ros2 bag play``:
``--rate`` scales time, ``--start-offset`` skips the first seconds,
``--topics`` selects topics, ``--loop`` repeats, and ``--clock`` publishes
``/clock`` from the bag's time so that nodes with ``use_sim_time`` run on the
session's time. Messages are published as the recorded CDR bytes (no
re-serialization). Each topic is offered with the QoS its recorded publishers
offered (`xyt_bags.bag_ros.playback_qos`): the latched calibration stays
latched, best-effort images stay best-effort.

Works with any rosbag2 bag `xyt_bags.bag_reader.BagReader` opens (this project's
recorder or ``ros2 bag record`` on Jazzy, MCAP or sqlite3).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import rclpy
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.utilities import remove_ros_args

from .bag_format import BagError
from .bag_reader import BagReader
from .bag_ros import message_class, playback_qos

__all__ = ["CLOCK_TOPIC", "PlaybackReport", "SessionPlayer", "main"]

CLOCK_TOPIC = "/clock"
CLOCK_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.BEST_EFFORT,
    durability=DurabilityPolicy.VOLATILE,
)


@dataclass(frozen=True)
class PlaybackReport:
    """What a playback published and how close to the schedule it was."""

    published: dict[str, int] = field(default_factory=dict)
    loops: int = 0
    seconds: float = 0.0
    lateness_ms: tuple[float, ...] = ()  # publish time - scheduled time, per message
    clock_messages: int = 0
    stopped: bool = False  # interrupted before the end
    unacknowledged: tuple[str, ...] = ()  # reliable topics a subscriber had not all of at exit

    @property
    def total(self) -> int:
        return sum(self.published.values())

    def summary(self) -> str:
        lines = [f"published {self.total} messages in {self.seconds:.2f} s ({self.loops} pass(es))"]
        lines += [f"  {t}: {n}" for t, n in self.published.items()]
        if self.lateness_ms:
            lines.append(
                f"  lateness vs schedule: median {statistics.median(self.lateness_ms):.3f} ms, "
                f"max {max(self.lateness_ms):.3f} ms"
            )
        if self.clock_messages:
            lines.append(f"  {CLOCK_TOPIC}: {self.clock_messages}")
        if self.stopped:
            lines.append("  (stopped before the end)")
        if self.unacknowledged:
            lines.append(
                "WARNING: not every message was acknowledged by every subscriber of "
                + ", ".join(self.unacknowledged)
            )
        return "\n".join(lines)


class SessionPlayer:
    """Publishes a bag's messages on `node` with their recorded timing.

    rate: time factor (2.0 = twice as fast). start_offset: seconds of the bag to
    skip. topics: topics to play (default all; with `clock`, a recorded /clock is
    not replayed). clock: publish /clock from the bag's time, `clock_hz` times a
    second and just before every message. depth: keep-last depth offered for
    volatile topics whose recorded depth is unknown. ack_timeout: how long [s, wall]
    `play` waits at the end for reliable subscribers to acknowledge every message.
    """

    def __init__(
        self,
        node: Node,
        path: Path | str,
        *,
        rate: float = 1.0,
        start_offset: float = 0.0,
        topics: Iterable[str] | None = None,
        loop: bool = False,
        clock: bool = False,
        clock_hz: float = 40.0,
        depth: int = 100,
        ack_timeout: float = 60.0,
    ) -> None:
        if not (rate > 0.0):
            raise ValueError(f"rate must be > 0, got {rate}")
        if start_offset < 0.0:
            raise ValueError(f"start offset must be >= 0 s, got {start_offset}")
        if clock and not (clock_hz > 0.0):
            raise ValueError(f"clock rate must be > 0 Hz, got {clock_hz}")
        self.node = node
        self.path = Path(path)
        self.rate = float(rate)
        self.ack_timeout = float(ack_timeout)
        self.loop = loop
        self.clock = clock
        self.clock_period_ns = int(1e9 / clock_hz) if clock else 0
        self.reader = BagReader(self.path).open()
        try:
            available = list(self.reader.topics)
            if topics is None:
                selected = [t for t in available if not (clock and t == CLOCK_TOPIC)]
            else:
                selected = list(dict.fromkeys(topics))
                missing = [t for t in selected if t not in self.reader.topics]
                if missing:
                    raise BagError(
                        f"{self.path}: no topic(s) {missing} in the bag; it has {available}"
                    )
            self.topics = selected
            self.start_ns = self.reader.start_ns + round(start_offset * 1e9)
            if self.reader.message_count and self.start_ns > self.reader.end_ns:
                raise BagError(
                    f"{self.path}: start offset {start_offset} s is past the bag's end "
                    f"({self.reader.duration_ns / 1e9:.3f} s)"
                )
            self.publishers: dict[str, Any] = {}
            for topic in selected:
                info = self.reader.topics[topic]
                cls = message_class(info.msgtype, topic)
                self.publishers[topic] = node.create_publisher(
                    cls, topic, playback_qos(info, depth)
                )
            self._clock_pub = None
            if clock:
                from rosgraph_msgs.msg import Clock

                self._clock_cls = Clock
                self._clock_pub = node.create_publisher(Clock, CLOCK_TOPIC, CLOCK_QOS)
        except BaseException:
            self.close()
            raise

    # -- helpers -----------------------------------------------------------------------

    def wait_for_subscribers(self, timeout: float, topics: Iterable[str] | None = None) -> bool:
        """Wait (up to `timeout` s, wall) until every publisher has a subscriber."""
        pubs = [self.publishers[t] for t in (topics or self.publishers)]
        done = threading.Event()
        deadline = time.monotonic() + timeout
        while not all(p.get_subscription_count() > 0 for p in pubs):
            if time.monotonic() >= deadline:
                return False
            done.wait(0.02)
        return True

    def _publish_clock(self, bag_ns: int) -> None:
        assert self._clock_pub is not None
        msg = self._clock_cls()
        msg.clock.sec, msg.clock.nanosec = divmod(max(0, int(bag_ns)), 1_000_000_000)
        self._clock_pub.publish(msg)

    def close(self) -> None:
        """Destroy the publishers and close the bag."""
        for pub in getattr(self, "publishers", {}).values():
            try:
                self.node.destroy_publisher(pub)
            except Exception:  # noqa: BLE001 - the context may be shut down
                pass
        if getattr(self, "_clock_pub", None) is not None:
            try:
                self.node.destroy_publisher(self._clock_pub)
            except Exception:  # noqa: BLE001
                pass
        self.publishers = {}
        self._clock_pub = None
        self.reader.close()

    def __enter__(self) -> SessionPlayer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- playback ----------------------------------------------------------------------

    def play(
        self,
        stop: threading.Event | None = None,
        should_stop: Callable[[], bool] | None = None,
    ) -> PlaybackReport:
        """Publish the selected messages on schedule; returns when done or stopped."""
        stop = stop or threading.Event()
        published = dict.fromkeys(self.topics, 0)
        lateness: list[float] = []
        clock_count = 0
        loops = 0
        began = time.monotonic()
        stopped = False

        def halted() -> bool:
            return stop.is_set() or (should_stop is not None and should_stop())

        while not stopped:
            loops += 1
            t0 = time.monotonic_ns()
            next_tick = t0
            if self.clock:
                self._publish_clock(self.start_ns)
                clock_count += 1
                next_tick = t0 + self.clock_period_ns
            for item in self.reader.messages(self.topics, start_ns=self.start_ns, decode=False):
                target = t0 + round((item.timestamp_ns - self.start_ns) / self.rate)
                while True:
                    now = time.monotonic_ns()
                    if self.clock and now >= next_tick:
                        bag_now = self.start_ns + round((now - t0) * self.rate)
                        self._publish_clock(min(bag_now, item.timestamp_ns))
                        clock_count += 1
                        next_tick += self.clock_period_ns * (
                            1 + (now - next_tick) // self.clock_period_ns
                        )
                    if now >= target:
                        break
                    wake = min(target, next_tick) if self.clock else target
                    stop.wait(max(0, wake - now) / 1e9)
                    if halted():
                        stopped = True
                        break
                if stopped:
                    break
                if self.clock:
                    self._publish_clock(item.timestamp_ns)
                    clock_count += 1
                self.publishers[item.topic].publish(bytes(item.data))
                lateness.append((time.monotonic_ns() - target) / 1e6)
                published[item.topic] += 1
            if not self.loop or halted():
                stopped = stopped or halted()
                break
        # Reliable subscribers get the tail: a publisher destroyed before they acknowledged
        # loses what they had not yet received (a burst of 1024 x 768 frames takes seconds
        # to deliver on a loaded machine; 2 s here lost 110 of 150 in a recording).
        unacked = []
        deadline = time.monotonic() + self.ack_timeout
        for topic, pub in self.publishers.items():
            if published.get(topic):
                left = max(0.0, deadline - time.monotonic())
                try:
                    if not pub.wait_for_all_acked(Duration(seconds=left)):
                        unacked.append(topic)
                except Exception:  # noqa: BLE001 - shutdown
                    pass
        return PlaybackReport(
            published=published,
            loops=loops,
            seconds=time.monotonic() - began,
            lateness_ms=tuple(lateness),
            clock_messages=clock_count,
            stopped=stopped,
            unacknowledged=tuple(unacked),
        )


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="replay_session",
        description="Publish a recorded session bag's messages with their original timing "
        "(like `ros2 bag play`).",
    )
    p.add_argument("bag", help="bag folder, .mcap or .db3 file")
    p.add_argument("-r", "--rate", type=float, default=1.0, help="time factor (default 1.0)")
    p.add_argument(
        "--start-offset", type=float, default=0.0, metavar="S", help="skip the first S seconds"
    )
    p.add_argument("--topics", nargs="+", metavar="TOPIC", help="topics to play (default all)")
    p.add_argument("-l", "--loop", action="store_true", help="play again when the bag ends")
    p.add_argument(
        "--clock",
        nargs="?",
        type=float,
        const=40.0,
        default=None,
        metavar="HZ",
        help="publish /clock from the bag's time (default 40 Hz and before each message)",
    )
    p.add_argument(
        "--wait-for-subscribers",
        type=float,
        default=0.0,
        metavar="S",
        help="wait up to S seconds until every topic has a subscriber before playing",
    )
    p.add_argument(
        "--delay",
        type=float,
        default=0.0,
        metavar="S",
        help="wait S seconds (wall) before playing, for subscribers to match",
    )
    p.add_argument(
        "--depth", type=int, default=100, help="keep-last depth offered for volatile topics"
    )
    p.add_argument(
        "--ack-timeout",
        type=float,
        default=60.0,
        metavar="S",
        help="at the end, wait up to S seconds for reliable subscribers to acknowledge all",
    )
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``replay_session``."""
    argv = sys.argv if argv is None else argv
    args = _parser().parse_args(remove_ros_args(argv)[1:])
    rclpy.init(args=argv)
    node = Node("session_player")
    try:
        player = SessionPlayer(
            node,
            args.bag,
            rate=args.rate,
            start_offset=args.start_offset,
            topics=args.topics,
            loop=args.loop,
            clock=args.clock is not None,
            clock_hz=args.clock or 40.0,
            depth=args.depth,
            ack_timeout=args.ack_timeout,
        )
    except (BagError, ValueError) as exc:
        print(f"replay_session: {exc}", file=sys.stderr)
        node.destroy_node()
        rclpy.try_shutdown()
        return 2
    try:
        if args.wait_for_subscribers > 0 and not player.wait_for_subscribers(
            args.wait_for_subscribers
        ):
            print("replay_session: not every topic has a subscriber; playing anyway", flush=True)
        if args.delay > 0:
            threading.Event().wait(args.delay)
        print(f"playing {args.bag}: {', '.join(player.topics)}", flush=True)
        report = player.play(should_stop=lambda: not rclpy.ok())
        print(report.summary(), flush=True)
    except KeyboardInterrupt:
        pass
    finally:
        player.close()
        try:
            node.destroy_node()
        except Exception:  # noqa: BLE001
            pass
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
