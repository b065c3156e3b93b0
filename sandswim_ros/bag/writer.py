"""rosbag2-compatible MCAP writer (CONTRACT §4): profile ``ros2``, ``ros2msg`` schemas with every
dependency, ``cdr`` channels with ``offered_qos_profiles`` metadata, chunked, zstd by default.

Crash safety: every finished chunk goes straight to the OS (no user-space buffer), and a chunk is
closed when it exceeds ``chunk_size`` bytes *or* holds more than ``chunk_seconds`` of log time, so a
writer killed with SIGKILL loses at most the chunk in progress; ``sandswim bag repair`` rewrites
such a file with its summary and index.
"""
from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .errors import BagError
from .qos import dump_profiles
from .schema import exact_cdr, full_type, message_definition, type_hash

LIBRARY = "sandswim.bag"
COMPRESSIONS = ("zstd", "lz4", "none")


class _DirectFile:
    """Unbuffered binary file for mcap.Writer: each write goes to the OS at once (crash safety).

    mcap.Writer already assembles whole records (a chunk, its message indexes) before writing, so
    skipping Python's buffer costs few system calls.
    """

    def __init__(self, path: Path):
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self._pos = 0

    def write(self, data) -> int:
        view = memoryview(data).cast("B")
        total = len(view)
        while view:
            n = os.write(self._fd, view)
            view = view[n:]
        self._pos += total
        return total

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        pass

    def fsync(self) -> None:
        os.fsync(self._fd)

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1


@dataclass
class _Channel:
    id: int
    type_name: str


def _type_of(msg) -> str:
    """``pkg/msg/Type`` of an rclpy message object."""
    module = type(msg).__module__.split(".")  # e.g. sensor_msgs.msg._joint_state
    if len(module) < 2:
        raise BagError(f"cannot tell the ROS type of {type(msg).__name__}; pass type_name=")
    return f"{module[0]}/{module[1]}/{type(msg).__name__}"


def _header_stamp_ns(msg) -> int | None:
    header = getattr(msg, "header", None)
    stamp = getattr(header, "stamp", None)
    if stamp is None:
        return None
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


