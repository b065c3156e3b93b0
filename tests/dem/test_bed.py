"""A small settled bed: packing fraction, vertical stress against depth, floor load; a heap."""
from __future__ import annotations

import math

import numpy as np
import pytest

from sim_node.dem import DemParams, DemSystem, standard_bed
from sim_node.dem.analysis import heap_angle, packing_fraction, vertical_stress


@pytest.fixture(scope="module")
def settled_bed():
    """~1000 spheres (10 x 10 x 10 lattice) poured and settled with frictionless walls
    (so that the walls carry no weight and the stress is hydrostatic-like)."""
    x, r, p = standard_bed(1000, layers=10, seed=1)
    p = p.replace(mu_pw=0.0)
    s = DemSystem(x, r, p, threads=1)
    s.run(25000)
    return s


def test_bed_settles_to_random_packing(settled_bed):
    s = settled_bed
    ke_per_particle = s.kinetic_energy() / s.n
    weight_energy = s.mass.mean() * s.params.gravity * s.params.diameter
    assert ke_per_particle < 1e-2 * weight_energy  # at rest: rms speed < 3 cm/s
    h = s.surface_height(0.95)
    lx, ly = s.params.container
    d = s.params.diameter
    phi = packing_fraction(s, [d, d, d], [lx - d, ly - d, h - 2 * d])
    # frictional spheres (mu 0.1): between random loose (0.55) and random close (0.64) packing
    assert 0.55 < phi < 0.65, phi


def test_vertical_stress_grows_as_rho_g_phi_depth(settled_bed):
    s = settled_bed
    p = s.params
    lx, ly = p.container
    d = p.diameter
    h = s.surface_height(0.95)
    phi = packing_fraction(s, [d, d, d], [lx - d, ly - d, h - 2 * d])
    depths = np.array([0.3, 0.45, 0.6]) * h
    sigma = vertical_stress(s, h - depths)
    # static equilibrium with frictionless walls: the contacts across a plane carry exactly
    # the weight of the spheres above it
    above = np.array([(s.mass[s.x[:, 2] > h - dd]).sum() * p.gravity for dd in depths])
    np.testing.assert_allclose(sigma * lx * ly, above, rtol=0.05)
    # and the stress grows as rho*g*phi per unit depth (the rough surface only offsets it)
    slope = np.polyfit(depths, sigma, 1)[0]
    assert slope == pytest.approx(p.density * p.gravity * phi, rel=0.10)
    assert np.all(sigma > 0.6 * p.density * p.gravity * phi * depths)
    # the floor carries the whole weight
    weight = s.mass.sum() * p.gravity
    assert s.wall_force[:, 4].sum() == pytest.approx(weight, rel=0.02)


def _slump(mu: float, **law) -> float:
    """Granular column collapse in a slot: the slope (deg) of the heap it leaves (``law``:
    contact-law fields of DemParams, e.g. rolling="cdt", mu_r=0.2)."""
    p = DemParams(mu_pp=mu, mu_pw=mu).replace(**law)
    a = 0.0064
    nx, ny, nz = 6, 2, 14
    gx, gy, gz = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij")
    x = np.stack([gx.ravel(), gy.ravel(), gz.ravel()], 1) * a + a / 2
    rng = np.random.default_rng(3)
    x[:, :2] += rng.uniform(-2e-4, 2e-4, (len(x), 2))
    r = 0.5 * p.diameter * np.where((gx + gy + gz).ravel() % 2 == 0, 0.95, 1.05)
    p = p.replace(container=(0.20, ny * a + 0.001))
    s = DemSystem(x, r, p, threads=1)
    s.run(35000)
    front = np.quantile(s.x[:, 0], 0.98)
    return heap_angle(s, 0.2 * front, 0.9 * front, bins=6)


def test_heap_slope_rises_with_friction():
    low = _slump(0.1)
    high = _slump(0.6)
    assert 0.5 < low < 25.0, low
    assert high > low + 5.0, (low, high)


def test_heap_slope_rises_with_rolling_resistance():
    """The same collapse at mu 0.3: spheres that resist rolling (cdt, mu_r 0.2) leave a
    steeper heap than free-rolling ones."""
    free = _slump(0.3)
    resisting = _slump(0.3, rolling="cdt", mu_r=0.2)
    assert resisting > free + 4.0, (free, resisting)
