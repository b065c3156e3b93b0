"""Swimming measures of a run (CONTRACT §2): the one definition, for simulated and tracked runs.

* :func:`analysis_window`: the whole wave cycles after the ramp that a run covers;
* :func:`whole_cycle_speed`: the net displacement of the body over whole cycles, projected on the
  mean heading (forward) and its left normal (lateral), divided by their duration;
* :func:`wave_efficiency`: ``eta = v / (f * lambda)``;
* :func:`noise_sigma`: white tracking noise of a track from its third differences;
* :func:`eta_fit`: the seed's Fig. 7 fit, speed proportional to frequency.

Units: s, Hz, m, m/s, rad.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np


@dataclass(frozen=True)
class Window:
    """Whole cycles [t0, t1] (s) of a run used for the measures (``cycles`` of them, >= 0)."""

    t0: float
    t1: float
    cycles: int


def analysis_window(end: float, frequency: float, ramp_cycles: float) -> Window:
    """The whole cycles at ``frequency`` Hz after a ramp of ``ramp_cycles`` cycles that starts at
    t = 0, up to ``end`` s. ``cycles`` is 0 (and t1 = t0) when not one whole cycle fits: the
    caller decides whether that is an error."""
    t0 = ramp_cycles / frequency
    span = float(end) - t0
    cycles = max(int(math.floor(span * frequency + 1e-6)), 0)
    return Window(t0, t0 + cycles / frequency, cycles)


def whole_cycle_speed(displacement, heading: float, duration: float) -> tuple[float, float]:
    """(forward, lateral) speed (m/s): the net displacement (2,) m over ``duration`` s projected
    on the mean ``heading`` (rad) and on its left normal."""
    d = displacement
    fwd = d[0] * math.cos(heading) + d[1] * math.sin(heading)
    lat = -d[0] * math.sin(heading) + d[1] * math.cos(heading)
    return fwd / duration, lat / duration


def wave_efficiency(speed: float, frequency: float, wavelength: float) -> float:
    """``eta = v / (f * lambda)`` (speed m/s, frequency Hz, wavelength m)."""
    return speed / (frequency * wavelength)


def noise_sigma(xy: np.ndarray, floor: float = 0.0) -> float:
    """Robust white-noise sigma (m per coordinate) of a track (T, 2), at least ``floor``.

    From third differences: a white noise of sigma gives var = 20 sigma^2, while the swimming
    motion, a few Hz, contributes < 0.1 mm at 100 fps; the median absolute deviation makes it
    robust to the odd outlier. Fewer than 4 differences: ``floor``."""
    d3 = np.diff(np.asarray(xy, float), n=3, axis=0).reshape(-1)
    if d3.size < 4:
        return floor
    mad = float(np.median(np.abs(d3 - np.median(d3))))
    return max(1.4826 * mad / math.sqrt(20.0), floor)


def eta_fit(frequencies: Sequence[float], speeds: Sequence[float],
            wavelengths: Sequence[float]) -> dict:
    """Least-squares line through the origin of speed against frequency: ``slope_m`` (m),
    ``mean_wavelength`` (m) and ``eta`` = slope / mean wavelength (the seed's Fig. 7 fit)."""
    lam = sum(wavelengths) / len(wavelengths)
    slope = sum(a * b for a, b in zip(frequencies, speeds)) / sum(a * a for a in frequencies)
    return {"slope_m": slope, "mean_wavelength": lam, "eta": slope / lam}
