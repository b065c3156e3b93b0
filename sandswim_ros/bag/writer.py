"""rosbag2-compatible MCAP writer (CONTRACT §4): profile ``ros2``, ``ros2msg`` schemas with every
dependency, ``cdr`` channels with ``offered_qos_profiles`` metadata, chunked, zstd by default.

Crash safety: every finished chunk goes straight to the OS (no user-space buffer), and a chunk is
closed when it exceeds ``chunk_size`` bytes *or* holds more than ``chunk_seconds`` of log time, so a
writer killed with SIGKILL loses at most the chunk in progress; ``sandswim bag repair`` rewrites
such a file with its summary and index.

Bulk path: :meth:`BagWriter.write_bulk` queues many fixed- or variable-size CDR messages of a
topic at once; at the next flush/close they are encoded as MCAP records with numpy and cut into
chunks by the same rules, giving the same file as writing them one by one (~2 us of CPU per
message, compression included, against ~11 us). Queued messages are not crash safe until then.
"""
from __future__ import annotations

import functools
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


@functools.lru_cache(maxsize=64)
def _qos_spec_yaml(specs: tuple) -> str:
    return dump_profiles(specs)


def _offered_qos_yaml(profiles) -> str:
    """``offered_qos_profiles`` YAML; cached for the (frozen, hashable) contract QosSpecs, as
    the YAML dump costs milliseconds per topic and every sim-run bag has the same ones."""
    from sandswim_ros.topics import QosSpec

    if all(isinstance(p, QosSpec) for p in profiles):
        return _qos_spec_yaml(tuple(profiles))
    return dump_profiles(profiles)


@dataclass
class _BulkGroup:
    """Messages of one write_bulk call: payloads back to back in ``data`` (uint8)."""
    channel_id: int
    seq: Any
    log: Any
    pub: Any
    data: Any
    sizes: Any


@functools.lru_cache(maxsize=1)
def _message_head():
    """numpy dtype of an MCAP Message record up to its data: opcode u8, record length u64,
    channel id u16, sequence u32, log time u64, publish time u64 (little endian, packed: 31
    bytes; mcap.records.Message.write writes the same fields)."""
    import numpy as np

    return np.dtype([("opcode", "u1"), ("length", "<u8"), ("channel", "<u2"),
                     ("sequence", "<u4"), ("log_time", "<u8"), ("publish_time", "<u8")])


def _chunk_bounds(log, rec_off, rec_len, chunk_size: int, chunk_ns: int, open_bytes: int = 0):
    """``(start, end)`` message ranges of the chunks, cut as the per-message path cuts them:
    mcap.Writer closes a chunk after the record that takes it past ``chunk_size`` bytes (the
    first chunk already holds ``open_bytes`` of Schema/Channel records); BagWriter closes one
    before a message ``chunk_ns`` or more of log time after the first message since its last
    time-triggered close (a size-triggered close does not restart that clock)."""
    import numpy as np

    n = log.size
    rec_end = rec_off + rec_len
    a, t_first, base = 0, log[0], open_bytes
    while a < n:
        if log[a] - t_first >= chunk_ns:   # BagWriter.flush() before message a: clock restarts
            t_first = log[a]
        by_size = int(np.searchsorted(rec_end[a:] - rec_off[a] + base, chunk_size, side="right"))
        by_time = int(np.searchsorted(log[a:], t_first + chunk_ns, side="left"))
        if by_time <= by_size:   # the time rule acts before message a + by_time is added
            b = a + max(by_time, 1)   # (0 only when chunk_seconds <= 0)
            if b < n:
                t_first = log[b]
        else:
            b = min(a + by_size + 1, n)
        yield a, b
        a, base = b, 0


class _PackedMessageIndex:
    """An mcap MessageIndex record whose entries are pre-encoded (u64 log time, u64 offset)."""

    def __init__(self, channel_id: int, entries: bytes):
        self.channel_id = channel_id
        self.entries = entries

    def write(self, stream) -> None:
        from mcap.opcode import Opcode

        stream.start_record(Opcode.MESSAGE_INDEX)
        stream.write2(self.channel_id)
        stream.write4(len(self.entries))
        stream.write(self.entries)
        stream.finish_record()


#: The private parts of ``mcap.writer.Writer`` the fast bulk path uses (mcap 1.2 - 1.6 have them).
_MCAP_PRIVATE = ("_Writer__chunk_builder", "_Writer__statistics", "_Writer__finalize_chunk")


