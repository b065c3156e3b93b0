"""MCU emulator core: the firmware rules of docs/serial_protocol.md, with time injected."""
from __future__ import annotations

import numpy as np
import pytest

from sandswim_core.config import default_config
from servo_bridge import protocol as P
from servo_bridge.bridge import ServoBridge, make_config_msg, phase_correction
from servo_bridge.calibration import ServoCalibration
from servo_bridge.cd4017 import layout_from_config, pulses_from_edges
from servo_bridge.emulator import McuCore, McuEmulator

MS = 1_000_000
CAL = ServoCalibration.from_config(default_config())
LAYOUT = layout_from_config(default_config())


def config(failsafe="neutral", watchdog_ms=100):
    return make_config_msg(CAL, LAYOUT, watchdog_ms, failsafe)


def statuses(data: bytes) -> list[P.StatusMsg]:
    return [P.parse_message(p) for p in P.StreamDecoder().feed(data)]


def test_frame_before_config_is_rejected_and_reported():
    core = McuCore()
    st = statuses(core.receive(P.encode_frame(0, [1500] * 6), 0))
    assert len(st) == 1 and not st[0].configured and st[0].rejected == 1 and st[0].frames_ok == 0
    out, _ = core.period(0)
    assert out.pulses_us is None and out.reason == "unconfigured"


@pytest.mark.parametrize("failsafe, expect", [
    ("hold", (1600,) * 6), ("neutral", (1500,) * 6), ("limp", None)])
def test_watchdog_trips_after_timeout_with_each_failsafe(failsafe, expect):
    core = McuCore()
    st = statuses(core.receive(P.encode_message(config(failsafe, 100), 0), 0))
    assert st[-1].configured and st[-1].watchdog == P.Watchdog.WAITING
    assert core.period(0)[0].reason == "waiting"
    core.receive(P.encode_frame(1, [1600] * 6), 1 * MS)
    t, trip_at = 20 * MS, None
    while t < 400 * MS:
        out, send = core.period(t)
        if t <= 101 * MS:
            assert out.pulses_us == (1600,) * 6 and out.watchdog == P.Watchdog.OK
        if out.watchdog == P.Watchdog.TRIPPED and trip_at is None:
            trip_at = t
            tripped = statuses(send)                 # one unsolicited STATUS on the trip
            assert len(tripped) == 1 and tripped[0].watchdog == P.Watchdog.TRIPPED
            assert out.pulses_us == expect
        elif send:
            pytest.fail("STATUS sent without a trip")
        t += 20 * MS
    assert trip_at is not None and 101 * MS < trip_at <= 121 * MS
    # The next accepted frame recovers at once.
    core.receive(P.encode_frame(2, [1700] * 6), t)
    out, _ = core.period(t + 20 * MS)
    assert out.watchdog == P.Watchdog.OK and out.pulses_us == (1700,) * 6


def test_hold_after_limp_only_gives_no_pulses_and_limp_flag_stops_pulses():
    core = McuCore()
    core.receive(P.encode_message(config("hold"), 0), 0)
    core.receive(P.encode_frame(1, [1500] * 6, limp=True), 0)
    out, _ = core.period(10 * MS)
    assert out.reason == "limp" and out.pulses_us is None
    out, _ = core.period(500 * MS)
    assert out.watchdog == P.Watchdog.TRIPPED and out.pulses_us is None


def test_content_checks_and_counters():
    core = McuCore()
    core.receive(P.encode_message(config(), 0), 0)
    bad = [P.encode_frame(1, [1500] * 5),           # wrong channel count
           P.encode_frame(2, [500] + [1500] * 5),   # below min_us
           P.encode_frame(3, [2401] + [1500] * 5),  # above max_us
           P.encode_packet(0x42, 4, b""),           # unknown type
           P.encode_frame(5, [1500] * 6)[:-3] + b"\x00"]   # truncated: CRC error
    for b in bad:
        core.receive(b, 0)
    st = statuses(core.receive(P.encode_frame(9, [1500] * 6), 0))[-1]
    assert st.rejected == 4 and st.crc_errors + st.framing_errors == 1 and st.frames_ok == 1
    assert st.ack_seq == 9 and st.seq_gaps == 0           # first frame after CONFIG: no gap
    st = statuses(core.receive(P.encode_frame(12, [1500] * 6), 0))[-1]
    assert st.seq_gaps == 2 and st.frames_ok == 2


def test_output_schedule_and_targets_callback():
    got = []
    emu = McuEmulator(None, CAL, on_targets=lambda a, t: got.append((a, t)))   # fed in-process
    try:
        pulses = CAL.pulses([0.1, -0.2, 0.3, -0.4, 0.5, -0.6]).pulses_us
        emu.feed(P.encode_message(config(), 0), 0)
        emu.feed(P.encode_frame(1, pulses), 1 * MS)
        out = emu.tick(20 * MS)
        c = out.schedule.counters[0]
        assert pulses_from_edges(c.clock_edges_us, c.reset_us) == list(pulses)
        assert len(got) == 1 and got[0][1] == 20 * MS
        assert np.allclose(got[0][0], [0.1, -0.2, 0.3, -0.4, 0.5, -0.6], atol=1 / 572.96)
    finally:
        emu.close()


