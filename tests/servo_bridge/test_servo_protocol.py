"""Serial protocol: documented test vectors, round trips, and fuzzing of the stream decoder."""
from __future__ import annotations

import random
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from servo_bridge import protocol as P

DOC = Path(__file__).resolve().parents[2] / "docs" / "serial_protocol.md"


def _doc_vector(name: str, kind: str = "wire") -> bytes:
    """The hex bytes of test vector ``name`` (e.g. 'V1') from docs/serial_protocol.md."""
    text = DOC.read_text()
    block = text[text.index(f"**{name} "):]
    block = block[: block.index("```", block.index("```") + 3)]
    line = next(ln for ln in block.splitlines() if ln.startswith(f"{kind}:"))
    return bytes.fromhex(line.split(":", 1)[1])


def test_crc_check_value_matches_doc():
    assert P.crc16(b"123456789") == 0x29B1
    assert "**0x29B1**" in DOC.read_text()


def test_crc_over_packet_including_crc_is_zero():
    raw = P.packet_bytes(P.MsgType.FRAME, 9, P.FrameMsg((1500, 1600)).payload())
    assert P.crc16(raw) == 0


def test_crc_matches_bitwise_xmodem_update():
    """The portable C routine in the doc, transcribed: same result as crc_hqx from 0xFFFF."""
    def xmodem_update(crc: int, b: int) -> int:
        crc ^= b << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else (crc << 1)
            crc &= 0xFFFF
        return crc

    data = bytes(range(256)) * 3
    crc = 0xFFFF
    for b in data:
        crc = xmodem_update(crc, b)
    assert crc == P.crc16(data)


@pytest.mark.parametrize("name, msg, seq", [
    ("V1", P.FrameMsg((1500,) * 6), 0),
    ("V2", P.FrameMsg((1000, 1250, 1500, 1750, 2000, 2400)), 0x0102),
    ("V3", P.FrameMsg((1500,) * 6, limp=True), 5),
    ("V4", P.ConfigMsg(100, P.Failsafe.NEUTRAL, 3000, 600, 2400, (6,), (1500,) * 6), 0),
    ("V5", P.PingMsg(), 3),
    ("V6", P.StatusMsg(ack_seq=0x0102, frames_ok=1000, crc_errors=2, framing_errors=1, rejected=0,
                       seq_gaps=3, output_frames=998, uptime_ms=20500, watchdog=P.Watchdog.OK,
                       failsafe=P.Failsafe.NEUTRAL,
                       flags=P.STATUS_FLAG_CONFIGURED | P.STATUS_FLAG_OUTPUT), 0x0203),
])
def test_doc_vectors_encode_and_decode(name, msg, seq):
    wire = _doc_vector(name)
    assert P.encode_message(msg, seq) == wire
    pkts = P.StreamDecoder().feed(wire)
    assert len(pkts) == 1 and pkts[0].seq == seq
    assert P.parse_message(pkts[0]) == msg
    if name in ("V1", "V2", "V4", "V6"):
        raw = _doc_vector(name, "raw")
        assert P.packet_bytes(pkts[0].type, seq, pkts[0].payload) == raw


def test_doc_vector_v7_resync():
    v1 = _doc_vector("V1")
    dec = P.StreamDecoder()
    got = dec.feed(bytes.fromhex("00 67 61 72 62 61 67 65") + v1 + v1[:5] + v1)
    assert [P.parse_message(p) for p in got] == [P.FrameMsg((1500,) * 6)] * 2
    assert dec.framing_errors == 2 and dec.crc_errors == 0


def test_overflow_is_discarded_until_next_delimiter():
    dec = P.StreamDecoder()
    frame = P.encode_frame(1, [1500] * 6)
    assert dec.feed(b"\x01" * 1000 + frame) == [P.StreamDecoder().feed(frame)[0]]
    assert dec.overflows == 1


def test_parse_rejects_malformed_payloads():
    bad = [
        P.Packet(P.MsgType.FRAME, 0, b"\x00"),
        P.Packet(P.MsgType.FRAME, 0, b"\x00\x02\xdc\x05"),            # n = 2, one pulse
        P.Packet(P.MsgType.FRAME, 0, b"\x02\x01\xdc\x05"),            # reserved flag bit
        P.Packet(P.MsgType.FRAME, 0, b"\x00\x00"),                    # zero channels
        P.Packet(P.MsgType.PING, 0, b"\x01"),
        P.Packet(0x42, 0, b""),
        P.Packet(P.MsgType.STATUS, 0, b"\x00" * 5),
    ]
    cfg = P.ConfigMsg(100, P.Failsafe.HOLD, 3000, 600, 2400, (3, 3), (1500,) * 6).payload()
    bad.append(P.Packet(P.MsgType.CONFIG, 0, cfg[:-1]))
    bad.append(P.Packet(P.MsgType.CONFIG, 0, cfg[:2] + b"\x07" + cfg[3:]))   # fail-safe 7
    for pkt in bad:
        with pytest.raises(P.ProtocolError):
            P.parse_message(pkt)


