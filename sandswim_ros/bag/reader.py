"""Read rosbag2 MCAP bags (ours, ``ros2 bag``'s, ``rosbags``'): topics, raw CDR, decoded messages.

A bag is a single ``.mcap`` file or a rosbag2 directory: ``metadata.yaml`` plus one or more
``.mcap`` files (``ros2 bag record --max-bag-size`` / ``--max-bag-duration`` splits, in the
order ``relative_file_paths`` lists them; without ``metadata.yaml``, every ``.mcap`` of the
directory in natural name order). The files are read as one timeline: topics and counts summed,
messages merged in log-time order.

Decoding needs no ROS: messages are decoded with the ``rosbags`` type store (Jazzy types, and
any other type from the bag's own ``ros2msg`` schema), so ``diagnose``, ``track --bag``,
``bag info`` and ``load_run`` work without the ROS wheels. Decoded messages have the ROS field
names (``msg.header.stamp.sec``, ``msg.position``; arrays of numbers are numpy arrays).

Damaged files give one-line :class:`BagError` subclasses:

* zero-length, garbage or non-MCAP file -> :class:`BagFormatError`;
* MCAP whose writer was killed before closing it (no footer) -> :class:`BagTruncatedError`
  (``sandswim bag repair`` recovers its completed chunks);
* corrupt chunk or summary -> :class:`BagFormatError` naming the offset;
* a ``metadata.yaml`` that is not rosbag2 metadata, or lists files that are missing ->
  :class:`BagFormatError`.
"""
from __future__ import annotations

import heapq
import os
import re
import struct
from dataclasses import dataclass, field
from pathlib import Path, PurePath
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


def _natural_key(path: Path):
    """``bag_2.mcap`` before ``bag_10.mcap``."""
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", path.name)]


