"""Read rosbag2 MCAP files (ours, ``ros2 bag``'s, ``rosbags``'): topics, raw CDR, decoded messages.

No rclpy context is needed: decoding uses ``rclpy.serialization.deserialize_message`` (type
support only). Damaged files give one-line :class:`BagError` subclasses:

* zero-length, garbage or non-MCAP file -> :class:`BagFormatError`;
* MCAP whose writer was killed before closing it (no footer) -> :class:`BagTruncatedError`
  (``sandswim bag repair`` recovers its completed chunks);
* corrupt chunk or summary -> :class:`BagFormatError` naming the offset.
"""
from __future__ import annotations

import io
import os
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Iterator, NamedTuple

from .errors import BagError, BagFormatError, BagTopicError, BagTruncatedError
from .qos import load_profiles
from .schema import full_type

MAGIC = b"\x89MCAP0\r\n"
FOOTER_LEN = 1 + 8 + 8 + 8 + 4  # opcode, length, summary_start, summary_offset_start, crc


class RawMessage(NamedTuple):
    """One recorded message, undecoded. Times in integer ns."""

    topic: str
    type_name: str
    data: bytes
    log_time_ns: int
    publish_time_ns: int


@dataclass
class TopicInfo:
    """A topic (channel) of a bag: type, count, QoS profiles offered, schema text."""

    name: str
    type_name: str
    count: int
    qos: list[dict[str, Any]] = field(default_factory=list)
    definition: str = ""
    encoding: str = "cdr"
    channel_ids: list[int] = field(default_factory=list)


def _read_errors():
    """Exception types the mcap library and its decompressors raise on damaged data."""
    from mcap.exceptions import McapError
    from mcap.stream_reader import CRCValidationError

    # OSError: a corrupt index can point a seek before the file start (EINVAL)
    errors: list[type] = [McapError, CRCValidationError, struct.error, EOFError, ValueError,
                          KeyError, IndexError, MemoryError, UnicodeDecodeError, OSError,
                          OverflowError]
    try:
        import zstandard

        errors.append(zstandard.ZstdError)
    except ImportError:  # pragma: no cover - zstandard comes with mcap
        pass
    try:
        import lz4.frame  # noqa: F401

        errors.append(RuntimeError)  # lz4 raises RuntimeError on corrupt frames
    except ImportError:  # pragma: no cover
        pass
    return tuple(errors)


def resolve_bag_path(path: str | os.PathLike) -> Path:
    """A ``.mcap`` file, or a rosbag2 directory holding exactly one ``.mcap`` file."""
    p = Path(path)
    if p.is_dir():
        files = sorted(p.glob("*.mcap"))
        if len(files) != 1:
            found = ", ".join(f.name for f in files) or "none"
            raise BagFormatError(f"{p}: a bag directory must hold exactly one .mcap file "
                                 f"(found {found})")
        return files[0]
    if not p.exists():
        raise BagError(f"{p}: no such file")
    if p.suffix == ".db3":
        raise BagFormatError(f"{p}: SQLite rosbag2 files are not supported, only MCAP "
                             "(convert with `ros2 bag convert` or `rosbags-convert`)")
    return p


def check_file(path: Path) -> tuple[bool, int]:
    """Check magic and footer; returns (has_footer, size). Raises BagFormatError for non-MCAP."""
    size = path.stat().st_size
    if size == 0:
        raise BagFormatError(f"{path}: empty file (0 bytes), not an MCAP bag")
    with open(path, "rb") as f:
        head = f.read(len(MAGIC))
        if head != MAGIC:
            if len(head) < len(MAGIC) and MAGIC.startswith(head):
                raise BagTruncatedError(f"{path}: truncated MCAP file ({size} bytes, no data)")
            raise BagFormatError(f"{path}: not an MCAP file (starts with {head[:8]!r}, expected "
                                 f"the MCAP magic {MAGIC!r})")
        if size < 2 * len(MAGIC) + FOOTER_LEN:
            return False, size
        f.seek(size - len(MAGIC) - FOOTER_LEN)
        tail = f.read(FOOTER_LEN + len(MAGIC))
        has_footer = tail[-len(MAGIC):] == MAGIC and tail[0] == 0x02
        if has_footer:
            _check_summary_crc(f, path, size, tail)
    return has_footer, size


