"""Replay a bag onto live topics (the core of ``sandswim play``).

Messages are republished raw (no decode) at their recorded log-time spacing divided by ``rate``,
with the QoS their recorded publishers offered (transient-local run config included: late
subscribers still get it while the player runs). With ``clock=True`` the bag time is published on
``/clock`` at ``clock_hz`` (and a recorded ``/clock`` topic is not replayed), so nodes started
with ``use_sim_time`` follow the replay.
"""
from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field
from typing import Iterable

from sandswim_ros import topics as T

from .errors import BagError
from .qos import playback_qos
from .reader import BagReader

log = logging.getLogger(__name__)


@dataclass
class PlayStats:
    messages: int = 0
    bytes: int = 0
    loops: int = 0
    wall_s: float = 0.0
    max_lateness_s: float = 0.0      # worst delay behind the schedule of one publish
    counts: dict[str, int] = field(default_factory=dict)


def _sleep_until(t: float, stop: threading.Event) -> None:
    """Sleep until perf_counter() >= t (coarse sleep, then a short spin for precision)."""
    while True:
        left = t - time.perf_counter()
        if left <= 0 or stop.is_set():
            return
        if left > 0.002:
            stop.wait(left - 0.001)
        else:
            time.sleep(0)


def _prefetch(iterable, stop: threading.Event, maxsize: int = 64):
    """Iterate ``iterable`` in a background thread (chunk reading and decompression off the
    publishing thread, so the schedule is not held up by them); errors are re-raised here."""
    import queue

    q: queue.Queue = queue.Queue(maxsize=maxsize)
    done = object()

    def fill():
        try:
            for item in iterable:
                while not stop.is_set():
                    try:
                        q.put(item, timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if stop.is_set():
                    return
            q.put(done)
        except BaseException as exc:  # noqa: BLE001 - handed to the consumer
            q.put(exc)

    thread = threading.Thread(target=fill, name="bag-prefetch", daemon=True)
    thread.start()
    while True:
        item = q.get()
        if item is done:
            return
        if isinstance(item, BaseException):
            raise item
        yield item


class Player:
    """Publishers for a bag's topics and the replay loop (see module docstring)."""

    def __init__(self, node, reader: BagReader, topics: Iterable[str] | None = None, *,
                 clock: bool = False):
        from sandswim_ros.topics import msg_class

        self.node = node
        self.reader = reader
        available = reader.topic_info()
        if topics is not None:
            topics = list(topics)
            unknown = [t for t in topics if t not in available]
            if unknown:
                raise BagError(f"{reader.path}: no topic {', '.join(unknown)} in the bag (has "
                               f"{', '.join(available)})")
        explicit = topics is not None
        wanted = [t for t in (topics or available) if not (clock and t == T.CLOCK)]
        self.publishers = {}
        self.skipped: list[str] = []
        for name in wanted:
            info = available[name]
            try:
                cls = msg_class(info.type_name)
            except (ImportError, AttributeError, ValueError):
                if explicit:
                    raise BagError(f"cannot replay {name}: message type {info.type_name} is not "
                                   "installed") from None
                log.warning("not replaying %s: message type %s is not installed", name,
                            info.type_name)
                self.skipped.append(name)
                continue
            qos = playback_qos(info.qos, T.TOPICS[name].qos if name in T.TOPICS else T.RELIABLE)
            if qos.durability.name.lower() == "volatile":
                qos.depth = max(qos.depth, 10)
            # relative: `--ros-args -r __ns:=/robot1` replays a bag into a namespace
            self.publishers[name] = node.create_publisher(cls, T.relative(name), qos)
        self.topics = list(self.publishers)
        self.clock_pub = None
        if clock:
            from rclpy.qos import QoSProfile

            from rosgraph_msgs.msg import Clock

            self.clock_pub = node.create_publisher(Clock, T.relative(T.CLOCK), QoSProfile(depth=1))

    def wait_for_subscribers(self, timeout: float, stop: threading.Event | None = None) -> bool:
        """Wait until every publisher has at least one matched subscription."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and not (stop and stop.is_set()):
            if all(p.get_subscription_count() > 0 for p in self.publishers.values()):
                return True
            time.sleep(0.02)
        missing = [t for t, p in self.publishers.items() if p.get_subscription_count() == 0]
        if missing:
            log.warning("no subscriber for %s after %.1f s: playing anyway", ", ".join(missing),
                        timeout)
        return not missing

    def _publish_clock(self, bag_ns: int) -> None:
        from sandswim_ros.msgconv import clock_msg

        self.clock_pub.publish(clock_msg(bag_ns))

    def play(self, rate: float = 1.0, loop: bool = False, clock_hz: float = 100.0,
             stop: threading.Event | None = None, start_offset_s: float = 0.0) -> PlayStats:
        """Replay until the end (or forever with ``loop``) or until ``stop`` is set."""
        if not rate > 0:
            raise BagError(f"--rate {rate}: must be > 0")
        stop = stop or threading.Event()
        stats = PlayStats()
        start = self.reader.start_ns + int(start_offset_s * 1e9)
        span_ns = max(self.reader.end_ns - start, 0)
        clock_step_ns = int(1e9 / clock_hz) if self.clock_pub is not None else None
        t_wall0 = time.perf_counter()
        loop_offset_ns = 0   # bag time added per loop so time keeps increasing
        wall_base = t_wall0
        while not stop.is_set():
            next_clock = start
            inner = threading.Event()
            for raw in _prefetch(self.reader.raw_messages(self.topics, start_ns=start), inner):
                if stop.is_set():
                    break
                due = wall_base + (raw.log_time_ns - start) / 1e9 / rate
                while (clock_step_ns is not None and next_clock <= raw.log_time_ns
                       and not stop.is_set()):
                    _sleep_until(wall_base + (next_clock - start) / 1e9 / rate, stop)
                    self._publish_clock(next_clock + loop_offset_ns)
                    next_clock += clock_step_ns
                _sleep_until(due, stop)
                stats.max_lateness_s = max(stats.max_lateness_s, time.perf_counter() - due)
                self.publishers[raw.topic].publish(raw.data)
                stats.messages += 1
                stats.bytes += len(raw.data)
                stats.counts[raw.topic] = stats.counts.get(raw.topic, 0) + 1
            inner.set()
            stats.loops += 1
            if not loop or stop.is_set():
                break
            # the next pass starts 1 ms after the end of this one, bag time running on
            wall_base += span_ns / 1e9 / rate + 0.001
            loop_offset_ns += span_ns + 1_000_000
        stats.wall_s = time.perf_counter() - t_wall0
        return stats

    def wait_for_acks(self, timeout: float = 2.0) -> None:
        """Give reliable subscribers time to receive the last messages."""
        from rclpy.duration import Duration

        for pub in self.publishers.values():
            try:
                pub.wait_for_all_acked(Duration(seconds=timeout))
            except Exception:  # noqa: BLE001 - best effort publishers cannot be acked
                pass

    def close(self) -> None:
        for pub in self.publishers.values():
            self.node.destroy_publisher(pub)
        if self.clock_pub is not None:
            self.node.destroy_publisher(self.clock_pub)
