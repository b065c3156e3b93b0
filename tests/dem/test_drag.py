"""Drag tests: the RFT fit recovers known coefficients; a DEM block drags harder broadside."""
from __future__ import annotations

import numpy as np
import pytest

from sim_node.dem.drag import DragPoint, drag_test, fit_rft, rft_forces, rft_preset
from sim_node.dem.robot import level, pour_bed


def test_rft_fit_recovers_the_reference_law():
    psi = np.radians([0, 15, 30, 45, 60, 75, 90])
    fp, fl = rft_forces(psi, 34.4, 16.5, 0.0, 1.93)
    pts = [DragPoint(float(np.degrees(a)), float(p), float(q)) for a, p, q in zip(psi, fp, fl)]
    fit = fit_rft(pts)
    assert fit["C_S"] == pytest.approx(34.4, rel=0.02)
    assert fit["C_F"] == pytest.approx(16.5, rel=0.02)
    assert fit["cot_gamma0"] == pytest.approx(1.93, abs=0.06)
    preset = rft_preset(fit, 0.04, "test")
    assert preset["model"] == "rft" and preset["name"] == "dem-calibrated"


def test_dem_block_drags_harder_broadside():
    bed = pour_bed((0.16, 0.06), 0.05, seed=5)
    bed.run(8000)
    level(bed, 0.045)
    bed.run(1000)
    size = (0.03, 0.012, 0.015)
    kw = dict(speed=0.25, depth=0.01, travel=0.03, size=size)
    along = drag_test(bed, 0.0, **kw)
    broad = drag_test(bed, 90.0, **kw)
    assert along.f_par > 0.0 and broad.f_perp > 0.0  # resistive: opposes the motion
    assert broad.f_perp > 1.3 * along.f_par, (along, broad)
    assert abs(along.f_perp) < 0.5 * along.f_par  # no net sideways push when moving lengthwise
