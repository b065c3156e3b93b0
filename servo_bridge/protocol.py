"""Host <-> microcontroller serial protocol, version 1 (byte layout in docs/serial_protocol.md).

Every message is one *packet*::

    version u8 | type u8 | seq u16 LE | len u8 | payload (len bytes) | crc u16 BIG-endian

``crc`` is CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no final xor) over
everything before it: ``binascii.crc_hqx(data, 0xFFFF)`` here, avr-libc ``_crc_xmodem_update``
started from 0xFFFF on the microcontroller. The packet is COBS-encoded and terminated by one
0x00 byte (and preceded by one), so a receiver resynchronises at the next 0x00 after any corruption.

Host -> MCU: ``FRAME`` (pulse widths for the next 20 ms output period), ``CONFIG`` (watchdog,
fail-safe, limits, counter layout, neutral pulses), ``PING``. MCU -> host: ``STATUS`` (counters
and watchdog state), sent in reply to every accepted host message and once when the watchdog
trips.

This module is pure (no I/O): :func:`encode_frame` & co. build the bytes, :class:`StreamDecoder`
turns an arbitrary byte stream back into packets and never raises, :func:`parse_message`
interprets one packet's payload (raising :class:`ProtocolError` on bad content).
"""
from __future__ import annotations

import binascii
import enum
import struct
from dataclasses import dataclass, field
from typing import Sequence

from cobs import cobs

PROTOCOL_VERSION = 1
DELIMITER = 0x00
HEADER = struct.Struct("<BBHB")          # version, type, seq, len
HEADER_SIZE = HEADER.size                # 5
CRC_SIZE = 2
MAX_PAYLOAD = 240
MAX_PACKET = HEADER_SIZE + MAX_PAYLOAD + CRC_SIZE            # 247 bytes before COBS
#: COBS adds at most one byte per 254, plus the code byte: the longest valid encoded packet.
MAX_ENCODED = MAX_PACKET + MAX_PACKET // 254 + 1            # 248 bytes (without the 0x00)
MAX_CHANNELS = 36                        # 4 CD4017 counters x 9 channels
MAX_COUNTERS = 4
SEQ_MOD = 1 << 16

#: FRAME flag: output no pulses in this period (host-side limp fail-safe).
FRAME_FLAG_LIMP = 0x01
#: STATUS flag bits.
STATUS_FLAG_CONFIGURED = 0x01   # a valid CONFIG has been received since boot
STATUS_FLAG_OUTPUT = 0x02       # the CD4017 clock is running (pulses are being generated)
STATUS_FLAG_LAST_LIMP = 0x04    # the last accepted FRAME had the LIMP flag


class MsgType(enum.IntEnum):
    FRAME = 0x01
    CONFIG = 0x02
    PING = 0x03
    STATUS = 0x81


class Failsafe(enum.IntEnum):
    """What the outputs do when commands stop: keep the last pulses, go to neutral, or no pulses."""

    HOLD = 0
    NEUTRAL = 1
    LIMP = 2

    @classmethod
    def parse(cls, name: "str | int | Failsafe") -> "Failsafe":
        if isinstance(name, Failsafe):
            return name
        if isinstance(name, int):
            return cls(name)
        try:
            return cls[str(name).strip().upper()]
        except KeyError:
            raise ValueError(f"fail-safe {name!r}: must be one of hold, neutral, limp") from None


class Watchdog(enum.IntEnum):
    """MCU watchdog state as reported in STATUS."""

    WAITING = 0   # no FRAME accepted since boot / since the last CONFIG: no pulses
    OK = 1        # frames arriving within watchdog_ms
    TRIPPED = 2   # no FRAME for more than watchdog_ms: fail-safe output active


class ProtocolError(ValueError):
    """A packet whose CRC was fine but whose content is not a valid message."""


