"""The travelling wave of Eq. 3, its ramp, and the shape it commands: the one definition.

Eq. 3 (seed paper, CONTRACT §2): ``beta(i, t) = beta0 * sin(2*pi*xi*i/N - 2*pi*f*t)``,
i = 1..N head to tail, a wave travelling from head to tail. Angles in rad, time in s,
frequency in Hz. :func:`travelling_wave` is the formula given its two phases (the live
generator in ``controller.wave`` advances the temporal phase itself, so that it stays
continuous when the frequency changes); :func:`eq3` is the formula at times ``t``.

The commanded shape (CONTRACT §2): the chain driven by Eq. 3 is sampled through one cycle; at
each instant its N + 2 points (head tip, joints, tail tip) give A (half the peak-to-peak lateral
excursion about their principal axis) and lambda (their extent along that axis / xi); A/lambda
is the mean over the cycle and does not depend on the body length.
"""
from __future__ import annotations

import math

import numpy as np

from .errors import UserError
from .kinematics import chain_vertices, cycle_shape

TWO_PI = 2.0 * math.pi
#: Shapes sampled per cycle for the cycle averages of A and lambda.
CYCLE_SAMPLES = 64
#: Largest joint amplitude searched (rad): beyond 90 deg neighbouring segments fold back.
MAX_AMPLITUDE = math.pi / 2


def spatial_phase(motors: int, periods: float) -> np.ndarray:
    """The per-joint phase ``2*pi*xi*i/N`` (rad) for i = 1..N."""
    i = np.arange(1, motors + 1, dtype=float)
    return TWO_PI * periods * i / motors


def travelling_wave(amplitude, spatial, phase):
    """Eq. 3 given its phases: ``amplitude * sin(spatial - phase)`` (rad), with ``spatial`` the
    per-joint phase (:func:`spatial_phase`) and ``phase`` the temporal phase ``2*pi*f*t``
    (broadcast against each other)."""
    return amplitude * np.sin(spatial - phase)


def eq3(t, motors: int, periods: float, frequency: float, amplitude: float) -> np.ndarray:
    """Eq. 3 at time(s) ``t`` (s): array (..., N) of joint angles (rad), no ramp."""
    t = np.asarray(t, dtype=float)[..., None]
    return travelling_wave(amplitude, spatial_phase(motors, periods), TWO_PI * frequency * t)


def peak_joint_speed(frequency: float, amplitude: float) -> float:
    """Peak commanded joint speed ``2*pi*f*beta0`` (rad/s) of Eq. 3."""
    return TWO_PI * frequency * amplitude


def smoothstep(x: float) -> float:
    """The amplitude ramp: C1-smooth from 0 (x <= 0) to 1 (x >= 1), zero slope at both ends
    (x = time into the ramp / its duration)."""
    x = min(max(x, 0.0), 1.0)
    return x * x * (3.0 - 2.0 * x)


def ramp_duration(frequency: float, ramp_cycles: float) -> float:
    """Seconds of a ramp of ``ramp_cycles`` wave cycles at ``frequency`` Hz (0 at f <= 0)."""
    return ramp_cycles / frequency if frequency > 0 else 0.0


# --------------------------------------------------------------------------------------------
# The commanded shape: A, lambda, A/lambda <-> beta0
# --------------------------------------------------------------------------------------------
def wave_shape(amplitude: float, motors: int, periods: float, body_length: float = 1.0,
               samples: int = CYCLE_SAMPLES) -> dict[str, float]:
    """Cycle-averaged A (m), lambda (m) and A/lambda of Eq. 3 with beta0 = ``amplitude`` rad on
    a chain of ``motors + 1`` equal segments ``body_length`` m long in all."""
    t = np.arange(samples) / samples  # one cycle at f = 1 Hz
    angles = eq3(t, motors, periods, 1.0, amplitude)
    points = chain_vertices(angles, body_length / (motors + 1))
    return cycle_shape(points, periods)


def commanded_wavelength(cfg, samples: int = CYCLE_SAMPLES) -> float:
    """lambda (m) of the wave shape ``cfg`` commands (its wave on its robot, CONTRACT §2)."""
    w = cfg.wave
    return float(wave_shape(w.amplitude, w.motors, w.periods, cfg.robot.length,
                            samples)["wavelength"])


def amplitude_ratio(amplitude: float, motors: int, periods: float) -> float:
    """A/lambda of the chain driven with beta0 = ``amplitude`` (rad)."""
    return wave_shape(amplitude, motors, periods)["ratio"]


def amplitude_for_ratio(ratio: float, motors: int, periods: float, tol: float = 1e-10,
                        grid: int = 96) -> float:
    """beta0 (rad) giving A/lambda = ``ratio``: the smallest such beta0 in (0, pi/2].

    A/lambda is not monotonic in beta0 for every N and xi (with half a period on the body it
    peaks and falls back), so the first crossing is bracketed on a grid, then bisected.
    Raises UserError when the ratio is not reachable.
    """
    if not (ratio > 0 and math.isfinite(ratio)):
        raise UserError(f"amplitude ratio A/lambda = {ratio!r}: must be a positive number")
    betas = np.linspace(0.0, MAX_AMPLITUDE, grid + 1)
    ratios = np.array([0.0] + [amplitude_ratio(b, motors, periods) for b in betas[1:]])
    above = np.nonzero(ratios >= ratio)[0]
    if above.size == 0:
        raise UserError(f"amplitude ratio A/lambda = {ratio:g} is not reachable with {motors} motors "
                        f"and {periods:g} period(s): at most {ratios.max():.3f} "
                        f"(beta0 = {betas[ratios.argmax()]:.3f} rad)")
    lo, hi = betas[above[0] - 1], betas[above[0]]
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        if amplitude_ratio(mid, motors, periods) < ratio:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)
