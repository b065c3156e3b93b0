"""Safety checks of a commanded wave against the servos (speed at the supply voltage, range).

The peak commanded joint speed of Eq. 3 is ``2*pi*f*beta0``; a hobby servo cannot follow faster
than its rated speed (less under load), and the wave then flattens and loses amplitude. Above
the limit the controller refuses, saying the highest frequency or amplitude that fits, unless
the user explicitly allows saturation. Commanded angles never exceed the calibration's range.
"""
from __future__ import annotations

import math

import numpy as np

from sandswim_core.config import Servo, Wave
from sandswim_core.constants import servo_max_speed
from sandswim_core.errors import SafetyError
from sandswim_core.wave import peak_joint_speed


def speed_limit(servo: Servo) -> float:
    """Usable joint speed (rad/s): the datasheet speed at the supply voltage, or the configured
    ``servo.max_speed`` if that is lower (a slower servo or a derated one)."""
    return min(servo_max_speed(servo.model, servo.supply_voltage), servo.max_speed)


def joint_limits(servo: Servo) -> tuple[np.ndarray, np.ndarray]:
    """Per-joint angle limits (rad) from the calibration's pulse range: (lo[N], hi[N])."""
    ranges = np.array([c.angle_range() for c in servo.calibration])
    return ranges[:, 0], ranges[:, 1]


def check_range(amplitude: float, servo: Servo) -> None:
    """Refuse an amplitude whose peaks fall outside any joint's calibrated range."""
    lo, hi = joint_limits(servo)
    reach = np.minimum(-lo, hi)
    j = int(np.argmin(reach))
    if amplitude > reach[j] + 1e-12:
        cal = servo.calibration[j]
        raise SafetyError(
            f"wave.amplitude = {amplitude:.4g} rad exceeds the servo range: joint_{j + 1} reaches "
            f"only +-{reach[j]:.4g} rad ({cal.min_us:g}-{cal.max_us:g} us at {cal.us_per_rad:g} us/rad); "
            f"use an amplitude <= {reach[j]:.4g} rad")


def check_speed(wave: Wave, servo: Servo, allow_saturation: bool = False) -> float:
    """Peak joint speed (rad/s) of ``wave``; refuse (SafetyError) above the servo's speed.

    The message gives the highest frequency at this amplitude and the highest amplitude at this
    frequency that fit.
    """
    peak = peak_joint_speed(wave.frequency, wave.amplitude)
    limit = speed_limit(servo)
    if peak > limit and not allow_saturation:
        f_max = limit / (2 * math.pi * wave.amplitude)
        b_max = limit / (2 * math.pi * wave.frequency)
        raise SafetyError(
            f"peak joint speed 2*pi*f*beta0 = {peak:.3g} rad/s exceeds the {servo.model} speed "
            f"{limit:.3g} rad/s at {servo.supply_voltage:g} V: use frequency <= {f_max:.4g} Hz at "
            f"amplitude {wave.amplitude:.4g} rad, or amplitude <= {b_max:.4g} rad at {wave.frequency:g} Hz "
            f"(or allow saturation explicitly: --allow-saturation)")
    return peak


def check_wave(wave: Wave, servo: Servo, allow_saturation: bool = False) -> float:
    """All safety checks of a wave; returns its peak joint speed (rad/s)."""
    check_range(wave.amplitude, servo)
    return check_speed(wave, servo, allow_saturation)
