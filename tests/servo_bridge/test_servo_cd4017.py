"""CD4017 frame schedule, capacity checks and the `sandswim frame` command."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sandswim_core.config import default_config
from servo_bridge.cd4017 import (MAX_COUNTERS, FrameCapacityError, channels_per_counter,
                                 layout_from_config, plan_layout, pulses_from_edges,
                                 schedule_frame)

SANDSWIM = [str(Path(sys.executable).with_name("sandswim"))]


#: The most 2400 us channels the supported counters carry (4 counters x 7 = 28).
MAX_CHANNELS_2400 = MAX_COUNTERS * channels_per_counter(2400)


@settings(max_examples=300, deadline=None, derandomize=True)
@given(pulses=st.lists(st.integers(500, 2400), min_size=1, max_size=MAX_CHANNELS_2400))
def test_edges_reproduce_every_pulse(pulses):
    layout = plan_layout(len(pulses), 2400)
    sched = schedule_frame(pulses, layout)
    got = []
    for c in sched.counters:
        assert c.clock_edges_us[0] == 0                       # frame start
        assert list(c.clock_edges_us) == sorted(c.clock_edges_us)
        assert len(c.clock_edges_us) == len(c.pulses_us) <= 9
        assert c.gap_us == 20000 - c.reset_us and c.gap_us >= 3000 and c.gap_us > max(c.pulses_us)
        got += pulses_from_edges(c.clock_edges_us, c.reset_us)
    assert got == pulses


def test_one_channel_past_capacity_is_refused():
    assert MAX_CHANNELS_2400 == 28
    assert len(plan_layout(MAX_CHANNELS_2400, 2400).counter_channels) == MAX_COUNTERS
    with pytest.raises(FrameCapacityError, match=r"counters: 1..4 are supported \(29 channels need 5\)"):
        plan_layout(MAX_CHANNELS_2400 + 1, 2400)


def test_six_servo_frame_numbers():
    sched = schedule_frame([1000, 1250, 1500, 1750, 2000, 2400], layout_from_config(default_config()))
    d = sched.to_json_dict()
    assert d["clock_edges_us"] == [0, 1000, 2250, 3750, 5500, 7500]
    assert d["reset_us"] == 9900 and d["frame_us"] == 20000 and d["gap_us"] == 10100


def test_capacity_messages_say_what_fits():
    with pytest.raises(FrameCapacityError, match=r"at most 9 channels per counter.*use 2 counters"):
        plan_layout(12, 1500, counters=1)
    with pytest.raises(FrameCapacityError, match=r"use 2 counters, or limit pulses to <= 2125 us"):
        plan_layout(8, 2400, counters=1)
    with pytest.raises(FrameCapacityError, match="longer than the longest pulse"):
        plan_layout(6, 2400, gap_us=2000)
    with pytest.raises(FrameCapacityError, match="limit pulses"):
        plan_layout(1, 2400, gap_us=18000)
    assert plan_layout(9, 1500).counter_channels == (9,)
    assert plan_layout(12, 2400).counter_channels == (6, 6)
    assert plan_layout(13, 2400).counter_channels == (7, 6)
    layout = plan_layout(6, 1500)
    with pytest.raises(FrameCapacityError, match="gap"):
        schedule_frame([2400] * 6 + [], plan_layout(6, 1500, gap_us=6000))
    with pytest.raises(FrameCapacityError, match="7 pulses"):
        schedule_frame([1500] * 7, layout)


def _frame(*args):
    return subprocess.run(SANDSWIM + ["frame", *args], capture_output=True, text=True, timeout=60)


def test_frame_cli_json(tmp_path):
    r = _frame("--angles", "0,0.5,-0.5,1,-1,3", "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert d["pulses_us"] == [1500, 1786, 1214, 2073, 927, 2400]
    assert d["clock_edges_us"] == [0, 1500, 3286, 4500, 6573, 7500]
    assert d["reset_us"] == 9900 and d["frame_us"] == 20000
    assert d["clamped"] == [{"joint": 6, "requested_rad": 3.0, "pulse_us": 2400,
                             "reason": "above max_us"}]
    assert "joint_6" in r.stderr
    cfg = tmp_path / "run.yaml"
    cfg.write_text("servo: {calibration: {center_us: 1500, us_per_rad: 1000, min_us: 1000, "
                   "max_us: 2000, direction: -1}}\n")
    d = json.loads(_frame("--angles", "0.1,0,0,0,0,0", "--config", str(cfg), "--json").stdout)
    assert d["pulses_us"][0] == 1400


def test_frame_cli_many_servos_and_errors():
    d = json.loads(_frame("--angles", ",".join(["0"] * 12), "--json").stdout)
    assert len(d["counters"]) == 2 and d["clock_edges_us"] == [[0, 1500, 3000, 4500, 6000, 7500]] * 2
    r = _frame("--angles", ",".join(["0"] * 12), "--counters", "1", "--json")
    assert r.returncode == 2 and "use 2 counters" in r.stderr and "Traceback" not in r.stderr
    r = _frame("--angles", "0,x", "--json")
    assert r.returncode == 2 and "comma-separated" in r.stderr