def crc16(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE of ``data`` (check value of b"123456789" is 0x29B1)."""
    return binascii.crc_hqx(data, crc)


# --------------------------------------------------------------------------------------------
# Packets
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Packet:
    """One decoded, CRC-checked packet."""

    type: int
    seq: int
    payload: bytes
    version: int = PROTOCOL_VERSION


def packet_bytes(msg_type: int, seq: int, payload: bytes = b"") -> bytes:
    """The raw packet (header, payload, CRC) before COBS encoding."""
    if len(payload) > MAX_PAYLOAD:
        raise ValueError(f"payload of {len(payload)} bytes: at most {MAX_PAYLOAD}")
    body = HEADER.pack(PROTOCOL_VERSION, int(msg_type), int(seq) % SEQ_MOD, len(payload)) + payload
    return body + struct.pack(">H", crc16(body))


def encode_packet(msg_type: int, seq: int, payload: bytes = b"") -> bytes:
    """The bytes on the wire: ``0x00 + COBS(packet) + 0x00``.

    The leading delimiter costs one byte and means a packet that follows garbage or a truncated
    packet is still recovered (the receiver ignores the empty frame between two delimiters).
    """
    return b"\x00" + cobs.encode(packet_bytes(msg_type, seq, payload)) + b"\x00"


class StreamDecoder:
    """Turns a byte stream into packets; resynchronises at every 0x00; never raises.

    Counters (all cumulative): ``packets`` accepted, ``crc_errors`` (CRC mismatch),
    ``framing_errors`` (bad COBS, too short, length field mismatch, wrong version),
    ``overflows`` (more than :data:`MAX_ENCODED` bytes without a delimiter; the bytes up to the
    next 0x00 are discarded). Empty frames (two 0x00 in a row) are ignored silently.
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self._overflowed = False
        self.packets = 0
        self.crc_errors = 0
        self.framing_errors = 0
        self.overflows = 0

    def reset(self) -> None:
        """Drop any partial packet (e.g. after the link was reopened)."""
        self._buf.clear()
        self._overflowed = False

    def feed(self, data: bytes) -> list[Packet]:
        """Consume ``data``; return the packets completed by it, in order."""
        out: list[Packet] = []
        data = bytes(data)
        start = 0
        while True:
            idx = data.find(b"\x00", start)
            if idx < 0:
                self._append(data[start:])
                return out
            self._append(data[start:idx])
            start = idx + 1
            pkt = self._finish()
            if pkt is not None:
                out.append(pkt)

    def _append(self, chunk) -> None:
        if self._overflowed or not len(chunk):
            return
        self._buf += chunk
        if len(self._buf) > MAX_ENCODED:
            self._buf.clear()
            self._overflowed = True
            self.overflows += 1

    def _finish(self) -> Packet | None:
        """A delimiter arrived: decode what was buffered."""
        if self._overflowed:
            self._overflowed = False
            return None
        enc = bytes(self._buf)
        self._buf.clear()
        if not enc:
            return None
        try:
            raw = cobs.decode(enc)
        except cobs.DecodeError:
            self.framing_errors += 1
            return None
        if len(raw) < HEADER_SIZE + CRC_SIZE:
            self.framing_errors += 1
            return None
        body, crc = raw[:-CRC_SIZE], raw[-CRC_SIZE:]
        if crc16(body) != int.from_bytes(crc, "big"):
            self.crc_errors += 1
            return None
        version, msg_type, seq, length = HEADER.unpack_from(body)
        if version != PROTOCOL_VERSION or length != len(body) - HEADER_SIZE:
            self.framing_errors += 1
            return None
        self.packets += 1
        return Packet(type=msg_type, seq=seq, payload=bytes(body[HEADER_SIZE:]), version=version)


# --------------------------------------------------------------------------------------------
# Messages
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class FrameMsg:
    """FRAME: pulse widths (us, joint order) for the next output period; ``limp`` = no pulses."""

    pulses_us: tuple[int, ...]
    limp: bool = False

    def payload(self) -> bytes:
        n = len(self.pulses_us)
        if not 1 <= n <= MAX_CHANNELS:
            raise ValueError(f"{n} channels: a FRAME carries 1..{MAX_CHANNELS}")
        flags = FRAME_FLAG_LIMP if self.limp else 0
        return struct.pack(f"<BB{n}H", flags, n, *(int(p) for p in self.pulses_us))


@dataclass(frozen=True)
class ConfigMsg:
    """CONFIG: how the MCU checks frames and what its watchdog does (units in the field names)."""

    watchdog_ms: int
    failsafe: Failsafe
    gap_us: int
    min_us: int
    max_us: int
    counter_channels: tuple[int, ...]
    neutral_us: tuple[int, ...]
    frame_us: int = 20000

    @property
    def n_channels(self) -> int:
        return len(self.neutral_us)

    def payload(self) -> bytes:
        n, c = len(self.neutral_us), len(self.counter_channels)
        if not 1 <= n <= MAX_CHANNELS or not 1 <= c <= MAX_COUNTERS or sum(self.counter_channels) != n:
            raise ValueError(f"CONFIG: {n} channels on counters {self.counter_channels}: "
                             f"1..{MAX_CHANNELS} channels on 1..{MAX_COUNTERS} counters, sums must match")
        return (struct.pack("<HBHHHHBB", self.watchdog_ms, int(self.failsafe), self.frame_us,
                            self.gap_us, self.min_us, self.max_us, n, c)
                + bytes(self.counter_channels)
                + struct.pack(f"<{n}H", *(int(p) for p in self.neutral_us)))


_STATUS = struct.Struct("<HIIIIIIIBBB")


@dataclass(frozen=True)
class StatusMsg:
    """STATUS: the MCU's counters since boot (u32, wrapping) and watchdog state."""

    ack_seq: int = 0            # seq of the last accepted host message
    frames_ok: int = 0          # FRAME messages accepted
    crc_errors: int = 0         # packets dropped for a CRC mismatch
    framing_errors: int = 0     # bad COBS / length / version / overflow
    rejected: int = 0           # CRC fine but content invalid (range, channel count, no CONFIG)
    seq_gaps: int = 0           # host messages missing according to seq
    output_frames: int = 0      # 20 ms output periods in which pulses were generated
    uptime_ms: int = 0
    watchdog: Watchdog = Watchdog.WAITING
    failsafe: Failsafe = Failsafe.LIMP
    flags: int = 0

    def payload(self) -> bytes:
        m = 0xFFFFFFFF
        return _STATUS.pack(self.ack_seq % SEQ_MOD, self.frames_ok & m, self.crc_errors & m,
                            self.framing_errors & m, self.rejected & m, self.seq_gaps & m,
                            self.output_frames & m, self.uptime_ms & m, int(self.watchdog),
                            int(self.failsafe), self.flags)

    @property
    def configured(self) -> bool:
        return bool(self.flags & STATUS_FLAG_CONFIGURED)


@dataclass(frozen=True)
class PingMsg:
    """PING: asks for a STATUS; empty payload."""

    def payload(self) -> bytes:
        return b""


Message = FrameMsg | ConfigMsg | StatusMsg | PingMsg
_TYPES = {FrameMsg: MsgType.FRAME, ConfigMsg: MsgType.CONFIG, StatusMsg: MsgType.STATUS,
          PingMsg: MsgType.PING}


def encode_message(msg: Message, seq: int) -> bytes:
    """Wire bytes of ``msg`` with sequence number ``seq``."""
    return encode_packet(_TYPES[type(msg)], seq, msg.payload())


def encode_frame(seq: int, pulses_us: Sequence[int], limp: bool = False) -> bytes:
    return encode_message(FrameMsg(tuple(int(p) for p in pulses_us), limp), seq)


def parse_message(pkt: Packet) -> Message:
    """Interpret a CRC-checked packet; :class:`ProtocolError` if the payload is malformed."""
    p = pkt.payload
    try:
        if pkt.type == MsgType.FRAME:
            if len(p) < 2:
                raise ProtocolError("FRAME shorter than 2 bytes")
            flags, n = p[0], p[1]
            if not 1 <= n <= MAX_CHANNELS or len(p) != 2 + 2 * n:
                raise ProtocolError(f"FRAME: n = {n} but {len(p)} payload bytes")
            if flags & ~FRAME_FLAG_LIMP:
                raise ProtocolError(f"FRAME: reserved flag bits set ({flags:#04x})")
            return FrameMsg(struct.unpack_from(f"<{n}H", p, 2), bool(flags & FRAME_FLAG_LIMP))
        if pkt.type == MsgType.CONFIG:
            if len(p) < 13:
                raise ProtocolError("CONFIG shorter than 13 bytes")
            wd, fs, frame_us, gap, lo, hi, n, c = struct.unpack_from("<HBHHHHBB", p)
            if len(p) != 13 + c + 2 * n or not 1 <= c <= MAX_COUNTERS or not 1 <= n <= MAX_CHANNELS:
                raise ProtocolError(f"CONFIG: {n} channels, {c} counters, {len(p)} payload bytes")
            counters = tuple(p[13:13 + c])
            if sum(counters) != n or any(k < 1 or k > 9 for k in counters):
                raise ProtocolError(f"CONFIG: counter channels {counters} do not add up to {n}")
            if fs > 2 or not lo < hi or wd == 0:
                raise ProtocolError(f"CONFIG: fail-safe {fs}, limits {lo}..{hi}, watchdog {wd} ms")
            neutral = struct.unpack_from(f"<{n}H", p, 13 + c)
            return ConfigMsg(wd, Failsafe(fs), gap, lo, hi, counters, neutral, frame_us)
        if pkt.type == MsgType.STATUS:
            if len(p) != _STATUS.size:
                raise ProtocolError(f"STATUS: {len(p)} payload bytes, expected {_STATUS.size}")
            v = _STATUS.unpack(p)
            if v[8] > 2 or v[9] > 2:
                raise ProtocolError(f"STATUS: watchdog {v[8]} / fail-safe {v[9]} out of range")
            return StatusMsg(*v[:8], Watchdog(v[8]), Failsafe(v[9]), v[10])
        if pkt.type == MsgType.PING:
            if p:
                raise ProtocolError("PING with a payload")
            return PingMsg()
    except struct.error as exc:  # pragma: no cover - lengths are checked above
        raise ProtocolError(str(exc)) from None
    raise ProtocolError(f"unknown message type {pkt.type:#04x}")


@dataclass
class SeqCounter:
    """Outgoing sequence numbers (u16, wrapping)."""

    value: int = 0
    _first: bool = field(default=True, repr=False)

    def next(self) -> int:
        if self._first:
            self._first = False
        else:
            self.value = (self.value + 1) % SEQ_MOD
        return self.value


def seq_gap(last: int | None, seq: int) -> int:
    """How many messages were skipped between ``last`` and ``seq`` (0 if consecutive)."""
    if last is None:
        return 0
    return (seq - last - 1) % SEQ_MOD
