"""A live generator of the travelling wave of Eq. 3, with ramps and continuous phase.

Eq. 3 itself, the ramp shape and the commanded shape (A/lambda <-> beta0) are
:mod:`sandswim_core.wave`. :class:`WaveGenerator` produces that wave live: the phase ``phi``
advances at ``2*pi*f`` and is kept continuous when the frequency changes; the amplitude moves
between values along a smooth ramp (ramp-in at start, ramp-out at stop, slews on change), so
commanded angles never jump. All its methods take the time explicitly, so it runs on wall or simulated time alike.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

import numpy as np

from sandswim_core.wave import (TWO_PI, ramp_duration, smoothstep, spatial_phase,
                                travelling_wave)


@dataclass
class _Ramp:
    """Amplitude moving from ``start`` to ``end`` over [t0, t0 + duration] (rad, s)."""

    start: float
    end: float
    t0: float
    duration: float

    def value(self, t: float) -> float:
        if self.duration <= 0.0 or t >= self.t0 + self.duration:
            return self.end
        return self.start + (self.end - self.start) * smoothstep((t - self.t0) / self.duration)

    def done(self, t: float) -> bool:
        return self.duration <= 0.0 or t >= self.t0 + self.duration


class State(str, Enum):
    IDLE = "idle"          # straight body, wave not started
    RUNNING = "running"
    PAUSED = "paused"      # pose held, phase frozen
    STOPPING = "stopping"  # ramping out
    STOPPED = "stopped"    # ramped out: straight body


class WaveGenerator:
    """Live Eq. 3 with ramp-in/out, continuous phase and clamping to the servo range.

    Parameters: ``motors`` N, ``periods`` xi, ``frequency`` f (Hz), ``amplitude`` beta0 (rad),
    ``ramp_cycles``: ramp duration in wave cycles (at the current frequency) for start, stop and
    amplitude changes; ``limits``: (lo, hi) arrays of N joint angles (rad) the output never leaves.
    """

    def __init__(self, motors: int, periods: float, frequency: float, amplitude: float,
                 ramp_cycles: float = 0.5, limits: tuple[np.ndarray, np.ndarray] | None = None):
        if motors < 1:
            raise ValueError("motors must be >= 1")
        self.motors = motors
        self.periods = periods
        self.frequency = frequency
        self.amplitude = amplitude
        self.ramp_cycles = ramp_cycles
        self._k = spatial_phase(motors, periods)
        self._lo, self._hi = (limits if limits is not None
                              else (np.full(motors, -np.inf), np.full(motors, np.inf)))
        self.state = State.IDLE
        # phase(t) = phase_ref + 2*pi*f*(t - t_ref) while running
        self._phase_ref = 0.0
        self._t_ref = 0.0
        self._ramp = _Ramp(0.0, 0.0, 0.0, 0.0)
        self._paused_at = 0.0

    # -- time-explicit state changes -------------------------------------------------------
    def _ramp_duration(self) -> float:
        return ramp_duration(self.frequency, self.ramp_cycles)

    def start(self, t: float) -> None:
        """Start the wave at time ``t`` with phase 0, ramping the amplitude in."""
        self._phase_ref, self._t_ref = 0.0, t
        self._ramp = _Ramp(0.0, self.amplitude, t, self._ramp_duration())
        self.state = State.RUNNING

    def phase(self, t: float) -> float:
        """Temporal phase ``2*pi*f*t`` (rad) accumulated since start (frozen while paused)."""
        if self.state == State.PAUSED:
            t = self._paused_at
        if self.state in (State.IDLE, State.STOPPED):
            return self._phase_ref
        return self._phase_ref + TWO_PI * self.frequency * (t - self._t_ref)

    def _rebase(self, t: float) -> None:
        self._phase_ref, self._t_ref = self.phase(t), t

    def set_frequency(self, frequency: float, t: float) -> None:
        """Change f at time ``t`` keeping the phase (and so every angle) continuous."""
        if not (frequency > 0 and math.isfinite(frequency)):
            raise ValueError(f"frequency must be a positive finite number of Hz, got {frequency!r}")
        if self.state in (State.RUNNING, State.STOPPING):
            self._rebase(t)
        self.frequency = frequency

    def set_amplitude(self, amplitude: float, t: float) -> None:
        """Change beta0 at time ``t``: the amplitude slews there over the ramp duration."""
        if not (amplitude >= 0 and math.isfinite(amplitude)):
            raise ValueError(f"amplitude must be a finite angle >= 0 rad, got {amplitude!r}")
        self.amplitude = amplitude
        if self.state == State.RUNNING:
            self._ramp = _Ramp(self._ramp.value(t), amplitude, t, self._ramp_duration())

    def pause(self, t: float) -> bool:
        """Hold the current pose at ``t`` (phase and ramp frozen). False if not running."""
        if self.state != State.RUNNING:
            return False
        self._paused_at = t
        self.state = State.PAUSED
        return True

    def resume(self, t: float) -> bool:
        """Continue from the held pose at ``t``. False if not paused."""
        if self.state != State.PAUSED:
            return False
        held = t - self._paused_at
        self._t_ref += held
        self._ramp.t0 += held
        self.state = State.RUNNING
        return True

    def stop(self, t: float) -> bool:
        """Ramp the amplitude out from ``t``; the body ends straight. False if already stopped."""
        if self.state in (State.IDLE, State.STOPPED, State.STOPPING):
            return False
        if self.state == State.PAUSED:
            self.resume(t)
        self._ramp = _Ramp(self._ramp.value(t), 0.0, t, self._ramp_duration())
        self.state = State.STOPPING
        return True

    # -- output -----------------------------------------------------------------------------
    def current_amplitude(self, t: float) -> float:
        """The ramped amplitude (rad) in effect at ``t``."""
        if self.state in (State.IDLE, State.STOPPED):
            return 0.0
        return self._ramp.value(self._paused_at if self.state == State.PAUSED else t)

    def angles(self, t: float) -> np.ndarray:
        """Joint angles (rad) commanded at time ``t``, clamped to the servo limits."""
        if self.state == State.STOPPING and self._ramp.done(t):
            self.state = State.STOPPED
        raw = travelling_wave(self.current_amplitude(t), self._k, self.phase(t))
        return np.clip(raw, self._lo, self._hi)
