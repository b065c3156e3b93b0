"""Measurements on a DEM state: contact forces, packing fraction, stress against depth, heap slope.

These work on a :class:`~sim_node.dem.engine.DemSystem` in numpy (not in the time loop) and are
what the physics tests and validation tools compare against theory.
"""
from __future__ import annotations

import math

import numpy as np


def contact_pairs(system):
    """All touching pairs (i, j) with their normal and tangential spring force on i (N).

    Returns (i, j, force_on_i (M, 3)). Damping is left out (a settled bed is quasi-static).
    """
    p = system.params
    ee = np.arange(len(system.pj))
    ii = system.pi.astype(np.int64)
    jj = system.pj.astype(np.int64)
    d = system.x[ii] - system.x[jj]
    r = np.linalg.norm(d, axis=1)
    rs = system.rad[ii] + system.rad[jj]
    touch = r < rs
    ii, jj, ee, d, r, rs = ii[touch], jj[touch], ee[touch], d[touch], r[touch], rs[touch]
    n = d / r[:, None]
    delta = rs - r
    fn = p.k * delta ** 1.5
    h = system.hist[ee]
    ft = -p.kt * np.sqrt(delta)[:, None] * h
    return ii, jj, fn[:, None] * n + ft


def vertical_stress(system, z_planes, area: float | None = None) -> np.ndarray:
    """Mean vertical normal stress (Pa) carried across each horizontal plane ``z`` (m).

    Sum of the vertical contact forces that particles above the plane receive from particles
    below it (the contact point must be between the two centres), divided by ``area``
    (default: the container floor).
    """
    i, j, f = contact_pairs(system)
    zi = system.x[i, 2]
    zj = system.x[j, 2]
    area = area or system.params.container[0] * system.params.container[1]
    out = []
    for z in np.atleast_1d(z_planes):
        i_above = (zi > z) & (zj <= z)
        j_above = (zj > z) & (zi <= z)
        fz = f[i_above, 2].sum() - f[j_above, 2].sum()
        out.append(fz / area)
    return np.asarray(out)


def packing_fraction(system, lo, hi) -> float:
    """Solid fraction in the box [lo, hi] (m), counting sphere volume exactly by slicing:
    each sphere contributes the part of its volume between the box's z limits, and whole
    spheres are counted in x, y (keep the box a diameter from the side walls)."""
    lo = np.asarray(lo, float)
    hi = np.asarray(hi, float)
    x, r = system.x, system.rad
    inside_xy = np.all((x[:, :2] >= lo[:2]) & (x[:, :2] <= hi[:2]), axis=1)
    z, rr = x[inside_xy, 2], r[inside_xy]
    a = np.clip(lo[2] - z, -rr, rr)
    b = np.clip(hi[2] - z, -rr, rr)
    # volume of a sphere slice between heights a and b (relative to centre)
    vol = math.pi * ((rr ** 2 * b - b ** 3 / 3) - (rr ** 2 * a - a ** 3 / 3))
    return float(vol.sum() / np.prod(hi - lo))


def heap_angle(system, x_lo: float, x_hi: float, bins: int = 8) -> float:
    """Slope (degrees) of the free surface along x between ``x_lo`` and ``x_hi`` (m).

    The surface height in each x bin is the top of its highest sphere; the angle is that of a
    least-squares line through the bin heights (bins with no sphere are skipped).
    """
    x, top = system.x[:, 0], system.x[:, 2] + system.rad
    edges = np.linspace(x_lo, x_hi, bins + 1)
    xs, hs = [], []
    for a, b in zip(edges[:-1], edges[1:]):
        sel = (x >= a) & (x < b)
        if sel.any():
            xs.append(0.5 * (a + b))
            hs.append(top[sel].max())
    if len(xs) < 2:
        return 0.0
    slope = np.polyfit(xs, hs, 1)[0]
    return float(math.degrees(math.atan(abs(slope))))
