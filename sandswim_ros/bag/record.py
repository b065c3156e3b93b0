"""Live recording of ROS topics into a rosbag2 MCAP file (the core of ``sandswim record``).

* Raw subscriptions (``raw=True``): messages are stored as received, never decoded.
* QoS: each topic is subscribed with a profile compatible with every discovered publisher
  (reliable / transient-local only if all of them offer it, so the latched run config is
  received even when it was published before the recorder started); the publishers' offered
  profiles go into the channel's ``offered_qos_profiles`` so playback can offer the same.
* Times: log time = reception time (DDS receive timestamp, system clock, ns); publish time = the
  message's ``header.stamp`` when its type starts with one (or a ``builtin_interfaces/Time``, as
  ``/clock`` does), else the publisher's source timestamp.
* Throughput: the executor callback only queues the bytes; a writer thread serialises and
  compresses chunks, so camera-rate images do not stall reception.
* Namespace: a recorder started in a namespace (``--ros-args -r __ns:=/robot1``, ``sandswim run
  --namespace robot1 --record``) records that robot's graph only, under the contract names
  (``/robot1/joint_commands`` is stored as ``/joint_commands``), so the bag reads like any
  other run.
* Crash safety: chunks close after ``chunk_seconds`` (default 0.5 s) of data or wall time and go
  straight to the OS; SIGKILL loses at most that last chunk (``sandswim bag repair`` restores the
  index). SIGINT / SIGTERM close the file cleanly.
"""
from __future__ import annotations

import logging
import queue
import struct
import threading
import time
from dataclasses import dataclass, field
from typing import Iterable

from .qos import playback_qos, profile_dict
from .schema import message_definition
from .writer import BagWriter

log = logging.getLogger(__name__)

#: Topics every node creates; recording them is noise (ros2 bag record -a also skips hidden ones).
DEFAULT_EXCLUDE = ("/rosout", "/parameter_events")
_STOP = object()


def stamp_offset(type_name: str) -> bool:
    """True if the CDR of ``type_name`` starts with a Time (``std_msgs/Header`` or a bare Time)."""
    try:
        text = message_definition(type_name)
    except Exception:  # noqa: BLE001 - unknown type: no stamp
        return False
    for line in text.split("\n"):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        first_type = line.split()[0]
        return first_type in ("std_msgs/Header", "Header", "builtin_interfaces/Time",
                              "builtin_interfaces/msg/Time")
    return False


def header_stamp_ns(data: bytes) -> int | None:
    """``sec``/``nanosec`` at the start of a CDR payload (after the 4-byte encapsulation)."""
    if len(data) < 12:
        return None
    fmt = "<iI" if data[1] else ">iI"
    sec, nsec = struct.unpack_from(fmt, data, 4)
    ns = sec * 1_000_000_000 + nsec
    return ns if ns >= 0 else None


def _info_get(info, key: str) -> int:
    if info is None:
        return 0
    if isinstance(info, dict):
        return int(info.get(key, 0) or 0)
    return int(getattr(info, key, 0) or 0)


@dataclass
class TopicStats:
    type_name: str
    count: int = 0
    bytes: int = 0


@dataclass
class RecorderStats:
    topics: dict[str, TopicStats] = field(default_factory=dict)
    queued_max: int = 0

    @property
    def messages(self) -> int:
        return sum(t.count for t in self.topics.values())

    @property
    def bytes(self) -> int:
        return sum(t.bytes for t in self.topics.values())


