"""Sub-pixel marker centres: iterated, mask-weighted centroid of the band-passed feature.

The centroid of a radially symmetric blob inside a circular mask centred on the current guess
moves towards the true centre; iterating converges on it (trackpy's refinement). A soft-edged
mask avoids jumps when the guess crosses pixel boundaries, and a floor (a fraction of the peak)
keeps the bed texture and the band-pass surround out of the weights. Compiled with numba
(``cache=True``) because it runs on every marker of every frame.
"""
from __future__ import annotations

import math

import numba
import numpy as np

#: Mask radius in marker radii, weight floor as a fraction of the peak.
MASK_RADII = 1.25
FLOOR = 0.3


@numba.njit(cache=True, nogil=True)
def _centroid(feat, x, y, radius, iterations, tol, mask_radii, floor):
    h, w = feat.shape
    rm = mask_radii * radius
    half = int(math.ceil(rm + 1.5))
    core2 = (0.6 * radius) ** 2 if radius > 1.7 else 1e9
    mass = 0.0
    for _ in range(iterations):
        xi = int(round(x))
        yi = int(round(y))
        x0 = max(xi - half, 0)
        x1 = min(xi + half + 1, w)
        y0 = max(yi - half, 0)
        y1 = min(yi + half + 1, h)
        if x1 - x0 < 3 or y1 - y0 < 3:
            return x, y, 0.0
        peak = 0.0
        for j in range(y0, y1):
            for i in range(x0, x1):
                d2 = (i - x) ** 2 + (j - y) ** 2
                if d2 < core2 and feat[j, i] > peak:
                    peak = feat[j, i]
        thr = floor * peak
        m = 0.0
        sx = 0.0
        sy = 0.0
        for j in range(y0, y1):
            dy = j - y
            for i in range(x0, x1):
                dx = i - x
                v = feat[j, i] - thr
                if v <= 0.0:
                    continue
                wm = rm + 0.5 - math.sqrt(dx * dx + dy * dy)
                if wm <= 0.0:
                    continue
                if wm > 1.0:
                    wm = 1.0
                v *= wm
                m += v
                sx += v * dx
                sy += v * dy
        mass = m
        if m <= 0.0:
            return x, y, 0.0
        nx = x + sx / m
        ny = y + sy / m
        moved = abs(nx - x) + abs(ny - y)
        x = nx
        y = ny
        if moved < tol:
            break
    return x, y, mass


def centroid(feat: np.ndarray, x: float, y: float, radius_px: float, iterations: int = 8,
             tol: float = 0.005) -> tuple[float, float, float]:
    """Refined centre (x, y, px in ``feat`` coordinates) and mass near guess (``x``, ``y``).

    ``mass`` is the summed feature above the floor (0 when nothing is there).
    """
    return _centroid(np.ascontiguousarray(feat, dtype=np.float32), float(x), float(y),
                     float(radius_px), int(iterations), float(tol), MASK_RADII, FLOOR)
