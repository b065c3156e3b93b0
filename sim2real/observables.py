"""Observables of a run, the same for a recording and for its model replay, and their noise.

Everything here works on the head and tail marker tracks (container frame, m) and the commands:

* :func:`recording_sigma`: tracking noise per coordinate (m) from the data's high-frequency
  residual (``sandswim_core.measures.noise_sigma``, third differences).
* :func:`estimate_delay`: the command delay (s) that best aligns the nominal replay in time with
  the measurement (estimated first, before any effect is fitted).
* :func:`run_observables`: forward speed, heading drift, head-tail distance, and per harmonic
  (1f, 2f, 3f) the lateral amplitude and phase (relative to the commands) of the head and tail
  markers, over the whole cycles after the ramp; each with a standard error from the noise.
* :func:`compare`: measured minus model per observable with a z-score against the noise (plus a
  small model-resolution floor so that numerical differences of the simulator are not "found").

Units: m, s, rad, Hz; speeds m/s; drift rad/s.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sandswim_core import measures
from sandswim_core.measures import Window, noise_sigma, whole_cycle_speed

from .recording import Recording

HARMONICS = (1, 2, 3)
#: Observable -> (absolute floor on its standard error, unit). The floor stands for what the
#: model cannot resolve (integration step, alignment): differences below it are not mismatch.
FLOORS = {
    "forward_speed": (0.0005, "m/s"),
    "heading_drift": (0.002, "rad/s"),
    "head_tail_distance": (0.0003, "m"),
    "amplitude": (0.0003, "m"),
    "phase": (0.02, "rad"),
    "delay": (0.004, "s"),
}
#: Smallest noise (m) assumed even for noise-free (simulated) tracks: the model's resolution.
SIGMA_FLOOR = 0.0001


def recording_sigma(rec: Recording) -> float:
    """Tracking noise (m per coordinate) of a recording: rms of the head and tail estimates."""
    return math.sqrt(0.5 * (noise_sigma(rec.head, SIGMA_FLOOR) ** 2
                            + noise_sigma(rec.tail, SIGMA_FLOOR) ** 2))


def analysis_window(rec: Recording) -> Window:
    """The whole cycles after the ramp covered by the tracking (at least one cycle; if the
    run is shorter, the whole run)."""
    win = measures.analysis_window(rec.duration, rec.frequency,
                                   float(rec.config.wave.ramp_cycles))
    if win.cycles < 1:
        return Window(0.0, rec.duration, 0)
    return win


def _interp(t: np.ndarray, tq: np.ndarray, xy: np.ndarray) -> np.ndarray:
    return np.stack([np.interp(tq, t, xy[:, 0]), np.interp(tq, t, xy[:, 1])], axis=1)


@dataclass
class Observable:
    """One observable of one run: value and its standard error from the tracking noise."""

    name: str
    value: float
    se: float
    unit: str
    kind: str


def _harmonic_fit(t: np.ndarray, y: np.ndarray, f: float, h: int) -> tuple[float, float]:
    """Amplitude and phase (rad) of harmonic ``h`` of ``y(t)``: y ~ a sin(h w t + phase) + c + d t."""
    w = 2 * math.pi * f * h
    basis = np.stack([np.sin(w * t), np.cos(w * t), np.ones_like(t), t - t.mean()], axis=1)
    coef, *_ = np.linalg.lstsq(basis, y, rcond=None)
    return float(math.hypot(coef[0], coef[1])), float(math.atan2(coef[1], coef[0]))


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def run_observables(rec: Recording, head: np.ndarray, tail: np.ndarray,
                    sigma: float) -> dict[str, Observable]:
    """Observables of the tracks ``head`` (at rec.head_t) and ``tail`` (at rec.tail_t), m.

    ``sigma`` is the per-coordinate tracking noise (m) used for the standard errors. The same
    function is applied to the measurement and to the (aligned) model so that their
    difference is like for like."""
    win = analysis_window(rec)
    f = rec.frequency
    n_t = max(int(round((win.t1 - win.t0) * rec.config.camera.fps)), 8)
    t = np.linspace(win.t0, win.t1, n_t)
    h = _interp(rec.head_t, t, head)
    tl = _interp(rec.tail_t, t, tail)
    mid = 0.5 * (h + tl)
    dur = max(win.t1 - win.t0, 1e-9)
    body = h - tl
    heading = np.unwrap(np.arctan2(body[:, 1], body[:, 0]))
    hm = float(np.mean(heading))
    u = np.array([math.cos(hm), math.sin(hm)])
    nrm = np.array([-u[1], u[0]])
    obs: dict[str, Observable] = {}

    def add(name, value, se, kind):
        floor, unit = FLOORS[kind]
        obs[name] = Observable(name, float(value), float(math.hypot(se, floor)), unit, kind)

    add("forward_speed", whole_cycle_speed(mid[-1] - mid[0], hm, dur)[0], sigma / dur,
        "forward_speed")
    length = float(np.mean(np.linalg.norm(body, axis=1)))
    sig_head = math.sqrt(2) * sigma / max(length, 1e-3)
    if win.cycles >= 2:
        per = np.array([heading[(t >= win.t0 + k / f) & (t < win.t0 + (k + 1) / f)].mean()
                        for k in range(win.cycles)])
        tc = (np.arange(win.cycles) + 0.5) / f
        slope = float(np.polyfit(tc, per, 1)[0])
        n_c = n_t / win.cycles
        se = sig_head / math.sqrt(n_c) * math.sqrt(12.0 / (win.cycles ** 3 - win.cycles)) * f
    else:
        slope = float(np.polyfit(t, heading, 1)[0])
        se = sig_head * math.sqrt(12.0 / n_t) / dur
    add("heading_drift", slope, se, "heading_drift")
    add("head_tail_distance", length, math.sqrt(2) * sigma / math.sqrt(n_t), "head_tail_distance")
    # lateral motion of each marker across the mean heading, phases relative to the commands
    cmd = np.interp(t, rec.commands_t, rec.commands[:, 0])
    _, cmd_phase = _harmonic_fit(t, cmd, f, 1)
    for label, xy in (("head", h), ("tail", tl)):
        lat = xy @ nrm
        for k in HARMONICS:
            amp, ph = _harmonic_fit(t, lat, f, k)
            se_amp = sigma * math.sqrt(2.0 / n_t)
            add(f"{label}_lateral_h{k}_amplitude", amp, se_amp, "amplitude")
            add(f"{label}_lateral_h{k}_phase", _wrap(ph - k * cmd_phase),
                se_amp / max(amp, 1e-6), "phase")
    return obs


@dataclass
class Difference:
    """Measured minus model for one observable of one run, with its z-score."""

    run: str
    frequency: float
    name: str
    measured: float
    model: float
    diff: float
    se: float
    z: float
    unit: str

    def to_dict(self) -> dict:
        return {k: getattr(self, k) for k in ("run", "frequency", "name", "measured", "model",
                                              "diff", "se", "z", "unit")}


def compare(rec: Recording, measured: dict[str, Observable],
            model: dict[str, Observable]) -> list[Difference]:
    """Per observable: measured - model and z = diff / se (se: measurement and floor)."""
    out = []
    for name, m in measured.items():
        p = model[name]
        d = m.value - p.value
        if m.kind == "phase":
            d = _wrap(d)
            # a phase means nothing where the harmonic is lost in the noise
            amp_name = name.replace("_phase", "_amplitude")
            if min(measured[amp_name].value, model[amp_name].value) < 3 * measured[amp_name].se:
                d = 0.0
        out.append(Difference(rec.name, rec.frequency, name, m.value, p.value, d, m.se,
                              d / m.se, m.unit))
    return out


#: the range (s) and grid step of :func:`estimate_delay`
DELAY_RANGE = (-0.1, 0.3)
DELAY_STEP = 0.01


def delay_at_bound(d: float, lo: float = DELAY_RANGE[0], hi: float = DELAY_RANGE[1],
                   step: float = DELAY_STEP) -> bool:
    """Whether a delay from :func:`estimate_delay` lies within one grid step of its range's
    ends: the misfit still falls towards the bound, so the time shift is absorbing some other
    mismatch (a body that swims slower than the model looks "late"), not measuring a delay."""
    return d <= lo + step or d >= hi - step


def estimate_delay(residual_for_delay, lo: float = DELAY_RANGE[0], hi: float = DELAY_RANGE[1],
                   step: float = DELAY_STEP) -> tuple[float, float]:
    """The delay d (s) in [lo, hi] minimising ``residual_for_delay(d)`` (a mean square, m^2):
    grid search then golden-section refinement. Returns (delay, curvature of the mean square
    at the minimum, m^2/s^2)."""
    grid = np.arange(lo, hi + 1e-12, step)
    vals = np.array([residual_for_delay(float(d)) for d in grid])
    k = int(np.argmin(vals))
    a, b = grid[max(k - 1, 0)], grid[min(k + 1, grid.size - 1)]
    g = (math.sqrt(5) - 1) / 2
    c, d = b - g * (b - a), a + g * (b - a)
    fc, fd = residual_for_delay(c), residual_for_delay(d)
    for _ in range(14):
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - g * (b - a)
            fc = residual_for_delay(c)
        else:
            a, c, fc = c, d, fd
            d = a + g * (b - a)
            fd = residual_for_delay(d)
    best = 0.5 * (a + b)
    hstep = 0.005
    f0 = residual_for_delay(best)
    curv = (residual_for_delay(best + hstep) - 2 * f0 + residual_for_delay(best - hstep)) / hstep ** 2
    return float(best), float(curv)
