"""Eq. 3, the live generator's ramps and continuity, A/lambda <-> beta0, safety checks."""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.safety import check_range, check_speed, check_wave, joint_limits, speed_limit
from sandswim_core.wave import amplitude_for_ratio, amplitude_ratio, wave_shape
from controller.wave import State, WaveGenerator
from sandswim_core.wave import eq3
from sandswim_core.config import default_config
from sandswim_core.errors import SafetyError, UserError

DT = 0.02


def test_eq3_matches_the_formula_elementwise():
    t = np.arange(50) * DT
    got = eq3(t, 6, 1.0, 1.0, 1.15)
    for k, tk in enumerate(t):
        for i in range(1, 7):
            assert got[k, i - 1] == pytest.approx(1.15 * math.sin(2 * math.pi * i / 6 - 2 * math.pi * tk), abs=1e-12)


def test_wave_travels_head_to_tail():
    # a crest at joint i at time t reaches joint i+1 a time 1/(N f xi) later
    N, f = 6, 1.0
    t = np.linspace(0, 1, 2001)
    a = eq3(t, N, 1.0, f, 1.0)
    t_peak = [t[np.argmax(a[:, i])] for i in range(N)]
    lags = np.diff(t_peak) % 1.0
    assert np.allclose(lags, 1 / N, atol=1e-3)


def test_generator_without_ramp_is_eq3():
    g = WaveGenerator(6, 1.0, 0.8, 1.1, ramp_cycles=0)
    g.start(0.0)
    for k in range(100):
        assert np.allclose(g.angles(k * DT), eq3(k * DT, 6, 1.0, 0.8, 1.1), atol=1e-12)


