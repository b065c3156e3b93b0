"""Angle -> pulse maps: limits hold for every input, NaN/inf are safe, clamps are reported."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sandswim_core.config import Calibration, default_config, from_mapping
from sandswim_core.errors import UserError
from servo_bridge.calibration import ServoCalibration

any_float = st.floats(allow_nan=True, allow_infinity=True, width=64)


@st.composite
def calibrations(draw):
    n = draw(st.integers(1, 8))
    cals = []
    for _ in range(n):
        lo = draw(st.floats(100, 2000))
        hi = draw(st.floats(lo + 1.5, 3000))
        centre = draw(st.floats(lo, hi))
        off = draw(st.floats(lo - centre, hi - centre))
        cals.append(Calibration(center_us=centre - 0.0, us_per_rad=draw(st.floats(1, 5000)),
                                min_us=lo, max_us=hi, direction=draw(st.sampled_from([1, -1])),
                                offset_us=off))
    return ServoCalibration(cals)


@settings(max_examples=600, deadline=None, derandomize=True)
@given(cal=calibrations(), data=st.data())
def test_pulses_never_leave_limits(cal, data):
    angles = data.draw(st.lists(any_float, min_size=cal.n, max_size=cal.n))
    prev = data.draw(st.none() | st.lists(st.integers(-10_000, 10_000), min_size=cal.n,
                                          max_size=cal.n))
    res = cal.pulses(angles, previous_us=prev)
    assert res.pulses_us.dtype.kind == "i"
    assert np.all(res.pulses_us >= cal.min_us) and np.all(res.pulses_us <= cal.max_us)
    assert np.all(res.pulses_us >= [c.min_us for c in cal.calibrations])
    assert np.all(res.pulses_us <= [c.max_us for c in cal.calibrations])
    bad = {c.joint for c in res.clamped if c.reason == "not finite"}
    assert bad == {i + 1 for i, a in enumerate(angles) if not math.isfinite(a)}
    for i, a in enumerate(angles):
        if not math.isfinite(a):
            expect = cal.neutral_us[i] if prev is None else np.clip(prev[i], cal.min_us[i],
                                                                     cal.max_us[i])
            assert res.pulses_us[i] == expect


def test_default_map_and_inverse():
    cal = ServoCalibration.from_config(default_config())
    res = cal.pulses([0.0, 0.5, -0.5, 1.0, -1.0, 0.0])
    assert list(res.pulses_us) == [1500, 1786, 1214, 2073, 927, 1500]
    assert res.clamped == ()
    assert np.allclose(cal.angles(res.pulses_us), [0, 0.5, -0.5, 1, -1, 0], atol=1 / 572.96)


def test_clamp_reported_with_joint_and_requested_angle():
    cal = ServoCalibration.from_config(default_config())
    res = cal.pulses([0, 0, 2.0, 0, -1.7, 0])
    assert list(res.pulses_us[[2, 4]]) == [2400, 600]
    assert [(c.joint, c.requested_rad, c.reason) for c in res.clamped] == [
        (3, 2.0, "above max_us"), (5, -1.7, "below min_us")]
    assert "joint_3" in res.clamped[0].describe() and "2 rad" in res.clamped[0].describe()


def test_nan_holds_last_pulse_then_neutral():
    cal = ServoCalibration.from_config(default_config())
    prev = cal.pulses([0.3] * 6).pulses_us
    res = cal.pulses([float("nan"), float("inf"), -float("inf"), 0.3, 0.3, 0.3], previous_us=prev)
    assert list(res.pulses_us) == list(prev)
    assert [c.joint for c in res.clamped] == [1, 2, 3]
    assert list(cal.pulses([float("nan")] * 6).pulses_us) == [1500] * 6


def test_direction_and_offset_per_joint():
    cfg = from_mapping({"servo": {"calibration": [
        {"center_us": 1500, "us_per_rad": 500, "min_us": 900, "max_us": 2100, "direction": -1,
         "offset_us": 20}] + [{"center_us": 1500, "us_per_rad": 500, "min_us": 900,
                               "max_us": 2100}] * 5}})
    cal = ServoCalibration.from_config(cfg)
    assert list(cal.pulses([0.2] * 6).pulses_us) == [1420] + [1600] * 5
    assert cal.neutral_us[0] == 1520
    assert np.isclose(cal.angles([1420] * 6)[0], 0.2)
    lo, hi = cal.angle_limits()
    assert np.isclose(lo[0], -1.16) and np.isclose(hi[0], 1.24)


def test_wrong_count_is_a_user_error():
    cal = ServoCalibration.from_config(default_config())
    with pytest.raises(UserError, match="6 servos"):
        cal.pulses([0.0] * 5)
