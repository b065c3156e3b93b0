"""Bridge -> emulator over a real pseudo-terminal: exact round trip, corruption, unplug/replug."""
from __future__ import annotations

import json
import random
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import serial

from sandswim_core.config import default_config
from servo_bridge import protocol as P
from servo_bridge.bridge import Heartbeat, ServoBridge, make_config_msg
from servo_bridge.calibration import ServoCalibration
from servo_bridge.cd4017 import layout_from_config, pulses_from_edges
from servo_bridge.emulator import McuEmulator
from servo_bridge.link import SerialLink

CFG = default_config()
CAL = ServoCalibration.from_config(CFG)
LAYOUT = layout_from_config(CFG)


def wait_for(cond, timeout=5.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.005)
    return cond()


@pytest.fixture
def emulator(tmp_path):
    outputs, targets = [], []
    emu = McuEmulator(None, CAL, on_output=outputs.append,
                      on_targets=lambda a, t: targets.append((a.copy(), t)),
                      link_path=str(tmp_path / "mcu"))
    emu.core.frame_log = []
    emu.outputs, emu.targets = outputs, targets
    emu.start()
    yield emu
    emu.close()


def test_round_trip_every_frame_and_pulse_exact(emulator):
    link = SerialLink(emulator.link_path)
    bridge = ServoBridge(CAL, LAYOUT, link, stale_after_s=1.0)
    sent = []
    rng = np.random.default_rng(1)
    def record(r):
        if r.sent:
            sent.append((r.seq, None if r.pulses_us is None else tuple(r.pulses_us)))

    bridge.command(rng.uniform(-1.7, 1.7, 6))
    hb = Heartbeat(bridge, on_tick=record)
    hb.start()
    def angles():                                        # beyond the limits, and NaN/inf too
        a = rng.uniform(-1.7, 1.7, 6)
        if rng.random() < 0.15:
            a[rng.integers(6)] = rng.choice([np.nan, np.inf, -np.inf, 1e300])
        return a

    t_end = time.monotonic() + 1.5
    while time.monotonic() < t_end:                      # commands at ~200 Hz, frames at 50 Hz
        bridge.command(angles())
        time.sleep(0.005)
    hb.stop()
    for _ in range(500):                                 # and a fast burst, back to back
        bridge.command(angles())
        record(bridge.tick())
        time.sleep(0.0003)
    assert wait_for(lambda: len(emulator.core.frame_log) >= len(sent))
    got = [(seq, None if limp else pulses) for seq, pulses, limp, _ in emulator.core.frame_log]
    assert got == sent and len(sent) > 560
    assert all(p is None or (min(p) >= 600 and max(p) <= 2400) for _, p in sent)
    assert link.stats.short_writes == 0
    bridge.poll()
    st = bridge.stats()
    assert st.mcu.crc_errors == 0 and st.mcu.rejected == 0 and st.mcu.seq_gaps == 0
    assert st.mcu.frames_ok == len(sent) and st.link_up
    # What the emulated counters produced: every period's pulses are a frame that was sent,
    # the clock edges reproduce them, and the targets handed on are their angles.
    sent_pulses = {p for _, p in sent}
    produced = [o for o in emulator.outputs if o.pulses_us is not None]
    assert len(produced) > 50
    for o in produced:
        assert o.pulses_us in sent_pulses
        edges = [pulses_from_edges(c.clock_edges_us, c.reset_us) for c in o.schedule.counters]
        assert sum(edges, []) == list(o.pulses_us)
    angles, _ = emulator.targets[-1]
    assert np.allclose(CAL.pulses(angles).pulses_us, produced[-1].pulses_us)
    link.close()


class CorruptingLink(SerialLink):
    """Corrupts, drops and inserts bytes in what it writes; records which frames went intact."""

    def __init__(self, *a, seed=0, **kw):
        super().__init__(*a, **kw)
        self.rng = random.Random(seed)
        self.intact: list[bytes] = []

    def write(self, data: bytes) -> bool:
        b = bytearray(data)
        if self.rng.random() < 0.4:
            for _ in range(self.rng.randint(1, 3)):
                kind, pos = self.rng.choice("fdi"), self.rng.randrange(len(b))
                if kind == "f":
                    b[pos] ^= self.rng.randint(1, 255)
                elif kind == "d":
                    del b[pos]
                else:
                    b.insert(pos, self.rng.randint(0, 255))
        else:
            self.intact.append(bytes(data))
        if self.rng.random() < 0.05:                     # line noise between packets
            b += bytes(self.rng.randint(0, 255) for _ in range(self.rng.randint(1, 20)))
        return super().write(bytes(b))