def test_ramp_in_is_smooth_and_reaches_full_amplitude():
    g = WaveGenerator(6, 1.0, 1.0, 1.0, ramp_cycles=1.0)
    g.start(0.0)
    a = np.array([g.angles(k * DT) for k in range(200)])
    assert np.allclose(a[0], 0.0)
    steps = np.abs(np.diff(a, axis=0)).max()
    assert steps <= 2 * math.pi * 1.0 * 1.0 * DT * 1.6  # ramp adds at most ~1.5x d/dt of the envelope
    assert np.allclose(a[150], eq3(150 * DT, 6, 1.0, 1.0, 1.0), atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(f1=st.floats(0.1, 3.0), f2=st.floats(0.1, 3.0), b1=st.floats(0.0, 1.5), b2=st.floats(0.0, 1.5),
       k_change=st.integers(1, 120))
def test_frequency_and_amplitude_changes_never_jump(f1, f2, b1, b2, k_change):
    g = WaveGenerator(6, 1.0, f1, b1, ramp_cycles=0.5)
    g.start(0.0)
    prev = g.angles(0.0)
    bound = 2 * math.pi * max(f1, f2) * max(b1, b2) * DT
    for k in range(1, 250):
        t = k * DT
        if k == k_change:
            g.set_frequency(f2, t)
            g.set_amplitude(b2, t)
        cur = g.angles(t)
        # the smoothstep amplitude ramp adds 1.5*|db|/T_ramp*DT at most
        ramp_term = 1.5 * abs(b2 - b1) / (0.5 / min(f1, f2)) * DT
        assert np.abs(cur - prev).max() <= bound + ramp_term + 1e-12
        prev = cur


def test_frequency_change_keeps_phase_continuous():
    g = WaveGenerator(6, 1.0, 1.0, 1.0, ramp_cycles=0)
    g.start(0.0)
    before = g.angles(0.5)
    g.set_frequency(2.0, 0.5)
    assert np.allclose(g.angles(0.5), before, atol=1e-12)
    # afterwards the phase advances at the new rate
    assert g.phase(0.75) - g.phase(0.5) == pytest.approx(2 * math.pi * 2.0 * 0.25)


def test_pause_holds_pose_and_resume_continues():
    g = WaveGenerator(6, 1.0, 1.0, 1.0, ramp_cycles=0)
    g.start(0.0)
    held = g.angles(0.3)
    assert g.pause(0.3)
    assert np.allclose(g.angles(5.0), held)
    assert g.resume(5.0)
    assert np.allclose(g.angles(5.0), held)
    assert np.allclose(g.angles(5.1), eq3(0.4, 6, 1.0, 1.0, 1.0))
    assert not g.resume(5.2)


def test_stop_ramps_out_to_a_straight_body():
    g = WaveGenerator(6, 1.0, 1.0, 1.0, ramp_cycles=0.5)
    g.start(0.0)
    assert g.stop(2.0)
    assert g.state == State.STOPPING
    assert np.abs(g.angles(2.0)).max() > 0.5
    assert np.allclose(g.angles(2.6), 0.0)
    assert g.state == State.STOPPED
    assert not g.stop(3.0)


def test_output_clamped_to_limits():
    lo, hi = np.full(6, -0.5), np.full(6, 0.5)
    g = WaveGenerator(6, 1.0, 1.0, 1.2, ramp_cycles=0, limits=(lo, hi))
    g.start(0.0)
    a = np.array([g.angles(k * DT) for k in range(50)])
    assert a.max() <= 0.5 and a.min() >= -0.5
    assert a.max() == 0.5


@pytest.mark.parametrize("motors,periods", [(6, 1.0), (4, 1.0), (12, 1.5), (48, 1.0), (6, 0.5)])
def test_amplitude_ratio_roundtrip(motors, periods):
    for ratio in (0.05, 0.1):
        b = amplitude_for_ratio(ratio, motors, periods)
        assert amplitude_ratio(b, motors, periods) == pytest.approx(ratio, abs=1e-8)


def test_seed_robot_ratio_0_2_is_beta0_1_15():
    assert amplitude_for_ratio(0.2, 6, 1.0) == pytest.approx(1.15, abs=0.01)


def test_shape_scales_with_body_length_but_ratio_does_not():
    a = wave_shape(1.0, 6, 1.0, body_length=0.48)
    b = wave_shape(1.0, 6, 1.0, body_length=0.96)
    assert b["wavelength"] == pytest.approx(2 * a["wavelength"])
    assert b["ratio"] == pytest.approx(a["ratio"])


def test_unreachable_ratio_is_refused():
    with pytest.raises(UserError, match="not reachable"):
        amplitude_for_ratio(0.9, 6, 1.0)
    with pytest.raises(UserError):
        amplitude_for_ratio(float("nan"), 6, 1.0)


def test_speed_check_refuses_and_says_what_fits():
    cfg = default_config().with_changes(wave={"frequency": 2.0, "amplitude": 1.15})
    with pytest.raises(SafetyError) as e:
        check_speed(cfg.wave, cfg.servo)
    msg = str(e.value)
    f_max = speed_limit(cfg.servo) / (2 * math.pi * 1.15)
    assert f"frequency <= {f_max:.4g} Hz" in msg
    assert "amplitude <=" in msg
    assert check_speed(cfg.wave, cfg.servo, allow_saturation=True) > speed_limit(cfg.servo)


def test_speed_limit_follows_supply_voltage():
    cfg = default_config()
    assert speed_limit(cfg.servo) == pytest.approx(7.48, abs=0.01)
    low = cfg.with_changes(servo={"supply_voltage": 6.0})
    assert speed_limit(low.servo) == pytest.approx(math.pi / 3 / 0.17)
    # the seed wave at 1 Hz, A/lambda = 0.2 fits at 7.4 V but not at 6.0 V
    check_wave(cfg.wave, cfg.servo)
    with pytest.raises(SafetyError):
        check_wave(low.wave, low.servo)


def test_range_check_uses_the_calibration():
    cfg = default_config().with_changes(servo={"calibration": {"center_us": 1500, "us_per_rad": 572.96,
                                                               "min_us": 1000, "max_us": 2000}})
    lo, hi = joint_limits(cfg.servo)
    assert hi[0] == pytest.approx(500 / 572.96)
    with pytest.raises(SafetyError, match="joint_1 reaches only"):
        check_range(1.0, cfg.servo)
    check_range(0.8, cfg.servo)