class Recorder:
    """Subscribe to topics on ``node`` and write them to ``writer`` (see module docstring).

    Args:
        node: an rclpy node (spun by the caller's executor).
        writer: an open :class:`BagWriter` (closed by :meth:`close`).
        topics: topic names to record; None records every topic discovered (minus ``exclude``).
        exclude: topic names never recorded when ``topics`` is None.
        discovery_period: seconds between graph checks for new publishers.
    """

    def __init__(self, node, writer: BagWriter, topics: Iterable[str] | None = None,
                 exclude: Iterable[str] = DEFAULT_EXCLUDE, discovery_period: float = 0.2):
        self.node = node
        self.writer = writer
        ns = node.get_namespace()
        self.namespace = "" if ns == "/" else ns.rstrip("/")
        self.wanted = None if topics is None else [self._resolve(t) for t in topics]
        self.exclude = set(exclude)
        self.stats = RecorderStats()
        self._subs: dict[str, object] = {}
        self._stamped: dict[str, bool] = {}
        self._types: dict[str, str] = {}
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._write_loop, name="bag-writer", daemon=True)
        self._thread.start()
        self._timer = node.create_timer(discovery_period, self._tick)
        self._closed = False
        self.discover()

    def _resolve(self, topic: str) -> str:
        """The graph name of a topic to record (contract names are moved into the namespace)."""
        return self.namespace + "/" + topic.lstrip("/")

    def stored_name(self, graph_name: str) -> str:
        """The name in the bag: the graph name without the recorder's namespace."""
        if self.namespace and graph_name.startswith(self.namespace + "/"):
            return graph_name[len(self.namespace):]
        return graph_name

    # -- discovery -----------------------------------------------------------------------------
    def _tick(self) -> None:
        self.discover()
        self._queue.put(None)  # lets the writer thread flush a stale chunk

    def discover(self) -> None:
        """Subscribe to any new topic that has a publisher now."""
        for name, types in self.node.get_topic_names_and_types():
            if name in self._subs:
                continue
            if self.wanted is not None and name not in self.wanted:
                continue
            if self.wanted is None and (name in self.exclude or "/_" in name):
                continue
            if self.namespace and not name.startswith(self.namespace + "/"):
                continue  # another graph's topic
            if not types:
                continue
            infos = self.node.get_publishers_info_by_topic(name)
            if not infos:
                continue
            type_name = types[0]
            if len(types) > 1:
                log.warning("topic %s has several types %s: recording %s", name, types, type_name)
            self._subscribe(name, type_name, [i.qos_profile for i in infos])

    def _subscribe(self, topic: str, type_name: str, offered) -> None:
        from sandswim_ros.topics import msg_class

        try:
            cls = msg_class(type_name)
        except (ImportError, AttributeError, ValueError):
            log.warning("cannot record %s: message type %s is not installed", topic, type_name)
            self._subs[topic] = None
            return
        profiles = [profile_dict(q) for q in offered]
        sub_qos = playback_qos(profiles)
        sub_qos.depth = max(sub_qos.depth, 100)  # absorb bursts (the callback only queues)
        # the writer is not thread-safe: channels are added by the writer thread, in order
        self._queue.put(("add", self.stored_name(topic), type_name, profiles))
        self._types[topic] = type_name
        self._stamped[topic] = stamp_offset(type_name)
        self.stats.topics[topic] = TopicStats(type_name)

        def callback(data, info, topic=topic):
            self._on_message(topic, data, info)

        self._subs[topic] = self.node.create_subscription(cls, topic, callback, sub_qos, raw=True)
        log.info("recording %s [%s] (%s, %s)", topic, type_name,
                 profiles[0]["reliability"] if profiles else "?",
                 profiles[0]["durability"] if profiles else "?")

    @property
    def subscribed(self) -> list[str]:
        return [t for t, s in self._subs.items() if s is not None]

    # -- messages ------------------------------------------------------------------------------
    def _on_message(self, topic: str, data: bytes, info) -> None:
        received = _info_get(info, "received_timestamp") or time.time_ns()
        publish = header_stamp_ns(data) if self._stamped.get(topic) else None
        if publish is None:
            publish = _info_get(info, "source_timestamp") or received
        self._queue.put(("msg", topic, data, received, publish))
        self.stats.queued_max = max(self.stats.queued_max, self._queue.qsize())
        stats = self.stats.topics[topic]
        stats.count += 1
        stats.bytes += len(data)

    def _write_loop(self) -> None:
        try:
            while True:
                item = self._queue.get()
                if item is _STOP:
                    return
                if item is None:
                    pass
                elif item[0] == "msg":
                    _, topic, data, received, publish = item
                    self.writer.write_raw(self.stored_name(topic), self._types[topic], data,
                                          received, publish_time_ns=publish)
                else:
                    _, topic, type_name, profiles = item
                    self.writer.add_topic(topic, type_name, profiles)
                self.writer.flush_if_stale()
        except BaseException as exc:  # noqa: BLE001 - reported by close()
            self._error = exc
            log.error("bag writer failed: %s", exc)

    def close(self) -> None:
        """Stop subscribing, write what is queued, close the bag."""
        if self._closed:
            return
        self._closed = True
        self._timer.cancel()
        for sub in self._subs.values():
            if sub is not None:
                self.node.destroy_subscription(sub)
        self._queue.put(_STOP)
        self._thread.join()
        self.writer.close()
        if self._error is not None:
            raise self._error


def record(path, topics: Iterable[str] | None = None, *, duration: float | None = None,
           context=None, chunk_seconds: float = 0.5, compression: str = "zstd",
           stop: threading.Event | None = None, on_start=None, node_name: str = "sandswim_recorder",
           on_status=None, status_period: float = 10.0, max_bytes: int = 0,
           max_duration_s: float = 0.0) -> RecorderStats:
    """Record ``topics`` (None: all) to ``path`` until ``stop`` is set, ``duration`` s pass or
    KeyboardInterrupt. Uses ``context`` (an initialised rclpy Context) or the default one.
    ``on_status(stats, elapsed_s)`` is called every ``status_period`` s (progress lines).
    ``max_bytes`` / ``max_duration_s`` (either > 0): ``path`` is a rosbag2 directory of files
    split at those limits (:class:`sandswim_ros.bag.split.SplitBagWriter`)."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    stop = stop or threading.Event()
    node = rclpy.create_node(node_name, context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    if max_bytes or max_duration_s:
        from .split import SplitBagWriter

        writer = SplitBagWriter(path, max_bytes=max_bytes, max_duration_s=max_duration_s,
                                chunk_seconds=chunk_seconds, compression=compression)
    else:
        writer = BagWriter(path, chunk_seconds=chunk_seconds, compression=compression)
    recorder = Recorder(node, writer, topics)
    if on_start is not None:
        on_start(recorder)
    t_start = time.monotonic()
    deadline = None if duration is None else t_start + duration
    next_status = t_start + status_period
    try:
        while not stop.is_set() and (deadline is None or time.monotonic() < deadline):
            executor.spin_once(timeout_sec=0.05)
            if on_status is not None and time.monotonic() >= next_status:
                next_status += status_period
                on_status(recorder.stats, time.monotonic() - t_start)
    except KeyboardInterrupt:
        pass
    finally:
        recorder.close()
        executor.remove_node(node)
        node.destroy_node()
    return recorder.stats