def mcap_internals_available(writer) -> bool:
    """True when ``writer`` (an ``mcap.writer.Writer``) has the private attributes
    :func:`_mcap_add_chunk` fills; else the bulk path falls back to the public ``add_message``
    (same messages and chunks, ~5x slower per message), so a future mcap cannot break it."""
    if not all(hasattr(writer, name) for name in _MCAP_PRIVATE):
        return False
    builder = getattr(writer, "_Writer__chunk_builder")
    stats = getattr(writer, "_Writer__statistics")
    return (builder is not None
            and all(hasattr(builder, a) for a in ("count", "record_writer", "message_indices",
                                                  "num_messages", "message_start_time",
                                                  "message_end_time"))
            and all(hasattr(stats, a) for a in ("channel_message_counts", "message_count",
                                                "message_start_time", "message_end_time")))


def _mcap_open_chunk_bytes(writer) -> int:
    """Bytes (Schema/Channel records) already in ``writer``'s open chunk (see _mcap_add_chunk)."""
    return writer._Writer__chunk_builder.count


def _mcap_add_chunk(writer, records, channel_ids, log_times, offsets) -> None:
    """Put pre-encoded Message records into ``writer``'s open chunk and close it.

    With :func:`_mcap_open_chunk_bytes`, the only code that reaches into ``mcap.writer.Writer``
    internals (mcap 1.x, name-mangled ``_Writer__*``; tests/bags/test_bulk_write.py compares
    the files byte for byte with the per-message path, so a changed mcap shows there): the public API only takes one message at a time. We fill its ChunkBuilder
    (records, time range, per-channel MessageIndex) and Statistics exactly as ``add_message``
    would, then let the Writer finish the chunk itself (compression, CRC, Chunk, MessageIndex
    and ChunkIndex records), so the summary stays the Writer's own. Schema/Channel records
    waiting in the builder go first in this chunk, as they would on the per-message path.
    """
    import numpy as np

    builder = writer._Writer__chunk_builder
    if builder.num_messages:   # callers flush first: the chunk holds no messages yet
        writer._Writer__finalize_chunk()
    stats = writer._Writer__statistics
    base = builder.count
    builder.record_writer.write(memoryview(np.ascontiguousarray(records)))
    lo, hi = int(log_times.min()), int(log_times.max())
    builder.message_start_time, builder.message_end_time = lo, hi
    builder.num_messages += int(log_times.size)
    ids, first = np.unique(channel_ids, return_index=True)
    for cid in ids[np.argsort(first)].tolist():   # in order of first appearance, as mcap does
        mask = channel_ids == cid
        entries = np.empty((int(mask.sum()), 2), dtype="<u8")
        entries[:, 0] = log_times[mask]
        entries[:, 1] = offsets[mask] + base
        builder.message_indices[cid] = _PackedMessageIndex(cid, entries.tobytes())
        stats.channel_message_counts[cid] += int(mask.sum())
    stats.message_start_time = lo if stats.message_count == 0 else min(stats.message_start_time, lo)
    stats.message_end_time = max(stats.message_end_time, hi)
    stats.message_count += int(log_times.size)
    writer._Writer__finalize_chunk()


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
        self._chunk_size = chunk_size
        self._pending: list[_BulkGroup] = []   # write_bulk messages not yet in a chunk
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
        metadata = {"offered_qos_profiles": _offered_qos_yaml(profiles)}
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

    def write_bulk(self, topic: str, type_name: str | None, payloads, log_times_ns,
                   publish_times_ns=None, qos: Any = None) -> int:
        """Queue many already-serialised (exact) CDR messages of one topic at once.

        ``payloads``: an ``(n, size)`` uint8 array (one fixed-size message per row) or a list of
        ``n`` bytes-like objects; ``log_times_ns`` / ``publish_times_ns``: ``n`` integer
        nanoseconds (publish times default to the log times). Sequence numbers continue those of
        the topic. The messages are encoded with numpy and written, merged in log-time order with
        the other queued topics, at the next :meth:`flush` or :meth:`close` (so a crash before
        that loses them; the per-message path is ~100x slower per message). Returns ``n``.
        """
        import numpy as np

        if self._closed:
            raise BagError(f"{self.path}: bag already closed")
        channel = self._channel(topic, type_name, qos)
        log = np.asarray(log_times_ns, dtype=np.int64).reshape(-1)
        n = log.size
        pub = log if publish_times_ns is None else np.asarray(
            publish_times_ns, dtype=np.int64).reshape(-1)
        if pub.size != n:
            raise BagError(f"{topic}: {pub.size} publish times for {n} messages")
        if n and (log.min() < 0 or pub.min() < 0):
            raise BagError(f"{topic}: log/publish times must be >= 0 ns")
        if isinstance(payloads, np.ndarray):
            if payloads.ndim != 2 or payloads.dtype != np.uint8 or payloads.shape[0] != n:
                raise BagError(f"{topic}: payloads must be an (n={n}, size) uint8 array, "
                               f"got {payloads.dtype} {payloads.shape}")
            data = np.ascontiguousarray(payloads).reshape(-1)
            sizes = np.full(n, payloads.shape[1], dtype=np.int64)
        else:
            if len(payloads) != n:
                raise BagError(f"{topic}: {len(payloads)} payloads for {n} log times")
            data = np.frombuffer(b"".join(bytes(p) for p in payloads), dtype=np.uint8)
            sizes = np.fromiter((len(p) for p in payloads), dtype=np.int64, count=n)
        if n == 0:
            return 0
        bad = f"{topic}: not CDR data (bad encapsulation header)"
        if sizes.min() < 4:
            raise BagError(bad)
        heads = data[(np.cumsum(sizes) - sizes)[:, None] + np.arange(2)]  # first 2 bytes each
        if (heads[:, 0] != 0).any() or (heads[:, 1] > 1).any():
            raise BagError(bad)
        first = self._sequence.get(topic, 0)
        self._sequence[topic] = first + n
        seq = (first + np.arange(n, dtype=np.int64)) & 0xFFFFFFFF
        self._pending.append(_BulkGroup(channel.id, seq, log, pub, data, sizes))
        self.message_count += n
        self.bytes_written += int(sizes.sum())
        return n

    def _write_pending(self) -> None:
        """Encode the queued write_bulk messages as MCAP Message records (numpy), merge them in
        log-time order (ties: in the order queued) and hand them to mcap.Writer chunk by chunk,
        closing a chunk on the same size / log-time span rules as the per-message path."""
        import numpy as np

        groups, self._pending = self._pending, []
        if not groups:
            return
        self._mcap.flush()  # close the per-message chunk in progress first
        self._chunk_first_ns = None
        log = np.concatenate([g.log for g in groups])
        order = np.argsort(log, kind="stable")
        log = log[order]
        sizes = np.concatenate([g.sizes for g in groups])
        src = np.cumsum(sizes) - sizes           # where each payload starts in `flat`
        flat = np.concatenate([g.data for g in groups])
        dt = _message_head()
        head = np.zeros(log.size, dtype=dt)
        head["opcode"] = 0x05
        head["length"] = dt.itemsize - 9 + sizes[order]
        head["channel"] = np.concatenate([np.full(g.log.size, g.channel_id) for g in groups])[order]
        head["sequence"] = np.concatenate([g.seq for g in groups])[order]
        head["log_time"] = log
        head["publish_time"] = np.concatenate([g.pub for g in groups])[order]
        rec_len = dt.itemsize + sizes[order]
        rec_off = np.cumsum(rec_len) - rec_len   # record start, in sorted order
        out = np.empty(int(rec_len.sum()), dtype=np.uint8)
        out[rec_off[:, None] + np.arange(dt.itemsize)] = (
            head.view(np.uint8).reshape(-1, dt.itemsize))
        dst = np.empty_like(rec_off)
        dst[order] = rec_off + dt.itemsize  # payload start, in queued order
        out[np.repeat(dst - src, sizes) + np.arange(flat.size)] = flat
        channel_ids = head["channel"]
        if not mcap_internals_available(self._mcap):
            self._write_public(out, head, rec_off, rec_len, dt.itemsize)
            return
        bounds = _chunk_bounds(log, rec_off, rec_len, self._chunk_size, self._chunk_ns,
                               _mcap_open_chunk_bytes(self._mcap))
        for a, b in bounds:
            _mcap_add_chunk(self._mcap, out[rec_off[a]:rec_off[b - 1] + rec_len[b - 1]],
                            channel_ids[a:b], log[a:b], rec_off[a:b] - rec_off[a])
        self._chunk_wall = time.monotonic()

    def _write_public(self, out, head, rec_off, rec_len, head_size: int) -> None:
        """The bulk messages through mcap's public ``add_message``, one by one, with the chunk
        cuts of the fast path (``flush`` between chunks; mcap cuts by size itself)."""
        bounds = _chunk_bounds(head["log_time"].astype("int64"), rec_off, rec_len,
                               self._chunk_size, self._chunk_ns, 0)
        for a, b in bounds:
            for i in range(a, b):
                start = int(rec_off[i]) + head_size
                self._mcap.add_message(
                    channel_id=int(head["channel"][i]), log_time=int(head["log_time"][i]),
                    data=bytes(out[start:int(rec_off[i] + rec_len[i])]),
                    publish_time=int(head["publish_time"][i]), sequence=int(head["sequence"][i]))
            self._mcap.flush()
        self._chunk_wall = time.monotonic()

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
            self._write_pending()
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
            self._write_pending()
            self._mcap.finish()
        finally:
            self._closed = True
            self._file.close()

    @property
    def topics(self) -> dict[str, str]:
        return {t: c.type_name for t, c in self._channels.items()}

    @property
    def file_bytes(self) -> int:
        """Bytes handed to the OS so far (the file's size on disk, without the open chunk)."""
        return self._file.tell()

    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
