"""Beds: the standard lattice of CONTRACT §9, pouring, levelling, saving and reloading.

The standard bed: spheres of mean diameter 5.87 mm, half 0.95x and half 1.05x (alternating on
the lattice so that both species fill the box evenly), on a simple cubic lattice of spacing
6.4 mm starting 3.2 mm from the floor and walls (27 x 27 x 31 = 22,599 spheres in the
0.18 x 0.18 m box, up to z = 200 mm), released from rest under gravity.
"""
from __future__ import annotations

import math

import numpy as np

from .params import DemParams

LATTICE_SPACING = 0.0064  # m
STANDARD_COLUMNS = (27, 27)
STANDARD_LAYERS = 31
STANDARD_PARTICLES = 27 * 27 * 31


def lattice_shape(particles: int = STANDARD_PARTICLES) -> tuple[int, int, int]:
    """Lattice (nx, ny, nz) for about ``particles`` spheres: the standard 31 layers, more or
    fewer columns (square footprint) -- CONTRACT §9's "more lattice columns".

    The result has nx*ny*31 >= particles (the caller may trim to exactly ``particles``).
    """
    if particles <= 0:
        raise ValueError("particles must be positive")
    cols = math.ceil(particles / STANDARD_LAYERS)
    nx = max(1, math.ceil(math.sqrt(cols)))
    ny = max(1, math.ceil(cols / nx))
    return nx, ny, STANDARD_LAYERS


#: Uniform random horizontal offset (m, +-) of the lattice sites. A perfect simple cubic lattice
#: of spheres falls into vertical columns that stand for ever (nothing breaks the symmetry);
#: a jitter below the 0.24 mm gap between the largest spheres keeps the start overlap-free.
LATTICE_JITTER = 0.0002
BOX_MARGIN = 0.18 - 27 * LATTICE_SPACING  # m: the standard box is 7.2 mm wider than 27 sites


def standard_bed(particles: int = STANDARD_PARTICLES, params: DemParams | None = None,
                 layers: int | None = None, seed: int = 0, jitter: float = LATTICE_JITTER):
    """Initial positions (N, 3), radii (N,) and the container (x, y) (m) of the standard bed.

    ``particles`` other than 22,599 scales the footprint (columns) and keeps 31 layers (or
    ``layers``). Returns (positions, radii, params) with ``params.container`` set to the box.
    """
    p = params or DemParams()
    nx, ny, nz = lattice_shape(particles)
    if layers is not None:
        nz = layers
        cols = math.ceil(particles / nz)
        nx = max(1, math.ceil(math.sqrt(cols)))
        ny = max(1, math.ceil(cols / nx))
    a = LATTICE_SPACING
    gx, gy, gz = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij")
    # fill layer by layer from the floor so that trimming removes top spheres
    order = np.lexsort((gx.ravel(), gy.ravel(), gz.ravel()))
    pos = np.stack([gx.ravel(), gy.ravel(), gz.ravel()], 1)[order] * a + a / 2
    pos = pos[:particles].astype(float)
    ratios = np.asarray(p.size_ratios, float)
    # alternate species in a checkerboard so neighbours differ (avoids crystallisation)
    ijk = np.rint((pos - a / 2) / a).astype(int)
    species = (ijk.sum(1)) % len(ratios)
    radii = 0.5 * p.diameter * ratios[species]
    rng = np.random.default_rng(seed)
    pos[:, :2] += rng.uniform(-jitter, jitter, size=(len(pos), 2))
    box = (nx * a + BOX_MARGIN, ny * a + BOX_MARGIN)
    return pos, radii, p.replace(container=box)
