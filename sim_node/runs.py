"""Wave runs: the controller's Eq. 3 commands for a frequency, simulated and measured.

The commands come from the controller's own :class:`controller.wave.WaveGenerator` (ramp-in over
``wave.ramp_cycles`` cycles, clamped to the servo range), one per 20 ms frame from t = 0, so the
simulator sees exactly what the controller node would send.
"""
from __future__ import annotations

import math
from typing import Iterable

import numpy as np

from controller.wave import WaveGenerator
from sandswim_core.config import RunConfig
from sandswim_core.constants import FRAME_PERIOD_S
from sandswim_core.errors import UserError
from sandswim_core.wave import spatial_phase, travelling_wave

from .effects import Effect
from .metrics import RunMetrics, run_metrics
from .robot import SimResult
from .simulate import simulate

#: Whole cycles simulated after the ramp by default.
DEFAULT_CYCLES = 3


def run_duration(cfg: RunConfig, frequency: float, cycles: float) -> float:
    """Seconds of a run: the ramp plus ``cycles`` whole cycles (plus one frame of margin)."""
    return (cfg.wave.ramp_cycles + cycles) / frequency + FRAME_PERIOD_S


def wave_commands(cfg: RunConfig, frequency: float | None = None,
                  duration: float | None = None, cycles: float = DEFAULT_CYCLES):
    """Frame times (K,) s and joint commands (K, N) rad of the wave of ``cfg`` at ``frequency``
    (default ``wave.frequency``) for ``duration`` s (default: ramp + ``cycles`` cycles)."""
    w = cfg.wave
    f = float(w.frequency if frequency is None else frequency)
    if not (f > 0 and math.isfinite(f)):
        raise UserError(f"frequency = {frequency!r}: must be a positive number of Hz")
    if duration is None:
        duration = run_duration(cfg, f, cycles)
    lo = np.array([c.angle_range()[0] for c in cfg.servo.calibration])
    hi = np.array([c.angle_range()[1] for c in cfg.servo.calibration])
    gen = WaveGenerator(w.motors, w.periods, f, w.amplitude, w.ramp_cycles, limits=(lo, hi))
    gen.start(0.0)
    k = int(math.ceil(duration / FRAME_PERIOD_S - 1e-9))
    t = np.arange(k) * FRAME_PERIOD_S
    # WaveGenerator.angles(t) = clip(travelling_wave(current_amplitude(t), k, phase(t)), lo, hi)
    # while it runs; the scalar parts per frame, the per-joint sine for all frames at once (a
    # Python call per frame cost ~15 ms per run, a tenth of a sim-run)
    amp = np.array([gen.current_amplitude(ti) for ti in t])
    phase = np.array([gen.phase(ti) for ti in t])
    raw = travelling_wave(amp[:, None], spatial_phase(w.motors, w.periods)[None, :],
                          phase[:, None])
    return t, np.clip(raw, lo, hi)


def run_wave(cfg: RunConfig, frequency: float | None = None, cycles: int = DEFAULT_CYCLES,
             effects: Iterable[Effect] | None = None, physics: str = "rft",
             output_dt: float | None = None, **kw) -> tuple[SimResult, RunMetrics]:
    """Simulate the wave of ``cfg`` at ``frequency`` (Hz) for the ramp + ``cycles`` cycles and
    measure it. Returns (result, metrics)."""
    f = float(cfg.wave.frequency if frequency is None else frequency)
    if not (isinstance(cycles, int) and cycles >= 1):
        raise UserError(f"cycles = {cycles!r}: must be a whole number of cycles >= 1")
    duration = run_duration(cfg, f, cycles)
    ct, cm = wave_commands(cfg, f, duration)
    res = simulate(cfg, ct, cm, effects=effects, physics=physics, output_dt=output_dt,
                   t_end=duration, **kw)
    return res, run_metrics(res, f, cfg.wave.ramp_cycles)
