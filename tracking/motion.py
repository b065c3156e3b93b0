"""Kinematics from the tracks: forward speed over whole cycles, lateral amplitudes, eta.

The body position is taken as the midpoint of the head and tail markers: over a whole cycle
of a steady gait any body-fixed point moves as far as the centroid of the segment centres
(CONTRACT §2), so the net displacement over whole cycles is the body's. Cycles start after the
configured ramp (``wave.ramp_cycles / wave.frequency`` s after the first frame, or at
``start_time``). The mean heading is the mean tail-to-head direction over those cycles; the
forward speed is the displacement along it divided by the time, eta = v / (f lambda) with
lambda from the configuration's commanded shape (CONTRACT §2 definition, sandswim_core).

Uncertainty: the standard error of the per-cycle speeds (when there are >= 2 cycles) combined
with the position noise of the tracks (the RMS of detected points about a smooth fit).
"""
from __future__ import annotations

import math

import numpy as np

from sandswim_core.measures import wave_efficiency
from sandswim_core.wave import commanded_wavelength


def _interp(t: np.ndarray, y: np.ndarray, valid: np.ndarray, at: float, max_dt: float) -> float:
    """Linear interpolation of valid samples at ``at``; NaN if no valid sample within max_dt."""
    tv, yv = t[valid], y[valid]
    if len(tv) < 2 or at < tv[0] - 1e-9 or at > tv[-1] + 1e-9:
        return math.nan
    k = int(np.searchsorted(tv, at))
    k = min(max(k, 1), len(tv) - 1)
    if min(abs(tv[k] - at), abs(tv[k - 1] - at)) > max_dt:
        return math.nan
    return float(np.interp(at, tv, yv))


def position_noise(t: np.ndarray, xy: np.ndarray, valid: np.ndarray) -> float:
    """RMS (m) of points about a local quadratic through their neighbours (tracking noise)."""
    idx = np.nonzero(valid)[0]
    if len(idx) < 7:
        return math.nan
    res = []
    for k in range(3, len(idx) - 3, max(1, len(idx) // 200)):
        sel = idx[k - 3:k + 4]
        tt = t[sel] - t[idx[k]]
        for d in range(2):
            c = np.polyfit(tt, xy[sel, d], 2)
            res.append(xy[idx[k], d] - np.polyval(c, 0.0))
    # Residuals of a 7-point quadratic fit underestimate the noise by about sqrt(1 - 7/... ).
    return float(np.sqrt(np.mean(np.square(res))) * math.sqrt(7 / 4))


def analyse(t: np.ndarray, head: np.ndarray, tail: np.ndarray, head_ok: np.ndarray,
            tail_ok: np.ndarray, cfg, start_time: float | None = None) -> dict:
    """Speed, lateral amplitudes, wavelength and eta (with uncertainty) from marker tracks.

    ``head``/``tail`` are T x 2 (m), ``*_ok`` boolean masks of trustworthy points (detected or
    interpolated). Returns a JSON-ready dict (metres, seconds, m/s) with per-cycle values.
    """
    t = np.asarray(t, float)
    f = float(cfg.wave.frequency)
    period = 1.0 / f
    lam = commanded_wavelength(cfg)
    t0 = float(t[0] + cfg.wave.ramp_cycles * period) if start_time is None else float(start_time)
    both = np.asarray(head_ok) & np.asarray(tail_ok)
    body = 0.5 * (np.asarray(head) + np.asarray(tail))
    n_cycles = int(math.floor((t[-1] - t0) / period + 1e-6)) if len(t) else 0
    out: dict = {"frequency": f, "wavelength": lam, "wavelength_source": "configuration",
                 "cycle_start": t0, "cycles": max(n_cycles, 0), "per_cycle": []}
    if n_cycles < 1 or both.sum() < 4:
        out.update(speed=None, speed_err=None, eta=None, eta_err=None, heading=None,
                   note="fewer than one whole cycle of usable tracks after the ramp")
        return out
    dt_max = 3.0 * float(np.median(np.diff(t))) if len(t) > 1 else period
    span = (t >= t0 - 1e-9) & (t <= t0 + n_cycles * period + 1e-9) & both
    d = np.asarray(head)[span] - np.asarray(tail)[span]
    if len(d) == 0:
        d = np.asarray(head)[both] - np.asarray(tail)[both]
    mean_dir = d.mean(axis=0)
    heading = math.atan2(mean_dir[1], mean_dir[0])
    u = np.array([math.cos(heading), math.sin(heading)])
    nrm = np.array([-u[1], u[0]])
    bounds = t0 + period * np.arange(n_cycles + 1)
    pos = np.array([[_interp(t, body[:, k], both, b, dt_max) for k in range(2)] for b in bounds])
    per_cycle = []
    for k in range(n_cycles):
        a, b = pos[k], pos[k + 1]
        sel = (t >= bounds[k]) & (t <= bounds[k + 1])
        entry = {"cycle": k + 1, "t_start": float(bounds[k]), "t_end": float(bounds[k + 1])}
        if np.all(np.isfinite(a)) and np.all(np.isfinite(b)):
            v = float(np.dot(b - a, u) / period)
            entry.update(speed=v, eta=wave_efficiency(v, f, lam))
        else:
            entry.update(speed=None, eta=None)
        for name, xy, ok in (("head", head, head_ok), ("tail", tail, tail_ok)):
            m = sel & np.asarray(ok)
            if m.sum() >= 4:
                lat = (np.asarray(xy)[m] - np.asarray(body)[m].mean(axis=0)) @ nrm
                # Remove the drift of the lateral coordinate across the cycle first.
                tt = t[m]
                lat = lat - np.polyval(np.polyfit(tt - tt[0], lat, 1), tt - tt[0])
                entry[f"{name}_lateral_amplitude"] = float(0.5 * (lat.max() - lat.min()))
            else:
                entry[f"{name}_lateral_amplitude"] = None
        per_cycle.append(entry)
    good = [c for c in per_cycle if c["speed"] is not None]
    # Net displacement over the whole cycles whose ends were seen.
    ends = [k for k in range(n_cycles + 1) if np.all(np.isfinite(pos[k]))]
    noise = position_noise(t, body, both)
    if len(ends) >= 2 and ends[-1] > ends[0]:
        k0, k1 = ends[0], ends[-1]
        dur = (k1 - k0) * period
        speed = float(np.dot(pos[k1] - pos[k0], u) / dur)
        err_pos = (math.sqrt(2) * noise / dur) if math.isfinite(noise) else 0.0
        speeds = np.array([c["speed"] for c in good])
        err_cyc = float(speeds.std(ddof=1) / math.sqrt(len(speeds))) if len(speeds) >= 2 else 0.0
        speed_err = float(math.hypot(err_pos, err_cyc))
        out.update(speed=speed, speed_err=speed_err, eta=wave_efficiency(speed, f, lam),
                   eta_err=speed_err / (f * lam), heading=heading,
                   cycles_used=int(k1 - k0), position_noise=noise)
    else:
        out.update(speed=None, speed_err=None, eta=None, eta_err=None, heading=heading,
                   note="no two cycle boundaries with both markers tracked")
    for name in ("head", "tail"):
        vals = [c[f"{name}_lateral_amplitude"] for c in per_cycle
                if c[f"{name}_lateral_amplitude"] is not None]
        out[f"{name}_lateral_amplitude"] = float(np.mean(vals)) if vals else None
    out["per_cycle"] = per_cycle
    return out
