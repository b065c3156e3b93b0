"""The swimming measures of sandswim_core.measures on motions whose answer is known by hand."""
from __future__ import annotations

import math

import numpy as np
import pytest

from sandswim_core.measures import (analysis_window, eta_fit, noise_sigma, wave_efficiency,
                                    whole_cycle_speed)


def test_analysis_window_is_the_whole_cycles_after_the_ramp():
    win = analysis_window(3.52, 1.0, 0.5)         # ramp to 0.5 s, then 3.02 s: 3 whole cycles
    assert (win.t0, win.t1, win.cycles) == (0.5, 3.5, 3)
    win = analysis_window(1.0 + 2.0 / 1.5, 1.5, 1.5)   # exactly 2 cycles (float rounding kept)
    assert win.cycles == 2 and win.t1 == pytest.approx(1.0 + 2 / 1.5)
    short = analysis_window(0.8, 1.0, 0.5)
    assert short.cycles == 0 and short.t1 == short.t0


def test_whole_cycle_speed_projects_on_the_heading():
    heading = math.radians(30)
    u = np.array([math.cos(heading), math.sin(heading)])
    nrm = np.array([-u[1], u[0]])
    fwd, lat = whole_cycle_speed(0.3 * u + 0.02 * nrm, heading, 2.0)
    assert fwd == pytest.approx(0.15) and lat == pytest.approx(0.01)


def test_wave_efficiency_is_speed_over_wave_speed():
    assert wave_efficiency(0.1, 2.0, 0.25) == pytest.approx(0.2)


def test_noise_sigma_finds_white_noise_under_a_smooth_motion():
    rng = np.random.default_rng(4)
    t = np.arange(0, 5, 0.01)
    smooth = np.stack([0.05 * t, 0.02 * np.sin(2 * np.pi * t)], axis=1)
    for sigma in (0.0003, 0.001):
        est = noise_sigma(smooth + rng.normal(0, sigma, smooth.shape))
        assert est == pytest.approx(sigma, rel=0.1)
    assert noise_sigma(smooth, floor=1e-4) == pytest.approx(1e-4)   # no noise: the floor
    assert noise_sigma(smooth[:5], floor=0.5) == 0.5                  # too short


def test_eta_fit_recovers_a_line_through_the_origin():
    f = [0.25, 0.5, 1.0]
    fit = eta_fit(f, [0.04 * x for x in f], [0.2, 0.2, 0.2])
    assert fit["slope_m"] == pytest.approx(0.04) and fit["eta"] == pytest.approx(0.2)


def test_commanded_wavelength_is_the_shape_of_the_configured_wave():
    from sandswim_core.config import default_config
    from sandswim_core.wave import amplitude_ratio, commanded_wavelength, wave_shape

    cfg = default_config()
    w = cfg.wave
    lam = commanded_wavelength(cfg)
    shape = wave_shape(w.amplitude, w.motors, w.periods, cfg.robot.length)
    assert lam == shape["wavelength"]
    # scale free: A/lambda of the unit chain is the robot's
    assert shape["ratio"] == pytest.approx(amplitude_ratio(w.amplitude, w.motors, w.periods))
    # a straight chain 0.48 m long with xi = 1 has lambda < 0.48 m once it bends
    assert 0.3 < lam < cfg.robot.length