class BagWriter:
    """Write a rosbag2-compatible MCAP file.

    ``with BagWriter(path) as w: w.write(topic, msg, log_time_ns)``. Types and QoS of contract
    topics come from :data:`sandswim_ros.topics.TOPICS`; other topics take ``type_name=`` (or the
    message's own type) and ``qos=`` (a QosSpec, rclpy QoSProfile, dict, or a list of them for
    several publishers). Times are integer nanoseconds.

    Args:
        path: output ``.mcap`` file (overwritten).
        chunk_size: bytes of uncompressed records per chunk (default 1 MiB).
        chunk_seconds: close a chunk once it spans this much log time (s), bounding crash loss.
        compression: ``zstd`` (default), ``lz4`` or ``none``.

    Not thread-safe: write from one thread (the recorder funnels its callbacks into a writer
    thread through a queue).
    """

    def __init__(self, path: str | os.PathLike, *, chunk_size: int = 1 << 20,
                 chunk_seconds: float = 1.0, compression: str = "zstd"):
        from mcap.writer import CompressionType, Writer

        if compression not in COMPRESSIONS:
            raise BagError(f"compression {compression!r}: must be one of {', '.join(COMPRESSIONS)}")
        self.path = Path(path)
        if self.path.parent and not self.path.parent.exists():
            raise BagError(f"cannot write {self.path}: directory {self.path.parent} does not exist")
        try:
            self._file = _DirectFile(self.path)
        except OSError as exc:
            raise BagError(f"cannot write {self.path}: {exc.strerror}") from None
        kind = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                "none": CompressionType.NONE}[compression]
        self._mcap = Writer(self._file, chunk_size=chunk_size, compression=kind)
        self._mcap.start(profile="ros2", library=LIBRARY)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, _Channel] = {}
        self._chunk_ns = int(chunk_seconds * 1e9)
        self._chunk_first_ns: int | None = None
        self._chunk_wall = time.monotonic()
        self._chunk_wall_s = chunk_seconds
        self._sequence: dict[str, int] = {}
        self._class_types: dict[type, str] = {}
        self.message_count = 0
        self.bytes_written = 0
        self._closed = False

    # -- channels ------------------------------------------------------------------------------
    def add_topic(self, topic: str, type_name: str | None = None, qos: Any = None) -> int:
        """Register ``topic`` (done automatically by the first write); returns its channel id."""
        from sandswim_ros.topics import RELIABLE, TOPICS

        known = TOPICS.get(topic)
        if type_name is None:
            if known is None:
                raise BagError(f"topic {topic}: not a contract topic, pass type_name=")
            type_name = known.type
        type_name = full_type(type_name)
        existing = self._channels.get(topic)
        if existing is not None:
            if existing.type_name != type_name:
                raise BagError(f"topic {topic} is {existing.type_name} in this bag, not {type_name}")
            return existing.id
        if qos is None:
            qos = known.qos if known is not None and known.type == type_name else RELIABLE
        profiles = qos if isinstance(qos, (list, tuple)) else [qos]
        schema_id = self._schemas.get(type_name)
        if schema_id is None:
            schema_id = self._mcap.register_schema(
                name=type_name, encoding="ros2msg",
                data=message_definition(type_name).encode("utf-8"))
            self._schemas[type_name] = schema_id
        metadata = {"offered_qos_profiles": dump_profiles(profiles)}
        digest = type_hash(type_name)
        if digest:
            metadata["topic_type_hash"] = digest
        channel_id = self._mcap.register_channel(
            topic=topic, message_encoding="cdr", schema_id=schema_id, metadata=metadata)
        self._channels[topic] = _Channel(channel_id, type_name)
        return channel_id

    # -- messages ------------------------------------------------------------------------------
    def write(self, topic: str, msg, log_time_ns: int, publish_time_ns: int | None = None, *,
              type_name: str | None = None, qos: Any = None) -> None:
        """Serialise an rclpy message and write it (exact CDR length).

        ``publish_time_ns`` defaults to the message's ``header.stamp`` when it has one, else to
        ``log_time_ns``.
        """
        from rclpy.serialization import serialize_message

        from sandswim_ros.topics import TOPICS

        actual = self._class_types.get(type(msg))
        if actual is None:
            actual = self._class_types[type(msg)] = _type_of(msg)
        if type_name is None and topic not in TOPICS and topic not in self._channels:
            type_name = actual
        channel = self._channel(topic, type_name, qos)
        if channel.type_name != actual:
            raise BagError(f"topic {topic} is {channel.type_name} in this bag; got a {actual}")
        data = exact_cdr(serialize_message(msg), channel.type_name)
        if publish_time_ns is None:
            publish_time_ns = _header_stamp_ns(msg)
        self._add(topic, channel, data, log_time_ns, publish_time_ns)

    def write_raw(self, topic: str, type_name: str, cdr_bytes, log_time_ns: int,
                  qos: Any = None, publish_time_ns: int | None = None, *,
                  exact: bool = False) -> None:
        """Write already-serialised CDR (e.g. from a ``raw=True`` subscription).

        ``exact=True`` trims the buffer to its exact CDR length (use it for buffers from
        ``rclpy.serialization.serialize_message``); DDS-received buffers are already exact.
        """
        channel = self._channel(topic, type_name, qos)
        data = exact_cdr(cdr_bytes, channel.type_name) if exact else cdr_bytes
        if len(data) < 4 or data[0] != 0 or data[1] not in (0, 1):
            raise BagError(f"{topic}: not CDR data (bad encapsulation header)")
        self._add(topic, channel, data, log_time_ns, publish_time_ns)

    def _channel(self, topic: str, type_name: str | None, qos: Any) -> _Channel:
        channel = self._channels.get(topic)
        if channel is None or (type_name is not None and full_type(type_name) != channel.type_name):
            self.add_topic(topic, type_name, qos)
            channel = self._channels[topic]
        return channel

    def _add(self, topic: str, channel: _Channel, data, log_time_ns: int,
             publish_time_ns: int | None) -> None:
        if self._closed:
            raise BagError(f"{self.path}: bag already closed")
        log_time_ns = int(log_time_ns)
        if log_time_ns < 0:
            raise BagError(f"{topic}: log time {log_time_ns} ns is negative")
        # a chunk spans less than chunk_seconds of log time: close it before this message
        if self._chunk_first_ns is not None and abs(log_time_ns - self._chunk_first_ns) >= self._chunk_ns:
            self.flush()
        seq = self._sequence.get(topic, 0)
        self._sequence[topic] = seq + 1
        self._mcap.add_message(
            channel_id=channel.id, log_time=log_time_ns, data=bytes(data),
            publish_time=int(log_time_ns if publish_time_ns is None else publish_time_ns),
            sequence=seq & 0xFFFFFFFF)
        self.message_count += 1
        self.bytes_written += len(data)
        if self._chunk_first_ns is None:
            self._chunk_first_ns = log_time_ns

    # -- lifecycle -----------------------------------------------------------------------------
    def flush(self) -> None:
        """Close the chunk in progress and hand it to the OS (survives a SIGKILL of this process)."""
        if not self._closed:
            self._mcap.flush()
            self._chunk_first_ns = None
            self._chunk_wall = time.monotonic()

    def flush_if_stale(self) -> None:
        """Flush when the open chunk is older than ``chunk_seconds`` of wall time (call on a timer)."""
        if self._chunk_first_ns is not None and time.monotonic() - self._chunk_wall > self._chunk_wall_s:
            self.flush()

    def close(self) -> None:
        """Write the last chunk, the summary and the footer."""
        if self._closed:
            return
        try:
            self._mcap.finish()
        finally:
            self._closed = True
            self._file.close()

    @property
    def topics(self) -> dict[str, str]:
        return {t: c.type_name for t, c in self._channels.items()}

    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