def test_corrupted_stream_over_pty_recovers_every_intact_frame(emulator):
    link = CorruptingLink(emulator.link_path, seed=3)
    bridge = ServoBridge(CAL, LAYOUT, link, stale_after_s=10.0)
    rng = np.random.default_rng(2)
    bridge.tick()
    link.intact.clear()                                  # the CONFIG may have been mangled:
    link.write = SerialLink.write.__get__(link)          # resend it cleanly, then corrupt
    link.write(P.encode_message(bridge.config_msg, 60000))
    link.write = CorruptingLink.write.__get__(link)
    sent = {}
    for _ in range(2000):
        bridge.command(rng.uniform(-1.5, 1.5, 6))
        r = bridge.tick()
        sent[r.seq] = tuple(r.pulses_us)
        time.sleep(0.0002)
    intact = {pk.seq for w in link.intact for pk in P.StreamDecoder().feed(w)
              if pk.type == P.MsgType.FRAME}
    assert wait_for(lambda: {s for s, *_ in emulator.core.frame_log} >= intact, 10)
    log = emulator.core.frame_log
    assert all(sent[seq] == pulses for seq, pulses, _, _ in log)      # nothing corrupt accepted
    assert len(intact) > 1000 and len(log) >= len(intact)
    dec = emulator.core.decoder
    print(f"intact {len(intact)}, accepted {len(log)}, crc {dec.crc_errors}, "
          f"framing {dec.framing_errors}, rejected {emulator.core.rejected}")
    assert dec.crc_errors + dec.framing_errors > 300
    assert emulator.core.rejected + dec.crc_errors + dec.framing_errors + dec.overflows > 0
    link.close()


def test_unplug_trips_failsafe_and_replug_recovers(emulator):
    link = SerialLink(emulator.link_path, reconnect_s=0.05)
    bridge = ServoBridge(CAL, LAYOUT, link, stale_after_s=5.0, watchdog_ms=100,
                         mcu_failsafe="neutral", reply_timeout_s=0.2)
    hb = Heartbeat(bridge).start()
    try:
        bridge.command([0.6] * 6)
        assert wait_for(lambda: bridge.stats().link_up and emulator.outputs
                        and emulator.outputs[-1].pulses_us == (1844,) * 6)
        t_unplug = time.monotonic_ns()
        emulator.unplug()
        assert wait_for(lambda: not bridge.stats().port_open, 5)
        assert wait_for(lambda: emulator.outputs[-1].reason == "neutral", 5)
        trip = next(o for o in emulator.outputs if o.t_ns > t_unplug and o.reason == "neutral")
        assert (trip.t_ns - t_unplug) / 1e6 <= 100 + 20 + 5      # watchdog + one period
        assert trip.pulses_us == (1500,) * 6
        time.sleep(0.2)
        assert not bridge.stats().link_up
        emulator.replug()
        assert wait_for(lambda: bridge.stats().link_up, 5)
        assert wait_for(lambda: emulator.outputs[-1].pulses_us == (1844,) * 6, 5)
        assert link.stats.connects == 2 and link.stats.losses == 1
    finally:
        hb.stop()
        link.close()


def test_emulate_mcu_cli_answers_over_its_pty():
    exe = str(Path(sys.executable).with_name("sandswim"))
    proc = subprocess.Popen([exe, "emulate-mcu", "--duration", "20", "--jsonl", "--quiet"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        path = proc.stdout.readline().strip()
        assert path.startswith("/dev/pts/"), path
        ser = serial.Serial(path, 115200, timeout=1)
        ser.write(P.encode_message(make_config_msg(CAL, LAYOUT, 100, "limp"), 0))
        ser.write(P.encode_frame(1, [1000, 1250, 1500, 1750, 2000, 2400]))
        dec, st = P.StreamDecoder(), []
        end = time.monotonic() + 5
        while len(st) < 2 and time.monotonic() < end:
            st += [P.parse_message(p) for p in dec.feed(ser.read(64))]
        assert st[-1].frames_ok == 1 and st[-1].configured
        rec = None
        while time.monotonic() < end:
            rec = json.loads(proc.stdout.readline())
            if rec["reason"] == "frame":
                break
        assert rec["clock_edges_us"] == [0, 1000, 2250, 3750, 5500, 7500]
        assert rec["reset_us"] == 9900
        ser.close()
    finally:
        proc.terminate()
        proc.wait(timeout=10)
