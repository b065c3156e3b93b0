"""Recover a bag whose writer was killed mid-run (no summary, no footer, maybe half a chunk).

:func:`scan` walks the data section record by record and keeps everything up to the first record
that is incomplete or fails its CRC (normally the chunk being written when the recorder died);
:func:`repair` rewrites what was recovered as a complete, indexed MCAP file, with the original
schemas, channels (QoS metadata included), log/publish times and sequence numbers.
"""
from __future__ import annotations

import io
import os
import struct
from dataclasses import dataclass, field
from pathlib import Path

from .errors import BagError, BagFormatError
from .reader import MAGIC, check_file, resolve_bag_path
from .writer import LIBRARY, _DirectFile


@dataclass
class ScanResult:
    """What :func:`scan` found. Offsets in bytes from the file start."""

    path: Path
    size: int
    profile: str = ""
    library: str = ""
    schemas: dict = field(default_factory=dict)       # id -> mcap Schema
    channels: dict = field(default_factory=dict)      # id -> mcap Channel
    messages: list = field(default_factory=list)      # mcap Message, file order
    metadata: list = field(default_factory=list)      # mcap Metadata
    attachments: list = field(default_factory=list)   # mcap Attachment
    chunks: int = 0
    good_until: int = 0            # end of the last complete record of the data section
    complete: bool = False         # reached DataEnd / Footer: nothing was lost
    stop_reason: str = ""

    @property
    def lost_bytes(self) -> int:
        return 0 if self.complete else self.size - self.good_until


def scan(path: str | os.PathLike) -> ScanResult:
    """Read every complete record of ``path``'s data section (see module docstring)."""
    from mcap.data_stream import ReadDataStream
    from mcap.opcode import Opcode
    from mcap.records import Attachment, Channel, Chunk, Header, Message, Metadata, Schema
    from mcap.stream_reader import breakup_chunk

    from .reader import _read_errors

    path = resolve_bag_path(path)
    try:
        check_file(path)
    except BagError as exc:
        if "no data" not in str(exc):
            raise
    errors = _read_errors()
    result = ScanResult(path=path, size=path.stat().st_size)
    end_of_data = {Opcode.DATA_END, Opcode.FOOTER, Opcode.CHUNK_INDEX, Opcode.STATISTICS,
                   Opcode.SUMMARY_OFFSET, Opcode.ATTACHMENT_INDEX, Opcode.METADATA_INDEX}
    with open(path, "rb") as f:
        if f.read(len(MAGIC)) != MAGIC:
            raise BagFormatError(f"{path}: not an MCAP file")
        result.good_until = len(MAGIC)
        while True:
            offset = f.tell()
            head = f.read(9)
            if len(head) < 9:
                result.stop_reason = ("end of file" if not head else
                                      f"record header cut short at byte {offset}")
                break
            opcode, length = struct.unpack("<BQ", head)
            if opcode in end_of_data:
                result.complete = True
                result.good_until = offset
                result.stop_reason = "end of data section"
                break
            if length > result.size - offset - 9:
                result.stop_reason = (f"record at byte {offset} (opcode 0x{opcode:02x}) needs "
                                      f"{length} bytes, only {result.size - offset - 9} left")
                break
            body = f.read(length)
            stream = ReadDataStream(io.BytesIO(body))
            try:
                if opcode == Opcode.HEADER:
                    header = Header.read(stream)
                    result.profile, result.library = header.profile, header.library
                elif opcode == Opcode.CHUNK:
                    records = breakup_chunk(Chunk.read(stream), validate_crc=True)
                    for record in records:
                        _keep(result, record, Schema, Channel, Message)
                    result.chunks += 1
                elif opcode == Opcode.SCHEMA:
                    _keep(result, Schema.read(stream), Schema, Channel, Message)
                elif opcode == Opcode.CHANNEL:
                    _keep(result, Channel.read(stream), Schema, Channel, Message)
                elif opcode == Opcode.MESSAGE:
                    _keep(result, Message.read(stream, length), Schema, Channel, Message)
                elif opcode == Opcode.METADATA:
                    result.metadata.append(Metadata.read(stream))
                elif opcode == Opcode.ATTACHMENT:
                    result.attachments.append(Attachment.read(stream))
                # message indexes and unknown records carry nothing to recover
            except errors as exc:
                result.stop_reason = f"damaged record at byte {offset} ({type(exc).__name__}: {exc})"
                break
            result.good_until = offset + 9 + length
    return result


def _keep(result: ScanResult, record, Schema, Channel, Message) -> None:
    if isinstance(record, Schema):
        result.schemas[record.id] = record
    elif isinstance(record, Channel):
        result.channels[record.id] = record
    elif isinstance(record, Message):
        result.messages.append(record)


@dataclass
class RepairReport:
    out: Path
    messages: int
    chunks: int
    lost_bytes: int
    complete: bool
    stop_reason: str
    counts: dict[str, int]
    backup: Path | None = None


def repair(src: str | os.PathLike, dst: str | os.PathLike | None = None, *,
           chunk_size: int = 1 << 20) -> RepairReport:
    """Rewrite the recoverable part of ``src`` as a complete MCAP file.

    ``dst`` defaults to ``src`` itself: the original is then kept beside it as ``SRC.orig``
    (or ``SRC.orig.N`` if that exists: nothing is ever deleted or overwritten). Messages whose
    channel was lost are dropped.
    """
    from mcap.writer import CompressionType, Writer

    result = scan(src)
    src_path = result.path
    in_place = dst is None or Path(dst).resolve() == src_path.resolve()
    out = src_path.with_name(src_path.name + ".repairing") if in_place else Path(dst)
    counts: dict[str, int] = {}
    fh = _DirectFile(out)
    try:
        w = Writer(fh, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        w.start(profile=result.profile or "ros2", library=result.library or LIBRARY)
        schema_ids = {sid: w.register_schema(s.name, s.encoding, s.data)
                      for sid, s in sorted(result.schemas.items())}
        channel_ids = {}
        for cid, ch in sorted(result.channels.items()):
            channel_ids[cid] = w.register_channel(
                topic=ch.topic, message_encoding=ch.message_encoding,
                schema_id=schema_ids.get(ch.schema_id, 0), metadata=dict(ch.metadata))
        for msg in result.messages:
            new_id = channel_ids.get(msg.channel_id)
            if new_id is None:
                continue
            w.add_message(channel_id=new_id, log_time=msg.log_time, data=msg.data,
                          publish_time=msg.publish_time, sequence=msg.sequence)
            topic = result.channels[msg.channel_id].topic
            counts[topic] = counts.get(topic, 0) + 1
        for md in result.metadata:
            w.add_metadata(md.name, dict(md.metadata))
        for att in result.attachments:
            w.add_attachment(att.create_time, att.log_time, att.name, att.media_type, att.data)
        w.finish()
    finally:
        fh.close()
    backup = None
    if in_place:
        backup = src_path.with_name(src_path.name + ".orig")
        n = 1
        while backup.exists():  # never overwrite an earlier original
            backup = src_path.with_name(f"{src_path.name}.orig.{n}")
            n += 1
        os.replace(src_path, backup)
        os.replace(out, src_path)
        out = src_path
    return RepairReport(out=out, messages=sum(counts.values()), chunks=result.chunks,
                        lost_bytes=result.lost_bytes, complete=result.complete,
                        stop_reason=result.stop_reason, counts=counts, backup=backup)
