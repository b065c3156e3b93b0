"""Hardware-in-the-loop: the AVR firmware (servo_bridge/firmware) running in simavr.

The host side is the real Python bridge/protocol code; the MCU is the compiled ELF. Every output
period is decoded through a CD4017 model and compared with the pulses the bridge intended.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from sandswim_core.config import from_mapping
from servo_bridge import protocol as P
from servo_bridge.bridge import ServoBridge
from servo_bridge.calibration import ServoCalibration
from servo_bridge.cd4017 import CounterLayout, layout_from_config, plan_layout, schedule_frame
from servo_bridge.emulator import McuCore

import fw_hil as H

TOL_US = 2.0                      # issue 9: pulse widths within 2 us
PERIOD_CYC = 20_000 * H.CYCLES_PER_US
LATCH_CYC = H.LATCH_BEFORE_EDGE0_US * H.CYCLES_PER_US
#: A packet whose last byte reached the UART this long before the latch is certainly used
#: (delivery of the byte + parsing + building the edge table: 0.8 ms for 6 channels).
SURE_CYC = 1_500 * H.CYCLES_PER_US


def config_msg(failsafe=P.Failsafe.NEUTRAL, watchdog_ms=100, neutral=(1500,) * 6,
               counters=(6,), min_us=600, max_us=2400):
    return P.ConfigMsg(watchdog_ms, failsafe, 3000, min_us, max_us, tuple(counters), tuple(neutral))


def arrivals(run: H.HilRun) -> list[tuple[int, P.Packet]]:
    """Packets the MCU received intact, with the cycle their final delimiter went in."""
    dec = P.StreamDecoder()
    out = []
    for cyc, b in run.rx:
        for pkt in dec.feed(bytes([b])):
            out.append((cyc, pkt))
    return out


def widths_us(p: H.Period) -> np.ndarray:
    return np.array(p.widths) / H.CYCLES_PER_US


def expected_seq_gaps(packets: list[P.Packet]) -> int:
    """Doc section 4.4: sum of (seq - last - 1) mod 65536; an accepted CONFIG forgets `last`."""
    gaps, last = 0, None
    for pkt in packets:
        if pkt.type == P.MsgType.CONFIG:
            last = None
            continue
        gaps += P.seq_gap(last, pkt.seq)
        last = pkt.seq
    return gaps


# --------------------------------------------------------------------------------------------
# Thousands of frames from the real bridge, with line noise
# --------------------------------------------------------------------------------------------
class RecordedLine:
    """The serial line between ServoBridge and the MCU: records each write at the bridge's clock
    (optionally damaged by ``noise``); replies come from the Python reference MCU (McuCore), so the
    bridge behaves as on a live link (it stops resending CONFIG once a STATUS says CONFIGURED)."""

    def __init__(self, clock):
        self.clock = clock
        self.core = McuCore()
        self.writes: list[tuple[float, bytes]] = []
        self.noise = None
        self._replies = bytearray()
        self.is_open = True
        self.stats = None

    def ensure_open(self) -> bool:
        return True

    def write(self, data: bytes) -> bool:
        t_ns = self.clock()
        if self.noise is not None:
            data = self.noise(data)
        self.writes.append((t_ns / 1000.0, data))
        self._replies += self.core.receive(data, t_ns)
        return True

    def read(self, max_bytes: int = 4096) -> bytes:
        out = bytes(self._replies)
        self._replies.clear()
        return out


def damage(rng: np.random.Generator, k: int):
    """Line noise for frame k: flipped byte, garbage burst (some > 248 bytes), truncation, drop."""
    def flip(d: bytes) -> bytes:
        b = bytearray(d)
        i = int(rng.integers(1, len(b) - 1))
        b[i] ^= int(rng.integers(1, 256))
        return bytes(b)

    def burst(d: bytes) -> bytes:
        n = int(rng.choice([5, 40, 300]))
        junk = rng.integers(0, 256, n).astype(np.uint8)
        if n == 300:
            junk[junk == 0] = 0x55             # no delimiter: overflow of the 248-byte buffer
        return bytes(junk) + d

    def truncate(d: bytes) -> bytes:
        return d[: int(rng.integers(2, len(d) - 1))]

    def drop(d: bytes) -> bytes:
        i = int(rng.integers(2, len(d) - 2))
        return d[:i] + d[i + 1:]

    if k % 9 == 3:
        return flip
    if k % 9 == 6:
        return burst
    if k % 31 == 17:
        return truncate
    if k % 53 == 20:
        return drop
    return None


def test_bridge_stream_thousands_of_frames_with_noise(firmware, tmp_path):
    n_frames = 3000                                   # 60 s of simulated time
    cfg = from_mapping({})
    cal = ServoCalibration.from_config(cfg)
    layout = layout_from_config(cfg)
    now = {"t": 0}
    line = RecordedLine(lambda: now["t"])
    bridge = ServoBridge(cal, layout, line, failsafe="hold", watchdog_ms=100,
                         mcu_failsafe="neutral", clock=lambda: now["t"])
    rng = np.random.default_rng(9)
    w = cfg.wave
    joints = np.arange(1, w.motors + 1)
    # host clock 100 ppm fast against the MCU crystal, +-1.5 ms scheduling jitter: frames arrive
    # at every phase of the MCU's output period, some right at its latch point
    for k in range(n_frames):
        t_ns = int(5e6 + k * 20e6 * (1 - 1e-4) + rng.uniform(-1.5e6, 1.5e6))
        now["t"] = t_ns
        angles = w.amplitude * np.sin(2 * math.pi * w.periods * joints / w.motors
                                      - 2 * math.pi * w.frequency * t_ns * 1e-9)
        bridge.command(angles, t_ns)
        line.noise = damage(rng, k) if k > 10 else None
        bridge.tick(t_ns)
    t_end_ms = now["t"] / 1e6 + 400                  # then the host dies: the watchdog trips
    run = H.run(firmware, line.writes, t_end_ms, tmp_path)
    print(run.summary)

    # --- what the MCU must have accepted (reference decoder over the same line bytes)
    arr = arrivals(run)
    line_dec = P.StreamDecoder()
    line_dec.feed(b"".join(d for _, d in line.writes))
    frames = [(c, P.parse_message(p)) for c, p in arr if p.type == P.MsgType.FRAME]
    assert len(frames) > 0.75 * n_frames
    assert line_dec.crc_errors > 100 and line_dec.framing_errors > 100 and line_dec.overflows > 50

    # --- every period: pulses of the newest frame at its latch, within 2 us
    periods = H.counter_pulses(run, 0)
    first_cyc = frames[0][0]
    periods = [p for p in periods if p.start > first_cyc]
    starts = np.array([p.start for p in periods])
    assert np.all(np.abs(np.diff(starts) - PERIOD_CYC) <= 1 * H.CYCLES_PER_US), \
        "clock edge 0 must come every 20 ms, no period skipped"
    f_cyc = np.array([c for c, _ in frames])
    f_pulses = np.array([m.pulses_us for _, m in frames], dtype=float)
    last_frame_cyc = f_cyc[-1]
    trip_latch = None
    used_prev, worst, checked = -1, 0.0, 0
    for p in periods:
        latch = p.start - LATCH_CYC
        got = widths_us(p)
        if latch > last_frame_cyc + (100_000 + 1_000) * H.CYCLES_PER_US:
            # watchdog tripped (100 ms without a frame): NEUTRAL fail-safe
            trip_latch = trip_latch or latch
            assert np.max(np.abs(got - cal.neutral_us)) <= TOL_US
            continue
        sure = int(np.searchsorted(f_cyc, latch - SURE_CYC, side="right")) - 1
        maybe = int(np.searchsorted(f_cyc, latch, side="right")) - 1
        cands = list(range(max(sure, used_prev), maybe + 1))
        errs = [np.max(np.abs(got - f_pulses[i])) for i in cands]
        j = int(np.argmin(errs))
        assert errs[j] <= TOL_US, (p, cands, errs)
        used_prev, worst, checked = cands[j], max(worst, errs[j]), checked + 1
    assert checked > 0.95 * n_frames
    assert trip_latch is not None
    print(f"{checked} periods compared, worst pulse error {worst:.3f} us")
    # trip at the first latch more than 100 ms after the last accepted frame
    assert 100_000 < H.us(trip_latch - last_frame_cyc) <= 100_000 + 20_000 + 1_000

    # --- STATUS replies: one per intact host packet, plus one unsolicited when the watchdog trips
    st = run.statuses
    assert len(st) == len(arr) + 1
    trip_cyc, trip = st[-1]
    assert trip.watchdog == P.Watchdog.TRIPPED and trip.failsafe == P.Failsafe.NEUTRAL
    assert 0 < H.us(trip_cyc - trip_latch) < 6_000      # sent right after the latch (43 bytes)
    assert all(s.watchdog == P.Watchdog.OK for _, s in st[1:-1])
    assert trip.frames_ok == len(frames)
    assert trip.crc_errors == line_dec.crc_errors
    assert trip.framing_errors == line_dec.framing_errors + line_dec.overflows
    assert trip.rejected == 0
    assert trip.seq_gaps == expected_seq_gaps([p for _, p in arr]) > 0
    assert trip.ack_seq == arr[-1][1].seq
    all_starts = [q.start for q in H.counter_pulses(run, 0)]
    assert trip.output_frames == sum(1 for s in all_starts if s - LATCH_CYC < trip_cyc)
    assert trip.flags == P.STATUS_FLAG_CONFIGURED | P.STATUS_FLAG_OUTPUT
    assert abs(trip.uptime_ms - H.us(trip_cyc) / 1000) < 6
    print(f"{len(frames)} of {n_frames} FRAMEs intact; MCU counted {trip.crc_errors} CRC errors, "
          f"{trip.framing_errors} framing errors, {trip.seq_gaps} sequence gaps (as the reference "
          "decoder); watchdog tripped "
          f"{H.us(trip_latch - last_frame_cyc) / 1000:.1f} ms after the last FRAME")


# --------------------------------------------------------------------------------------------
# Doc vectors, schedule shape, rejections, LIMP, resynchronisation
# --------------------------------------------------------------------------------------------
def edges(run: H.HilRun, sig: str, level: int, lo: int, hi: int) -> list[int]:
    return [c for c, v in run.pins.get(sig, []) if v == level and lo <= c < hi]


def level_at(run: H.HilRun, sig: str, cyc: int) -> int:
    """The level of pin ``sig`` at cycle ``cyc`` (its last change at or before it)."""
    before = [v for c, v in run.pins[sig] if c <= cyc]
    assert before, f"{sig} never set before cycle {cyc}"
    return before[-1]


def test_schedule_rejections_limp_and_resync(firmware, tmp_path):
    v2 = (1000, 1250, 1500, 1750, 2000, 2400)
    cfg = config_msg(watchdog_ms=1000)      # rejected frames do not feed the watchdog
    bad_version = bytearray(P.packet_bytes(P.MsgType.PING, 40))
    bad_version[0] = 2
    bad_version[-2:] = P.crc16(bytes(bad_version[:-2])).to_bytes(2, "big")
    from cobs import cobs
    v1 = P.encode_frame(0, (1500,) * 6)
    plan = [  # (t_ms, bytes, what)
        (5, P.encode_frame(1, v2), "frame before config"),
        (25, P.encode_message(cfg, 0), "config"),
        (45, P.encode_frame(0x0102, v2), "V2"),
        (125, P.encode_frame(0x0103, (2500,) + v2[1:]), "above max_us"),
        (145, P.encode_frame(0x0104, v2[:5]), "5 channels"),
        (165, P.encode_message(P.PingMsg(), 3), "V5 ping"),
        (185, b"\x00" + cobs.encode(bytes(bad_version)) + b"\x00", "bad version"),
        (205, P.encode_frame(5, (1500,) * 6, limp=True), "V3 limp"),
        (285, b"\x00garbage" + v1 + v1[:5] + v1, "V7 resync"),
    ]
    run = H.run(firmware, [(t * 1000, d) for t, d, _ in plan], 400, tmp_path)
    st = run.statuses
    # one reply per packet that passed the CRC; none for the bad version (a framing error)
    assert [s.ack_seq for _, s in st] == [1, 0, 0x0102, 0x0103, 0x0104, 3, 5, 0, 0]
    s_before, s_cfg, s_v2, s_hi, s_n5, s_ping, s_limp, _, s_v7 = [s for _, s in st]
    assert s_before.rejected == 1 and not s_before.configured and s_before.frames_ok == 0
    assert s_before.failsafe == P.Failsafe.LIMP and s_before.watchdog == P.Watchdog.WAITING
    assert s_cfg.configured and s_cfg.watchdog == P.Watchdog.WAITING and s_cfg.rejected == 1
    assert s_v2.frames_ok == 1 and s_v2.watchdog == P.Watchdog.OK
    assert s_hi.rejected == 2 and s_n5.rejected == 3 and s_n5.frames_ok == 1
    assert s_ping.rejected == 3 and s_ping.watchdog == P.Watchdog.OK
    assert s_limp.framing_errors == 1                  # the bad version
    assert s_limp.flags & P.STATUS_FLAG_LAST_LIMP
    # V7: two FRAMEs recovered, two framing errors ("garbage", the truncated copy)
    assert s_v7.frames_ok == s_limp.frames_ok + 2 and s_v7.framing_errors == 3
    assert st[-1][1].frames_ok == 4 and st[-1][1].crc_errors == 0

    pers = H.counter_pulses(run, 0)
    cyc = {what: t * 1000 * H.CYCLES_PER_US for t, _, what in plan}
    # no pulses before the first accepted FRAME, then V2's schedule exactly as cd4017.py plans it
    assert pers and pers[0].start > cyc["V2"]
    layout = CounterLayout((6,), 2400, 3000, 20000)
    want = schedule_frame(v2, layout).counters[0]
    v2_periods = [p for p in pers if p.start < cyc["V3 limp"] + 3_000 * H.CYCLES_PER_US]
    assert len(v2_periods) >= 7                        # rejected frames changed nothing
    for p in v2_periods:
        rise = edges(run, "CLK0", 1, p.start, p.start + PERIOD_CYC // 2)
        fall = edges(run, "CLK0", 0, p.start, p.start + PERIOD_CYC // 2)
        rst = edges(run, "RST0", 1, p.start, p.start + PERIOD_CYC // 2)
        rst_low = edges(run, "RST0", 0, rst[0], rst[0] + PERIOD_CYC // 2)
        assert np.max(np.abs(np.array([H.us(c - p.start) for c in rise]) - want.clock_edges_us)) <= TOL_US
        assert abs(H.us(rst[0] - p.start) - want.reset_us) <= TOL_US
        assert all(4.5 <= H.us(f - r) <= 5.5 for r, f in zip(rise, fall))      # CLOCK_HIGH_US
        assert 9.5 <= H.us(rst_low[0] - rst[0]) <= 10.5                          # RESET_WIDTH_US
    # LIMP: no clock edges and RESET held high until the V7 frames bring pulses back
    limp_from = v2_periods[-1].start + PERIOD_CYC
    back = [p for p in pers if p.start > limp_from]
    assert back and back[0].start > cyc["V7 resync"]
    assert np.max(np.abs(widths_us(back[0]) - 1500)) <= TOL_US
    assert not edges(run, "CLK0", 1, limp_from, back[0].start)
    rst_changes = [(c, v) for c, v in run.pins["RST0"] if limp_from - PERIOD_CYC < c < back[0].start]
    assert rst_changes[-2][1] == 1 and rst_changes[-1][1] == 0   # high through LIMP, low before edge 0
    assert H.us(back[0].start - rst_changes[-1][0]) < 20


# --------------------------------------------------------------------------------------------
# Watchdog fail-safe modes
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("failsafe", [P.Failsafe.HOLD, P.Failsafe.NEUTRAL, P.Failsafe.LIMP])
def test_watchdog_failsafe(firmware, tmp_path, failsafe):
    neutral = tuple(1400 + 20 * i for i in range(6))
    last = tuple(1700 - 30 * i for i in range(6))
    writes = [(5_000, P.encode_message(config_msg(failsafe, 60, neutral), 0))]
    for k in range(10):
        pulses = last if k == 9 else tuple(1600 + k for _ in range(6))
        writes.append((13_000 + 20_000 * k, P.encode_frame(k + 1, pulses)))
    writes.append((500_000, P.encode_frame(11, last[::-1])))      # one more frame after the trip
    run = H.run(firmware, writes, 800, tmp_path)
    arr = arrivals(run)
    f_cyc = [c for c, p in arr if p.type == P.MsgType.FRAME]
    pers = H.counter_pulses(run, 0)
    st = run.statuses
    trips = [(c, s) for c, s in st if s.watchdog == P.Watchdog.TRIPPED]
    # one unsolicited STATUS per trip (two trips), on top of one reply per packet
    assert len(st) == len(arr) + 2
    assert [(s.ack_seq, s.frames_ok) for _, s in trips] == [(10, 10), (11, 11)]
    for last_cyc, nxt in ((f_cyc[9], f_cyc[10]), (f_cyc[10], None)):
        after = [p for p in pers if p.start > last_cyc and (nxt is None or p.start < nxt)]
        held = last if nxt is not None else last[::-1]
        trip_c = min(c for c, s in trips if c > last_cyc)
        trip_latch = trip_c - 5_000 * H.CYCLES_PER_US
        assert 60_000 < H.us(trip_c - last_cyc) <= 60_000 + 20_000 + 6_000
        before_trip = [p for p in after if p.start - LATCH_CYC < trip_latch]
        for p in before_trip:
            assert np.max(np.abs(widths_us(p) - held)) <= TOL_US
        tripped = [p for p in after if p.start - LATCH_CYC >= trip_latch]
        span_end = nxt if nxt is not None else 800_000 * H.CYCLES_PER_US
        n_periods_tripped = int((span_end - trip_c) // PERIOD_CYC)
        if failsafe == P.Failsafe.LIMP:
            assert not tripped
            assert not edges(run, "CLK0", 1, trip_c, span_end)
            # LIMP holds the counter in reset (RST0 high, no output high) from the tripped
            # period to the end of the span: the next FRAME, or the end of the run
            held_from = trip_c + PERIOD_CYC
            assert level_at(run, "RST0", held_from) == 1
            assert not edges(run, "RST0", 0, held_from, span_end)
        else:
            want = held if failsafe == P.Failsafe.HOLD else neutral
            assert len(tripped) >= n_periods_tripped - 1
            for p in tripped:
                assert np.max(np.abs(widths_us(p) - want)) <= TOL_US
    # the frame after the first trip brought the state back to OK at once
    after_frame = [s for c, s in st if c > f_cyc[10]][0]
    assert after_frame.watchdog == P.Watchdog.OK and after_frame.frames_ok == 11
    resumed = [p for p in pers if p.start > f_cyc[10]][0]
    assert np.max(np.abs(widths_us(resumed) - last[::-1])) <= TOL_US
    assert H.us(resumed.start - f_cyc[10]) < 20_000 + 1_000


# --------------------------------------------------------------------------------------------
# Several counters
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("n, max_us, counters", [(12, 2400, None), (30, 1800, 4)])
def test_several_counters(firmware, tmp_path, n, max_us, counters):
    """Counters run their schedules in parallel from one period start, each on its own lines."""
    layout = plan_layout(n, max_us, counters=counters)
    assert layout.n_counters == (counters or 2)
    rng = np.random.default_rng(n)
    frames = [tuple(int(x) for x in rng.integers(600, max_us + 1, n)) for _ in range(40)]
    cfg = config_msg(P.Failsafe.HOLD, 100, (1200,) * n, layout.counter_channels, 600, max_us)
    writes = [(5_000, P.encode_message(cfg, 0))]
    writes += [(8_000 + 20_000 * k, P.encode_frame(k + 1, f)) for k, f in enumerate(frames)]
    run = H.run(firmware, writes, 8 + 20 * len(frames) + 25, tmp_path)
    f_cyc = [c for c, p in arrivals(run) if p.type == P.MsgType.FRAME]
    assert len(f_cyc) == len(frames)
    # reply latency: last byte of a FRAME handed to the UART -> first byte of its STATUS
    tx_c = np.array([c for c, _ in run.tx])
    lat = [H.us(tx_c[np.searchsorted(tx_c, c)] - c) for c in f_cyc]
    assert max(lat) < 3_000
    print(f"{layout.counter_channels}: STATUS reply starts {min(lat):.0f}..{max(lat):.0f} us "
          "after the FRAME's last byte")
    per_counter = [H.counter_pulses(run, c) for c in range(layout.n_counters)]
    assert len({len(x) for x in per_counter}) == 1 and len(per_counter[0]) >= len(frames)
    worst = 0.0
    for ps in zip(*per_counter):
        latch = ps[0].start - LATCH_CYC
        k = int(np.searchsorted(f_cyc, latch)) - 1
        assert latch - f_cyc[k] > SURE_CYC                          # no race in this timing
        sched = schedule_frame(frames[k], layout)
        for p, cs in zip(ps, sched.counters):
            assert abs(p.start - ps[0].start) <= H.CYCLES_PER_US    # same period start
            err = np.max(np.abs(widths_us(p) - cs.pulses_us))
            assert err <= TOL_US
            assert abs(H.us(p.ends[-1] - p.start) - cs.reset_us) <= TOL_US
            worst = max(worst, err)
    print(f"{layout.counter_channels}: worst pulse error {worst:.3f} us")


def test_counters_with_nearly_coincident_edges(firmware, tmp_path):
    """Worst case for one CPU driving four counters: single edges of different counters 1..11 us
    apart (counter c's edge c lies d us after counter 0's; edge 5 of counters 1..3 at d, 2d, 3d)."""
    layout = CounterLayout((9, 9, 9, 9), 1400, 3000, 20000)
    frames = []
    for d in (1, 2, 3, 4, 5, 6, 7, 11):
        pulses = [1000] * 9
        for c in (1, 2, 3):
            e = [0] + [1000 * j + 400 for j in range(1, 10)]
            e[c] = 1000 * c + d
            e[5] = 5000 + c * d
            pulses += list(np.diff(e))
        frames.append(tuple(int(p) for p in pulses))
    cfg = config_msg(P.Failsafe.HOLD, 1000, (1000,) * 36, layout.counter_channels, 600, 1400)
    writes = [(5_000, P.encode_message(cfg, 0))]
    writes += [(8_000 + 60_000 * k, P.encode_frame(k + 1, f)) for k, f in enumerate(frames)]
    run = H.run(firmware, writes, 8 + 60 * len(frames), tmp_path)
    f_cyc = [c for c, p in arrivals(run) if p.type == P.MsgType.FRAME]
    per_counter = [H.counter_pulses(run, c) for c in range(4)]
    worst = 0.0
    for ps in zip(*per_counter):
        k = int(np.searchsorted(f_cyc, ps[0].start - LATCH_CYC)) - 1
        sched = schedule_frame(frames[k], layout)
        for p, cs in zip(ps, sched.counters):
            err = float(np.max(np.abs(widths_us(p) - cs.pulses_us)))
            assert err <= TOL_US, (k, cs.pulses_us, widths_us(p))
            worst = max(worst, err)
    assert len(per_counter[0]) >= 2 * len(frames)
    print(f"edges 1..11 us apart on 4 counters: worst pulse error {worst:.3f} us")


def test_config_changes_the_output_period(firmware, tmp_path):
    """frame_us from CONFIG sets the period (timer TOP switched at a period boundary)."""
    pulses = (1100, 1200, 1300, 1400, 1500, 1600)
    c15 = P.ConfigMsg(100, P.Failsafe.HOLD, 3000, 600, 2400, (6,), (1500,) * 6, frame_us=15000)
    c20 = P.ConfigMsg(100, P.Failsafe.HOLD, 3000, 600, 2400, (6,), (1500,) * 6, frame_us=20000)
    writes = [(5_000, P.encode_message(c15, 0))]
    writes += [(8_000 + 15_000 * k, P.encode_frame(k + 1, pulses)) for k in range(20)]
    writes += [(310_000, P.encode_message(c20, 0))]
    writes += [(313_000 + 20_000 * k, P.encode_frame(k + 1, pulses[::-1])) for k in range(15)]
    run = H.run(firmware, writes, 620, tmp_path)
    pers = H.counter_pulses(run, 0)
    st = [s for _, s in run.statuses]
    assert [s.rejected for s in st] == [0] * len(st) and st[-1].frames_ok == 35
    cut = 310_000 * H.CYCLES_PER_US
    first, second = [p for p in pers if p.start < cut], [p for p in pers if p.start > cut]
    assert len(first) >= 18 and len(second) >= 13
    assert np.all(np.abs(np.diff([p.start for p in first]) - 15_000 * H.CYCLES_PER_US) <= 16)
    assert np.all(np.abs(np.diff([p.start for p in second]) - 20_000 * H.CYCLES_PER_US) <= 16)
    for p in first:
        assert np.max(np.abs(widths_us(p) - pulses)) <= TOL_US
    for p in second:
        assert np.max(np.abs(widths_us(p) - pulses[::-1])) <= TOL_US


def test_direct_one_pin_per_servo_build(firmware, tmp_path):
    """`make direct`: no counters, servo j on D(4+j), all pulses start at the period start."""
    cfg = config_msg(P.Failsafe.LIMP, 60, (1500,) * 8, (8,), 600, 2000)
    rng = np.random.default_rng(8)
    frames = [tuple(int(x) for x in rng.integers(600, 2001, 8)) for _ in range(30)]
    frames[5] = (1000, 1001, 1002, 1003, 1500, 1500, 1504, 2000)   # falls 1..4 us apart
    writes = [(5_000, P.encode_message(cfg, 0))]
    writes += [(8_000 + 20_000 * k, P.encode_frame(k + 1, f)) for k, f in enumerate(frames)]
    too_many = P.ConfigMsg(60, P.Failsafe.LIMP, 3000, 600, 2000, (9,), (1500,) * 9)
    writes.append((8_000 + 20_000 * 30 + 200_000, P.encode_message(too_many, 1)))
    run = H.run(firmware.direct(), writes, 8 + 20 * 30 + 250, tmp_path)
    assert run.statuses[-1][1].rejected == 1 and run.statuses[-1][1].configured  # 9 > 8 pins
    f_cyc = [c for c, p in arrivals(run) if p.type == P.MsgType.FRAME]
    lines = [H.high_pulses(run, pin) for pin in H.DIRECT_PINS]
    assert len({len(x) for x in lines}) == 1 and len(lines[0]) >= len(frames)
    worst = 0.0
    for k_period in range(len(lines[0])):
        rises = [ln[k_period][0] for ln in lines]
        assert max(rises) - min(rises) <= 2                  # one write (two port stores)
        k = int(np.searchsorted(f_cyc, rises[0] - LATCH_CYC)) - 1
        got = np.array([H.us(f - r) for r, f in (ln[k_period] for ln in lines)])
        err = float(np.max(np.abs(got - frames[k])))
        assert err <= TOL_US, (frames[k], got)
        worst = max(worst, err)
    # LIMP fail-safe after the frames stop: every line stays low
    last_fall = max(ln[-1][1] for ln in lines)
    assert H.us(last_fall - f_cyc[-1]) < 60_000 + 20_000 + 3_000
    print(f"direct build: worst pulse error {worst:.3f} us over {len(lines[0])} periods")