def test_seq_counter_wraps_and_gap():
    c = P.SeqCounter(value=65534)
    c._first = False
    assert [c.next(), c.next()] == [65535, 0]
    assert P.seq_gap(65535, 0) == 0 and P.seq_gap(65534, 1) == 2 and P.seq_gap(None, 7) == 0


# --------------------------------------------------------------------------------------------
# Fuzzing
# --------------------------------------------------------------------------------------------
frames_st = st.lists(st.lists(st.integers(0, 65535), min_size=1, max_size=12),
                     min_size=1, max_size=10)
ops_st = st.lists(st.tuples(st.sampled_from(["flip", "drop", "insert"]),
                            st.floats(0, 1, exclude_max=True), st.integers(0, 255)),
                  max_size=8)


def _corrupt(segments: list[bytes], ops):
    """Apply ops to the concatenated stream; return (stream, set of packet indices touched).

    A packet is *touched* when an op hits any of its bytes, delimiters included, or inserts a
    byte strictly inside it (insertion just before its leading 0x00 leaves it intact).
    """
    owner, stream = [], []
    for i, seg in enumerate(segments):
        owner += [i] * len(seg)
        stream += list(seg)
    first = {}
    for pos, o in enumerate(owner):
        first.setdefault(o, pos)
    touched = set()
    for kind, frac, byte in ops:
        if not stream:
            break
        pos = int(frac * len(stream))
        if kind == "flip":
            if stream[pos] == byte:
                byte = (byte + 1) % 256
            stream[pos] = byte
            if owner[pos] is not None:
                touched.add(owner[pos])
        elif kind == "drop":
            if owner[pos] is not None:
                touched.add(owner[pos])
            del stream[pos], owner[pos]
        else:
            o = owner[pos]
            at_start = pos == 0 or owner[pos - 1] != o
            if o is not None and not at_start:
                touched.add(o)
            stream.insert(pos, byte)
            owner.insert(pos, None)
    return bytes(stream), touched


def _check_corrupted_stream(frames, ops, chunk, limp):
    """Encode ``frames``, corrupt the stream with ``ops``, decode it in ``chunk``-byte pieces."""
    originals = [P.FrameMsg(tuple(f), limp) for f in frames]
    segments = [P.encode_message(m, seq) for seq, m in enumerate(originals)]
    stream, touched = _corrupt(segments, ops)
    dec = P.StreamDecoder()
    got = []
    for i in range(0, len(stream), chunk):
        got += dec.feed(stream[i:i + chunk])
    decoded = []
    for pkt in got:
        msg = P.parse_message(pkt)          # a CRC-valid packet must also parse: nothing corrupt
        decoded.append((pkt.seq, msg))
    expected = [(i, m) for i, m in enumerate(originals)]
    # No corrupt frame accepted: what came out is a subsequence of what was sent.
    it = iter(expected)
    assert all(any(d == e for e in it) for d in decoded), (decoded, expected)
    # Every intact frame recovered.
    intact = [(i, m) for i, m in expected if i not in touched]
    assert all(x in decoded for x in intact)
    return len(intact), len(expected) - len(intact)


@settings(max_examples=1000, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(frames=frames_st, ops=ops_st, chunk=st.integers(1, 64), limp=st.booleans())
def test_decoder_recovers_intact_and_rejects_corrupt(frames, ops, chunk, limp):
    _check_corrupted_stream(frames, ops, chunk, limp)


def test_decoder_fuzz_many_thousand_streams():
    """The same property on 20,000 seeded random streams (cheaper than hypothesis per case)."""
    rng = random.Random(20261213)
    n_intact = n_touched = 0
    for _ in range(20_000):
        frames = [[rng.randrange(65536) for _ in range(rng.randint(1, 12))]
                  for _ in range(rng.randint(1, 10))]
        ops = [(rng.choice(["flip", "drop", "insert"]), rng.random(), rng.randrange(256))
               for _ in range(rng.randint(0, 8))]
        a, b = _check_corrupted_stream(frames, ops, rng.randint(1, 64), rng.random() < 0.2)
        n_intact += a
        n_touched += b
    assert n_intact > 50_000 and n_touched > 30_000       # both cases well exercised


@settings(max_examples=2000, deadline=None, derandomize=True)
@given(data=st.binary(max_size=600), chunk=st.integers(1, 300))
def test_decoder_never_raises_on_random_bytes(data, chunk):
    dec = P.StreamDecoder()
    for i in range(0, len(data), chunk):
        for pkt in dec.feed(data[i:i + chunk]):
            assert P.crc16(P.packet_bytes(pkt.type, pkt.seq, pkt.payload)) == 0
            try:
                P.parse_message(pkt)
            except P.ProtocolError:
                pass


@settings(max_examples=200, deadline=None, derandomize=True)
@given(frames=frames_st)
def test_clean_stream_round_trip(frames):
    msgs = [P.FrameMsg(tuple(f)) for f in frames]
    stream = b"".join(P.encode_message(m, s) for s, m in enumerate(msgs))
    got = P.StreamDecoder().feed(stream)
    assert [P.parse_message(p) for p in got] == msgs
    assert [p.seq for p in got] == list(range(len(msgs)))
