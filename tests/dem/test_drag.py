"""Drag tests: the RFT fit recovers known coefficients; a DEM block drags harder broadside."""
from __future__ import annotations

import numpy as np
import pytest

from sandswim_ros.cli import main
from sim_node.dem.drag import (DragPoint, drag_test, fit_rft, lengthwise_to_broadside, rft_forces,
                               rft_preset, swim_eta)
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


@pytest.fixture(scope="module")
def small_bed():
    bed = pour_bed((0.16, 0.06), 0.05, seed=5)
    bed.run(8000)
    level(bed, 0.045)
    bed.run(1000)
    return bed


SMALL_BLOCK = dict(speed=0.25, depth=0.01, travel=0.03, size=(0.03, 0.012, 0.015))


def test_dem_block_drags_harder_broadside(small_bed):
    along = drag_test(small_bed, 0.0, **SMALL_BLOCK)
    broad = drag_test(small_bed, 90.0, **SMALL_BLOCK)
    assert along.f_par > 0.0 and broad.f_perp > 0.0  # resistive: opposes the motion
    assert broad.f_perp > 1.3 * along.f_par, (along, broad)
    assert abs(along.f_perp) < 0.5 * along.f_par  # no net sideways push when moving lengthwise


def test_guards_take_the_end_faces_off_the_measured_block(small_bed):
    """Lengthwise, a block alone pushes grains with its front face; between two guards it only
    rubs along its sides, as a segment inside the robot does."""
    alone = drag_test(small_bed, 0.0, **SMALL_BLOCK)
    guarded = drag_test(small_bed, 0.0, guard=0.015, **SMALL_BLOCK)
    assert 0.0 < guarded.f_par < 0.3 * alone.f_par, (alone, guarded)


def test_a_block_too_wide_for_the_bed_is_refused(small_bed):
    with pytest.raises(ValueError, match="bed too narrow"):
        drag_test(small_bed, 90.0, guard=0.02, **SMALL_BLOCK)


def test_swim_eta_of_a_fit_follows_the_ratio_of_lateral_to_axial_drag():
    """The reference law gives the 7-segment robot eta 0.34 (docs/simulation.md); less axial
    resistance (lower C_F) lets it swim more efficiently, more makes it slip."""
    ref = {"C_S": 34.4, "C_F": 16.5, "C_L": 0.0, "cot_gamma0": 1.93}
    eta_ref = swim_eta(ref)
    assert eta_ref == pytest.approx(0.34, abs=0.02)
    assert swim_eta({**ref, "C_F": 8.0}) > eta_ref + 0.05
    assert swim_eta({**ref, "C_F": 40.0}) < eta_ref - 0.05
    assert swim_eta({**ref, "C_S": 2 * 34.4, "C_F": 2 * 16.5}) == pytest.approx(eta_ref, abs=1e-3)
    # the law's shape: F_par(0) / F_perp(90) = C_F / (C_S sin(atan(cot g0)) + C_F)
    assert lengthwise_to_broadside(34.4, 16.5, 0.0, 1.93) == pytest.approx(0.3507, abs=1e-4)


@pytest.mark.parametrize("argv, message", [
    (["--angles", "0,90"], "need at least 3 angles"),
    (["--angles", "0,45,120"], "each must be in [0, 90] deg"),
    (["--guard", "-0.01"], "--guard -0.01: must be >= 0 m"),
    (["--dem-param", "mu_x=1"], "not a contact parameter a run can change"),
    (["--dem-param", "mu_pb=-1"], "mu_pb = -1.0: must be >= 0"),
])
def test_drag_cli_refuses_bad_arguments_before_any_work(tmp_path, capsys, argv, message):
    assert main(["calibrate", "drag", *argv, "--out", str(tmp_path / "out")]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_sphere_rolling_caps_the_skin_drag(small_bed):
    """Lengthwise, spheres at the block's faces roll: more body friction barely raises the drag.
    With their rotation frozen they must slide, and the drag follows the body friction
    (docs/dem.md, "Why our DEM swims at 0.53"; 0.71 and 0.76 N/m free, 2.7 N/m frozen)."""
    kw = dict(SMALL_BLOCK, guard=0.015)
    nominal = small_bed.params
    try:
        free_low = drag_test(small_bed, 0.0, **kw)
        small_bed.params = nominal.replace(mu_pb=0.6)
        free_high = drag_test(small_bed, 0.0, **kw)
        frozen_high = drag_test(small_bed, 0.0, frozen_rotation=True, **kw)
    finally:
        small_bed.params = nominal
    assert free_high.f_par < 1.5 * free_low.f_par, (free_low, free_high)
    assert frozen_high.f_par > 2.0 * free_high.f_par, (free_high, frozen_high)
