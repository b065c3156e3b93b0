"""A/lambda <-> beta0 from the chain's kinematics (CONTRACT §2), for any N and xi.

The shape of the chain commanded by Eq. 3 is sampled through one cycle; at each instant the
N + 2 chain points (head tip, joints, tail tip) give A (half the peak-to-peak lateral excursion
about their principal axis) and lambda (their extent along that axis / xi); A/lambda is the
mean over the cycle. A/lambda does not depend on the body length (it is scale free).
"""
from __future__ import annotations

import math

import numpy as np

from sandswim_core.errors import UserError
from sandswim_core.kinematics import chain_vertices, cycle_shape

from .wave import eq3

CYCLE_SAMPLES = 64
#: Largest joint amplitude searched (rad): beyond 90 deg neighbouring segments fold back.
MAX_AMPLITUDE = math.pi / 2


def wave_shape(amplitude: float, motors: int, periods: float, body_length: float = 1.0,
               samples: int = CYCLE_SAMPLES) -> dict[str, float]:
    """Cycle-averaged A (m), lambda (m) and A/lambda of Eq. 3 with beta0 = ``amplitude`` rad."""
    t = np.arange(samples) / samples  # one cycle at f = 1 Hz
    angles = eq3(t, motors, periods, 1.0, amplitude)
    points = chain_vertices(angles, body_length / (motors + 1))
    return cycle_shape(points, periods)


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
