"""Sub-pixel marker centres: iterated, mask-weighted centroid of the band-passed feature, and a
least-squares disc fit to a ball's silhouette (:func:`disc_fit`).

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


#: Radii the disc fit may take, as multiples of the expected ball radius: the expected one is
#: itself a measurement (blur and perspective make the ball look larger than nominal).
DISC_RADIUS_RANGE = (0.8, 1.6)


@numba.njit(cache=True, nogil=True)
def _disc_cost(s, wgt, x, y, r, cx, cy, half):
    """Sum of squared differences between ``s`` (0..1) and an anti-aliased disc of radius
    ``r`` (px) at (x, y), weighted by ``wgt`` (0..1), over the square of half-width ``half``
    about (cx, cy)."""
    h, w = s.shape
    xi = int(round(cx))
    yi = int(round(cy))
    c = 0.0
    for j in range(max(yi - half, 0), min(yi + half + 1, h)):
        dy = j - y
        for i in range(max(xi - half, 0), min(xi + half + 1, w)):
            dx = i - x
            d = r + 0.5 - math.sqrt(dx * dx + dy * dy)
            if d < 0.0:
                d = 0.0
            elif d > 1.0:
                d = 1.0
            e = s[j, i] - d
            c += wgt[j, i] * e * e
    return c


@numba.njit(cache=True, nogil=True)
def _disc_fit(s, wgt, x, y, r, r_lo, r_hi, max_shift):
    """Pattern search over (x, y, r) minimising :func:`_disc_cost` on a fixed square (so that
    costs compare): steps of 1 px halved down to 1/32 px."""
    x0, y0 = x, y
    half = int(math.ceil(2.0 * r_hi + max_shift + 1.0))
    best = _disc_cost(s, wgt, x, y, r, x0, y0, half)
    step = 1.0
    while step > 0.03:
        moved = False
        for k in range(6):
            nx, ny, nr = x, y, r
            if k == 0:
                nx = x + step
            elif k == 1:
                nx = x - step
            elif k == 2:
                ny = y + step
            elif k == 3:
                ny = y - step
            elif k == 4:
                nr = r + step
            else:
                nr = r - step
            if nr < r_lo or nr > r_hi or abs(nx - x0) > max_shift or abs(ny - y0) > max_shift:
                continue
            c = _disc_cost(s, wgt, nx, ny, nr, x0, y0, half)
            if c < best:
                best, x, y, r = c, nx, ny, nr
                moved = True
        if not moved:
            step *= 0.5
    return x, y, r, best


#: Half-width of the image corridor along a marker's mast that the disc fit ignores, as a
#: multiple of the ball radius (a mast is thinner than its ball; motion blur widens it).
MAST_HALF_WIDTH = 0.5


def mast_weights(shape: tuple[int, int], x: float, y: float, radius_px: float,
                 mast: np.ndarray | None) -> np.ndarray:
    """Weights (0 or 1) of the pixels of an image of ``shape``: 0 in the corridor where the
    mast of a ball at (x, y) (px) lies, ``mast`` being the pixel vector from the ball's centre
    to the image of the surface point below it (:meth:`Calibration.mast_vector`), else 1.

    Why: a mast differs from the bed as much as its ball does (often more: a dark rod under a
    ball of the bed's own colour), so a silhouette fit that counts it is pulled along it.
    """
    w = np.ones(shape, np.float32)
    if mast is None:
        return w
    length = float(np.hypot(*mast))
    if length < 0.5:
        return w                       # seen from straight above: the ball hides its mast
    u = np.asarray(mast, float) / length
    yy, xx = np.mgrid[0:shape[0], 0:shape[1]]
    dx, dy = xx - x, yy - y
    along = dx * u[0] + dy * u[1]
    across = np.abs(dx * u[1] - dy * u[0])
    hw = max(2.5, MAST_HALF_WIDTH * radius_px)
    w[(along > 0.3 * radius_px) & (along < length + radius_px) & (across < hw)] = 0.0
    return w


def disc_fit(silhouette: np.ndarray, x: float, y: float, radius_px: float,
             max_shift: float | None = None, mast: np.ndarray | None = None
             ) -> tuple[float, float, float]:
    """Centre (x, y) and radius (px) of the disc that best explains ``silhouette`` (0..1: how
    surely each pixel shows the ball) near the guess (``x``, ``y``), by least squares.

    Why not a centroid: a ball's silhouette in a difference image has holes where the ball
    happens to match the bed under it, and its mast and the tether wire stick to it; the
    centroid moves with every hole and every attached pixel, while the best-fitting disc is
    set by its rim only (a hole inside costs the same wherever the disc sits; a thin
    attachment costs less to leave out than the rim it would take to cover it).
    ``max_shift`` (px, default half a radius) bounds the move from the guess; ``mast`` (px
    vector, see :func:`mast_weights`) leaves the mast's corridor out of the fit.
    """
    if max_shift is None:
        max_shift = max(2.0, 0.5 * radius_px)
    lo, hi = DISC_RADIUS_RANGE
    wgt = mast_weights(silhouette.shape, x, y, radius_px, mast)
    fx, fy, fr, _ = _disc_fit(np.ascontiguousarray(silhouette, dtype=np.float32), wgt, float(x),
                              float(y), float(radius_px), lo * radius_px, hi * radius_px,
                              float(max_shift))
    return fx, fy, fr


def warm() -> None:
    """Compile (or load from the cache) this module's numba kernels on tiny inputs, so that a
    live tracker does not stall for a compile inside its first frames."""
    img = np.zeros((16, 16), np.float32)
    img[6:11, 6:11] = 1.0
    centroid(img, 8.0, 8.0, 3.0)
    disc_fit(img, 8.0, 8.0, 3.0, mast=np.array([3.0, 0.0]))