def test_bridge_host_failsafe_after_stale_commands():
    t = [0]
    sent = []

    class Wire:                         # an in-memory link into the emulator core
        is_open = True
        stats = None

        def __init__(self):
            self.core = McuCore()
            self.replies = b""

        def ensure_open(self):
            return True

        def write(self, data):
            sent.append(data)
            self.replies += self.core.receive(data, t[0])
            return True

        def read(self, max_bytes=4096):
            r, self.replies = self.replies, b""
            return r

    for failsafe, expect in (("hold", 1786), ("neutral", 1500), ("limp", None)):
        wire = Wire()
        br = ServoBridge(CAL, LAYOUT, wire, failsafe=failsafe, stale_after_s=0.1,
                         clock=lambda: t[0])
        assert br.tick().mode == "limp" or failsafe == "neutral"   # no command yet
        br.command([0.5] * 6)
        r = br.tick()
        assert r.mode == "command" and list(r.pulses_us) == [1786] * 6 and r.new_command
        for k in range(1, 10):
            t[0] = k * 20 * MS
            r = br.tick()
            assert r.stale == (k * 20 > 100)
            if not r.stale:
                assert r.mode == "command" and list(r.pulses_us) == [1786] * 6 and not r.new_command
        assert r.mode == failsafe
        assert (r.pulses_us is None) if expect is None else list(r.pulses_us) == [expect] * 6
        st = br.stats()
        # a tick reads the replies after its own FRAME went out: the last STATUS counts all 11
        assert st.link_up and st.mcu.frames_ok == 11 == br.frames_sent and st.mcu.configured
        last = wire.core.latest_frame
        assert last.limp == (failsafe == "limp")
        t[0] = 0


def test_twelve_servos_on_two_counters():
    from sandswim_core.config import from_mapping

    cfg = from_mapping({"robot": {"segments": 13}, "wave": {"motors": 12}})
    cal = ServoCalibration.from_config(cfg)
    layout = layout_from_config(cfg)
    assert layout.counter_channels == (6, 6)
    core = McuCore()
    core.receive(P.encode_message(make_config_msg(cal, layout, 100, "limp"), 0), 0)
    pulses = [600 + 150 * i for i in range(12)]
    st = statuses(core.receive(P.encode_frame(1, pulses), 0))[-1]
    assert st.frames_ok == 1 and st.rejected == 0
    out, _ = core.period(MS)
    a, b = out.schedule.counters
    assert a.joints == tuple(range(1, 7)) and b.joints == tuple(range(7, 13))
    assert pulses_from_edges(a.clock_edges_us, a.reset_us) + \
        pulses_from_edges(b.clock_edges_us, b.reset_us) == pulses
    # The MCU checks capacity itself: 9 channels on one counter fit only with short pulses.
    core = McuCore()
    tight = P.ConfigMsg(100, P.Failsafe.LIMP, 3000, 600, 2400, (9, 3), (1500,) * 12)
    core.receive(P.encode_message(tight, 0), 0)
    st = statuses(core.receive(P.encode_frame(1, [1500] * 12), 0))[-1]
    assert st.frames_ok == 1 and st.rejected == 0              # 9 x 1500 + 3000 <= 20000
    st = statuses(core.receive(P.encode_frame(2, [2400] * 12), 0))[-1]
    assert st.frames_ok == 1 and st.rejected == 1              # 9 x 2400 > 20000 - 3000


def test_phase_lock_converges_to_the_lead_with_bounded_slew():
    """Simulated: commands every 20 ms at phase 7.3 ms; the heartbeat starts at phase 0."""
    period, lead = 20 * MS, 3 * MS
    tick, cmd_phase = 0, 7_300_000
    lat = []
    for k in range(400):
        # the newest command at or before this tick
        last_cmd = ((tick - cmd_phase) // period) * period + cmd_phase
        latency = tick - last_cmd
        lat.append(latency)
        shift = phase_correction(latency, lead, period)
        assert abs(shift) <= 100_000                       # period error from the lock <= 0.1 ms
        tick += period + shift
    assert abs(lat[0] - 12_700_000) < 1000                 # started 12.7 ms late
    assert all(abs(x - lead) < 50_000 for x in lat[-50:])  # locked at 3 ms
    assert phase_correction(19 * MS, lead, period) > 0     # just missed: wait a little longer
    assert phase_correction(4 * MS, lead, period) < 0      # waited too long: come earlier
    assert phase_correction(lead, lead, period) == 0


def test_config_with_unusable_neutral_is_rejected():
    core = McuCore()
    bad = P.ConfigMsg(100, P.Failsafe.NEUTRAL, 3000, 600, 2400, (6,), (1500,) * 5 + (2500,))
    st = statuses(core.receive(P.encode_message(bad, 0), 0))[-1]
    assert st.rejected == 1 and not st.configured
    tight = P.ConfigMsg(100, P.Failsafe.NEUTRAL, 3000, 600, 2400, (9,), (2400,) * 9)
    st = statuses(core.receive(P.encode_message(tight, 1), 0))[-1]
    assert st.rejected == 2 and not st.configured
