"""Chain kinematics and the CONTRACT §2 shape measures."""
import numpy as np
import pytest

from sandswim_core.kinematics import (chain_vertices, cycle_shape, principal_axes,
                                      shape_amplitude_wavelength, shape_amplitude_wavelengths)


def test_straight_chain_points_backwards_from_the_head():
    v = chain_vertices(np.zeros(6), 0.1)
    assert v.shape == (8, 2)
    assert np.allclose(v[:, 0], -0.1 * np.arange(8)) and np.allclose(v[:, 1], 0.0)
    a, lam = shape_amplitude_wavelength(v, periods=1.0)
    assert a == pytest.approx(0.0, abs=1e-12) and lam == pytest.approx(0.7)


def test_batched_measure_equals_the_svd_definition():
    rng = np.random.default_rng(1)
    pts = rng.normal(size=(300, 8, 2)) * [1.0, 0.3]
    a, lam = shape_amplitude_wavelengths(pts, periods=2.0)
    for k in range(300):
        c, axis, lateral = principal_axes(pts[k])
        d = pts[k] - c
        assert a[k] == pytest.approx(0.5 * np.ptp(d @ lateral), abs=1e-12)
        assert lam[k] == pytest.approx(np.ptp(d @ axis) / 2.0, abs=1e-12)


def test_measure_is_rotation_and_translation_invariant():
    rng = np.random.default_rng(2)
    p = rng.normal(size=(9, 2)) * [1.0, 0.2]
    th = 0.7
    r = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    q = p @ r.T + [3.0, -1.0]
    assert np.allclose(shape_amplitude_wavelength(p, 1.0), shape_amplitude_wavelength(q, 1.0))
    s = cycle_shape(np.stack([p, q]), 1.0)
    assert s["ratio"] == pytest.approx(s["amplitude"] / s["wavelength"])
