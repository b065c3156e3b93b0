"""Joint angle (rad) <-> servo pulse width (us), per servo, from the run configuration.

``pulse_us = center_us + offset_us + direction * us_per_rad * angle`` (CONTRACT §5), rounded to
whole microseconds (the serial protocol's unit; hobby-servo dead bands are a few us) and clamped
to ``[min_us, max_us]``. Clamping is never silent: :meth:`ServoCalibration.pulses` returns which
joints were clamped and the angle that was asked for, so the node can publish a WARN.

Non-finite angles (NaN, +inf, -inf) are treated as *invalid*, not as "very large": such a joint
keeps the pulse it was last sent (``previous_us``), or gets its neutral pulse
(``center_us + offset_us``) when there is no previous one. Either way the pulse stays inside the
limits, and the joint is reported with reason ``"not finite"``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from sandswim_core.config import Calibration, RunConfig
from sandswim_core.errors import UserError


@dataclass(frozen=True)
class Clamp:
    """One joint whose pulse was limited: ``joint`` is 1-based (joint_1 = head end)."""

    joint: int
    requested_rad: float
    pulse_us: int
    reason: str          # "below min_us" | "above max_us" | "not finite"

    def describe(self) -> str:
        return (f"joint_{self.joint}: requested {self.requested_rad:.4g} rad -> {self.reason}, "
                f"sent {self.pulse_us} us")


@dataclass(frozen=True)
class PulseResult:
    """Pulses for one frame (int us, joint order) and the joints that had to be clamped."""

    pulses_us: np.ndarray
    clamped: tuple[Clamp, ...]


class ServoCalibration:
    """The angle <-> pulse maps of all N servos (one :class:`Calibration` each)."""

    def __init__(self, calibrations: Sequence[Calibration]):
        if not calibrations:
            raise UserError("servo calibration: at least one servo is needed")
        self.calibrations = tuple(calibrations)
        c = self.calibrations
        self._zero = np.array([k.center_us + k.offset_us for k in c], dtype=float)
        self._gain = np.array([k.direction * k.us_per_rad for k in c], dtype=float)
        # Integer limits inside the float ones, so rounding can never step outside.
        self.min_us = np.array([math.ceil(k.min_us) for k in c], dtype=np.int64)
        self.max_us = np.array([math.floor(k.max_us) for k in c], dtype=np.int64)
        if np.any(self.min_us > self.max_us):
            raise UserError("servo calibration: min_us..max_us contains no whole microsecond")
        self.neutral_us = np.clip(np.rint(self._zero).astype(np.int64), self.min_us, self.max_us)

    @classmethod
    def from_config(cls, cfg: RunConfig) -> "ServoCalibration":
        return cls(cfg.servo.calibration)

    @property
    def n(self) -> int:
        return len(self.calibrations)

    def pulses(self, angles_rad: Sequence[float],
               previous_us: Sequence[int] | None = None) -> PulseResult:
        """Pulse widths (us) for joint angles (rad); see the module docstring for NaN/inf."""
        a = np.asarray(angles_rad, dtype=float).reshape(-1)
        if a.size != self.n:
            raise UserError(f"{a.size} joint angles given; the calibration has {self.n} servos")
        finite = np.isfinite(a)
        with np.errstate(over="ignore", invalid="ignore"):   # huge finite angles -> +-inf: clamped
            raw = self._zero + self._gain * np.where(finite, a, 0.0)
        fallback = (self.neutral_us if previous_us is None
                    else np.clip(np.asarray(previous_us, dtype=np.int64), self.min_us, self.max_us))
        pulses = np.clip(np.rint(raw), self.min_us, self.max_us).astype(np.int64)
        pulses = np.where(finite, pulses, fallback).astype(np.int64)
        clamped = []
        for i in np.flatnonzero(~finite | (raw < self.min_us - 0.5) | (raw > self.max_us + 0.5)):
            reason = ("not finite" if not finite[i]
                      else "below min_us" if raw[i] < self.min_us[i] else "above max_us")
            clamped.append(Clamp(int(i) + 1, float(a[i]), int(pulses[i]), reason))
        return PulseResult(pulses, tuple(clamped))

    def angles(self, pulses_us: Sequence[float]) -> np.ndarray:
        """Joint angles (rad) that the pulses stand for (inverse map; no clamping)."""
        p = np.asarray(pulses_us, dtype=float).reshape(-1)
        if p.size != self.n:
            raise UserError(f"{p.size} pulses given; the calibration has {self.n} servos")
        return (p - self._zero) / self._gain

    def angle_limits(self) -> tuple[np.ndarray, np.ndarray]:
        """(lowest, highest) reachable joint angle (rad) per joint."""
        lo = self.angles(self.min_us)
        hi = self.angles(self.max_us)
        return np.minimum(lo, hi), np.maximum(lo, hi)