def _check_summary_crc(f, path, size: int, footer: bytes) -> None:
    """The footer's CRC-32 of the summary section (MCAP spec), which the mcap library does not
    check: a flipped bit in a chunk index would otherwise reorder or misplace messages
    silently."""
    import zlib

    summary_start, _offsets, crc = struct.unpack_from("<QQI", footer, 9)
    if summary_start == 0 or crc == 0:     # no summary, or the writer left the CRC out
        return
    end = size - len(MAGIC) - FOOTER_LEN + 1 + 8 + 8 + 8   # through summary_offset_start
    if not len(MAGIC) <= summary_start <= end:
        raise BagFormatError(f"{path}: damaged MCAP footer (summary start {summary_start} outside "
                             f"the file); try `sandswim bag repair {path}`")
    f.seek(summary_start)
    if zlib.crc32(f.read(end - summary_start)) != crc:
        raise BagFormatError(f"{path}: damaged MCAP summary (CRC mismatch); try "
                             f"`sandswim bag repair {path}`")


class BagReader:
    """Read a rosbag2-compatible MCAP bag.

    ``BagReader(path).topics()`` -> ``{name: (type, count)}``; ``messages(topics)`` yields
    ``(topic, msg, log_time_ns)`` with decoded rclpy messages in log-time order;
    ``raw_messages(topics)`` yields :class:`RawMessage` (CDR bytes, both times).
    """

    def __init__(self, path: str | os.PathLike):
        self.path = resolve_bag_path(path)
        has_footer, self.size = check_file(self.path)
        if not has_footer:
            raise BagTruncatedError(
                f"{self.path}: truncated MCAP file ({self.size} bytes, no footer/summary: the "
                f"recorder stopped without closing it); recover it with "
                f"`sandswim bag repair {self.path}`")
        self._errors = _read_errors()
        self._stream = open(self.path, "rb")
        self.profile = ""
        self.library = ""
        try:
            from mcap.reader import SeekingReader

            self._reader = SeekingReader(self._stream, validate_crcs=True)
            header = self._reader.get_header()
            self.profile, self.library = header.profile, header.library
            self._summary = self._reader.get_summary()
        except self._errors as exc:
            self.close()
            raise BagFormatError(f"{self.path}: damaged MCAP header or summary ({exc}); try "
                                 f"`sandswim bag repair {self.path}`") from None
        self._topics = self._load_topics()

    # -- metadata ------------------------------------------------------------------------------
    def _load_topics(self) -> dict[str, TopicInfo]:
        summary = self._summary
        if summary is None:  # complete but unindexed file: one linear pass
            return self._scan_topics()
        stats = summary.statistics
        counts = dict(stats.channel_message_counts) if stats is not None else None
        if counts is None:
            return self._scan_topics()
        self.start_ns = int(stats.message_start_time) if stats.message_count else 0
        self.end_ns = int(stats.message_end_time) if stats.message_count else 0
        self.message_count = int(stats.message_count)
        self.chunk_count = int(stats.chunk_count)
        topics: dict[str, TopicInfo] = {}
        for ch in summary.channels.values():
            schema = summary.schemas.get(ch.schema_id)
            self._add_channel(topics, ch, schema, counts.get(ch.id, 0))
        return topics

    @staticmethod
    def _add_channel(topics: dict, ch, schema, count: int) -> None:
        type_name = full_type(schema.name) if schema is not None and schema.name else "unknown"
        info = topics.get(ch.topic)
        if info is None:
            info = topics[ch.topic] = TopicInfo(
                name=ch.topic, type_name=type_name, count=0,
                definition=schema.data.decode("utf-8", "replace") if schema is not None else "",
                encoding=ch.message_encoding)
        info.count += count
        info.channel_ids.append(ch.id)
        info.qos.extend(load_profiles(ch.metadata.get("offered_qos_profiles", "")))

    def _scan_topics(self) -> dict[str, TopicInfo]:
        topics: dict[str, TopicInfo] = {}
        counts: dict[int, int] = {}
        channels: dict[int, Any] = {}
        schemas: dict[int, Any] = {}
        start = end = None
        n = 0
        for schema, channel, message in self._iter(None):
            channels[channel.id] = channel
            if schema is not None:
                schemas[channel.schema_id] = schema
            counts[channel.id] = counts.get(channel.id, 0) + 1
            start = message.log_time if start is None else min(start, message.log_time)
            end = message.log_time if end is None else max(end, message.log_time)
            n += 1
        for cid, ch in channels.items():
            self._add_channel(topics, ch, schemas.get(ch.schema_id), counts[cid])
        self.start_ns, self.end_ns, self.message_count = start or 0, end or 0, n
        self.chunk_count = 0
        return topics

    def topics(self) -> dict[str, tuple[str, int]]:
        """``{topic: (type "pkg/msg/Type", message count)}``."""
        return {name: (t.type_name, t.count) for name, t in self._topics.items()}

    def topic_info(self, topic: str | None = None):
        """:class:`TopicInfo` of one topic (or a dict of all)."""
        if topic is None:
            return dict(self._topics)
        try:
            return self._topics[topic]
        except KeyError:
            raise BagTopicError(f"{self.path}: no topic {topic} (has {', '.join(self._topics)})") \
                from None

    def qos(self, topic: str) -> list[dict[str, Any]]:
        """The QoS profiles offered by ``topic``'s recorded publishers (rosbag2 dicts)."""
        return self.topic_info(topic).qos

    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.start_ns) / 1e9 if self.message_count else 0.0

    # -- messages ------------------------------------------------------------------------------
    def _iter(self, topics, start_ns=None, end_ns=None):
        try:
            yield from self._reader.iter_messages(
                topics=topics, starting_at=start_ns, ending_before=end_ns, log_time_order=True)
        except self._errors as exc:
            raise BagFormatError(f"{self.path}: damaged MCAP data ({type(exc).__name__}: {exc}); "
                                 f"try `sandswim bag repair {self.path}`") from None

    def raw_messages(self, topics: Iterable[str] | str | None = None,
                     start_ns: int | None = None, end_ns: int | None = None
                     ) -> Iterator[RawMessage]:
        """Messages as :class:`RawMessage` in log-time order (optionally topics / [start, end))."""
        topics = self._check_topics(topics)
        if topics == []:
            return  # none of the requested topics is in the bag
        for schema, channel, message in self._iter(topics, start_ns, end_ns):
            if channel.message_encoding != "cdr":
                continue
            type_name = full_type(schema.name) if schema is not None else "unknown"
            yield RawMessage(channel.topic, type_name, message.data, int(message.log_time),
                             int(message.publish_time))

    def messages(self, topics: Iterable[str] | str | None = None,
                 start_ns: int | None = None, end_ns: int | None = None
                 ) -> Iterator[tuple[str, Any, int]]:
        """``(topic, rclpy message, log_time_ns)`` in log-time order."""
        from rclpy.serialization import deserialize_message

        classes: dict[str, Any] = {}
        for raw in self.raw_messages(topics, start_ns, end_ns):
            cls = classes.get(raw.type_name)
            if cls is None:
                cls = classes[raw.type_name] = _message_class(raw.type_name)
            try:
                msg = deserialize_message(raw.data, cls)
            except Exception as exc:  # noqa: BLE001 - rclpy raises a bare RuntimeError-ish
                raise BagFormatError(f"{self.path}: cannot decode a {raw.type_name} message on "
                                     f"{raw.topic} at {raw.log_time_ns} ns ({exc})") from None
            yield raw.topic, msg, raw.log_time_ns

    def _check_topics(self, topics) -> list[str] | None:
        if topics is None:
            return None
        topics = [topics] if isinstance(topics, str) else list(topics)
        return [t for t in topics if t in self._topics]

    # -- lifecycle -----------------------------------------------------------------------------
    def close(self) -> None:
        stream = getattr(self, "_stream", None)
        if stream is not None:
            stream.close()
            self._stream = None

    def __enter__(self) -> "BagReader":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):
        self.close()


def _message_class(type_name: str):
    from sandswim_ros.topics import msg_class

    try:
        return msg_class(full_type(type_name))
    except (ImportError, AttributeError, ValueError):
        raise BagError(f"message type {type_name} is not installed here (no Python message "
                       "package); read it with raw_messages()") from None