def bag_metadata(directory: Path) -> dict | None:
    """The ``rosbag2_bagfile_information`` of ``directory/metadata.yaml`` (None if absent)."""
    import yaml

    meta = directory / "metadata.yaml"
    if not meta.is_file():
        return None
    try:
        info = yaml.safe_load(meta.read_bytes().decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise BagFormatError(f"{meta}: not a rosbag2 metadata file (byte {exc.start} is not "
                             "UTF-8 text)") from None
    except yaml.YAMLError as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise BagFormatError(f"{meta}: malformed YAML ({first})") from None
    except OSError as exc:
        raise BagError(f"{meta}: cannot read ({exc.strerror or exc})") from None
    info = info.get("rosbag2_bagfile_information") if isinstance(info, dict) else None
    if not isinstance(info, dict):
        raise BagFormatError(f"{meta}: not rosbag2 metadata (no rosbag2_bagfile_information)")
    return info


def resolve_bag_files(path: str | os.PathLike) -> list[Path]:
    """The ``.mcap`` files of a bag, in timeline order: ``[path]`` for a file; for a rosbag2
    directory those ``metadata.yaml`` lists, else every ``.mcap`` in natural name order."""
    p = Path(path)
    if not p.is_dir():
        return [resolve_bag_path(p)]
    info = bag_metadata(p)
    if info is not None:
        storage = str(info.get("storage_identifier", "mcap"))
        if storage != "mcap":
            raise BagFormatError(f"{p}: a {storage} rosbag2 bag; only MCAP storage is supported "
                                 "(convert with `ros2 bag convert` or `rosbags-convert`)")
        if str(info.get("compression_mode", "") or "").lower() == "file":
            raise BagFormatError(f"{p}: file-compressed rosbag2 bag "
                                 f"({info.get('compression_format', '?')}); decompress its files "
                                 "first (MCAP chunk compression is read as is)")
        names = info.get("relative_file_paths")
        if isinstance(names, list) and names:
            files = [p / PurePath(str(n)).name for n in names]
            missing = [f.name for f in files if not f.is_file()]
            if missing:
                raise BagFormatError(f"{p}: metadata.yaml lists files that are not there: "
                                     f"{', '.join(missing)}")
            return files
    files = sorted(p.glob("*.mcap"), key=_natural_key)
    if not files:
        raise BagFormatError(f"{p}: a bag directory with no .mcap file")
    return files


def resolve_bag_path(path: str | os.PathLike) -> Path:
    """The one ``.mcap`` file of ``path`` (a file, or a directory holding one; for repair)."""
    p = Path(path)
    if p.is_dir():
        files = resolve_bag_files(p)
        if len(files) != 1:
            raise BagFormatError(f"{p}: a split bag of {len(files)} files; name one of them "
                                 f"({', '.join(f.name for f in files)})")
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


class McapFile:
    """One MCAP file of a bag: its summary, topics and raw messages (see :class:`BagReader`)."""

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

    def __del__(self):
        self.close()


class BagReader:
    """Read a rosbag2-compatible MCAP bag: one ``.mcap`` file or a (split) rosbag2 directory.

    ``BagReader(path).topics()`` -> ``{name: (type, count)}``; ``messages(topics)`` yields
    ``(topic, msg, log_time_ns)`` with messages decoded by ``rosbags`` in log-time order across
    every file; ``raw_messages(topics)`` yields :class:`RawMessage` (CDR bytes, both times).
    ``files`` lists the bag's :class:`McapFile` in timeline order.
    """

    def __init__(self, path: str | os.PathLike):
        paths = resolve_bag_files(path)
        self.files: list[McapFile] = []
        try:
            for p in paths:
                self.files.append(McapFile(p))
        except BaseException:
            self.close()
            raise
        # a single-file directory reads as that file (as before split bags were read)
        self.path = self.files[0].path if len(self.files) == 1 else Path(path)
        first = self.files[0]
        self.profile, self.library = first.profile, first.library
        self.size = sum(f.size for f in self.files)
        self.message_count = sum(f.message_count for f in self.files)
        self.chunk_count = sum(f.chunk_count for f in self.files)
        timed = [f for f in self.files if f.message_count]
        self.start_ns = min((f.start_ns for f in timed), default=0)
        self.end_ns = max((f.end_ns for f in timed), default=0)
        self._topics = self._merge_topics()
        self._classes: dict[str, Any] = {}

    def _merge_topics(self) -> dict[str, TopicInfo]:
        topics: dict[str, TopicInfo] = {}
        for f in self.files:
            for name, info in f.topic_info().items():
                have = topics.get(name)
                if have is None:
                    topics[name] = TopicInfo(name, info.type_name, info.count, list(info.qos),
                                             info.definition, info.encoding)
                    continue
                if have.type_name != info.type_name:
                    raise BagFormatError(f"{f.path}: topic {name} is {info.type_name} here but "
                                         f"{have.type_name} in an earlier file of the bag")
                have.count += info.count
                have.qos.extend(q for q in info.qos if q not in have.qos)
        return topics

    # -- metadata ------------------------------------------------------------------------------
    def topics(self) -> dict[str, tuple[str, int]]:
        """``{topic: (type "pkg/msg/Type", message count)}`` over every file."""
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
    def raw_messages(self, topics: Iterable[str] | str | None = None,
                     start_ns: int | None = None, end_ns: int | None = None
                     ) -> Iterator[RawMessage]:
        """Messages as :class:`RawMessage` in log-time order over every file (optionally only
        ``topics`` / log times in [start, end)); ties keep the files' order."""
        if isinstance(topics, str):
            topics = [topics]
        elif topics is not None:
            topics = list(topics)
        streams = [f.raw_messages(topics, start_ns, end_ns) for f in self.files]
        if len(streams) == 1:
            yield from streams[0]
        else:
            yield from heapq.merge(*streams, key=lambda m: m.log_time_ns)

    def messages(self, topics: Iterable[str] | str | None = None,
                 start_ns: int | None = None, end_ns: int | None = None
                 ) -> Iterator[tuple[str, Any, int]]:
        """``(topic, message, log_time_ns)`` in log-time order, decoded by ``rosbags``."""
        from .schema import typestore

        store = typestore()
        for raw in self.raw_messages(topics, start_ns, end_ns):
            self._ensure_type(raw.topic, raw.type_name)
            try:
                msg = store.deserialize_cdr(raw.data, raw.type_name)
            except Exception as exc:  # noqa: BLE001 - rosbags raises struct/Index/Value errors
                raise BagFormatError(f"{self.path}: cannot decode a {raw.type_name} message on "
                                     f"{raw.topic} at {raw.log_time_ns} ns ({type(exc).__name__}: "
                                     f"{exc})") from None
            yield raw.topic, msg, raw.log_time_ns

    def _ensure_type(self, topic: str, type_name: str) -> None:
        """Teach the type store a type it lacks from the bag's own schema text (once)."""
        if type_name in self._classes:
            return
        from .schema import register_definition, typestore

        if type_name not in typestore().fielddefs:
            definition = self._topics[topic].definition if topic in self._topics else ""
            if not definition:
                raise BagError(f"{self.path}: {topic}: message type {type_name} is neither a "
                               "Jazzy type nor described in the bag; read it with raw_messages()")
            try:
                register_definition(type_name, definition)
            except BagError:
                raise
            except Exception as exc:  # noqa: BLE001 - rosbags' parser errors
                raise BagFormatError(f"{self.path}: {topic}: unreadable message definition of "
                                     f"{type_name} ({type(exc).__name__}: {exc})") from None
        self._classes[type_name] = True

    # -- lifecycle -----------------------------------------------------------------------------
    def close(self) -> None:
        for f in getattr(self, "files", []):
            f.close()

    def __enter__(self) -> "BagReader":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
