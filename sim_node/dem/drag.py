"""Drag tests: a segment-sized block dragged through the bed at angles 0-90 deg, fitted to RFT.

The block (one robot segment: 0.0686 x 0.028 x 0.054 m by default) is held at the robot's depth
(top ``depth`` below the surface) and moved at constant speed in the horizontal plane, its
velocity making angle ``psi`` with its long axis. The mean force over the second half of the
travel, per unit block length, split into the components perpendicular and parallel to the axis,
is what resistive force theory (CONTRACT §6) describes::

    F_perp = C_S*sin(beta_0) + C_F*sin(psi),  F_par = C_F*cos(psi) + C_L*(1 - sin(psi)),
    tan(beta_0) = cot(gamma_0)*sin(psi)

:func:`fit_rft` finds C_S, C_F, C_L (linear least squares) and cot(gamma_0) (grid) from the
measured forces; :func:`rft_preset` turns them into a medium preset (``dem-calibrated``).

A block dragged alone meets grains on its two end faces too; a segment inside the robot's chain
does not (its neighbours cover them), and RFT's force per unit length is that of an element
inside a long body. With ``guard`` > 0 the block gets a guard block of that length at each end
of its axis, moving with it, and only the middle block's force is measured: the end faces'
share is then left out. ``guard = 0`` is the block alone, as in the seed's drag measurement
(3.2 N broadside for one motor-sized block at 4 cm, 0.25 m/s).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .engine import Body, DemSystem

SEGMENT_SIZE = (0.48 / 7, 0.028, 0.054)  # m: one robot segment (CONTRACT §2)
#: m: the default drag bed, x and y (the guarded block broadside stays 5 cm from the walls), and
#: its depth after levelling
DRAG_BED_BOX = (0.30, 0.24)
DRAG_BED_DEPTH = 0.11
#: m: least gap between the dragged blocks and a wall (refused below; the default beds leave more)
WALL_GAP = 0.01


def pour_drag_bed(params=None, progress: bool = False) -> DemSystem:
    """The default drag bed: poured (30,000 steps), levelled at DRAG_BED_DEPTH, settled (5,000)."""
    from .robot import level, pour_bed

    bed = pour_bed(DRAG_BED_BOX, DRAG_BED_DEPTH, params=params)
    bed.run(30000, progress=progress, desc="pour")
    level(bed, DRAG_BED_DEPTH)
    bed.run(5000, progress=progress, desc="settle")
    return bed


@dataclass
class DragPoint:
    psi_deg: float
    f_perp: float   # N/m, per unit block length, opposing the motion
    f_par: float    # N/m


def drag_test(bed: DemSystem, psi_deg: float, speed: float = 0.25, depth: float = 0.04,
              travel: float = 0.04, size=SEGMENT_SIZE, surface: float | None = None,
              guard: float = 0.0, frozen_rotation: bool = False) -> DragPoint:
    """Drag the block through a copy of ``bed`` at ``psi_deg`` (deg) and ``speed`` (m/s).

    ``depth`` (m): block top below the surface; ``travel`` (m): drag distance, forces averaged
    over its second half; ``size`` (m): block length, width, height; ``guard`` (m): length of
    the guard block at each end (0: none, see the module docstring); ``frozen_rotation``: the
    spheres cannot rotate (the limit of infinite rolling resistance; a probe of whether their
    rolling caps the drag). Forces per unit length of the measured block, N/m.
    """
    p = bed.params
    ids_x = bed.positions_by_id()
    rad = np.empty_like(bed.rad)
    rad[bed.ids] = bed.rad
    s = DemSystem(ids_x, rad, p, threads=bed.threads)
    if frozen_rotation:
        s.inv_i[:] = 0.0  # kept through re-sorts and carving, like every per-sphere array
    surface = s.surface_height(0.9) if surface is None else surface
    lx, ly = p.container
    psi = math.radians(psi_deg)
    # block axis along x rotated by -psi so that the velocity (+x) makes angle psi with it
    c, sn = math.cos(-psi), math.sin(-psi)
    rot = np.array([[c, -sn, 0.0], [sn, c, 0.0], [0.0, 0.0, 1.0]])
    length = size[0] + 2.0 * guard
    half_x = 0.5 * (abs(length * c) + abs(size[1] * sn))
    half_y = 0.5 * (abs(length * sn) + abs(size[1] * c))
    x0 = half_x + WALL_GAP
    if x0 + travel + half_x > lx - WALL_GAP:
        raise ValueError("bed too short for this travel")
    if half_y > 0.5 * ly - WALL_GAP:
        raise ValueError(f"bed too narrow: the blocks span {2 * half_y:.3g} m across a "
                         f"{ly:.3g} m bed")
    z = surface - depth - 0.5 * size[2]
    centre = np.array([x0, 0.5 * ly, z])
    bodies = [Body("box", size, centre=centre, rot=rot, velocity=(speed, 0.0, 0.0))]
    for side in ((-1.0, 1.0) if guard > 0.0 else ()):
        offset = side * 0.5 * (size[0] + guard) * rot[:, 0]
        bodies.append(Body("box", (guard, size[1], size[2]), centre=centre + offset, rot=rot,
                           velocity=(speed, 0.0, 0.0), name="guard"))
    s.set_bodies(bodies)
    from .robot import carve_bodies
    carve_bodies(s, range(len(bodies)))
    steps = int(round(travel / speed / p.dt))
    trace = np.zeros((steps, len(bodies), 6))
    s.run(steps, trace=trace)
    f = trace[steps // 2:, 0, :2].mean(0)  # N, force of the medium on the measured block (x, y)
    axis = rot[:2, 0]
    normal = np.array([-axis[1], axis[0]])
    # the velocity has components >= 0 along the axis and the normal; the resistive force
    # opposes them, so its magnitudes are minus its projections
    f_par = -float(f @ axis)
    f_perp = -float(f @ normal)
    return DragPoint(psi_deg, f_perp / size[0], f_par / size[0])


def rft_forces(psi, cs, cf, cl, cot_g0):
    """RFT forces per unit length (N/m) at angles ``psi`` (rad): (F_perp, F_par)."""
    psi = np.asarray(psi, float)
    beta0 = np.arctan(cot_g0 * np.sin(psi))
    return cs * np.sin(beta0) + cf * np.sin(psi), cf * np.cos(psi) + cl * (1 - np.sin(psi))


def fit_rft(points: list[DragPoint], cot_grid=None) -> dict:
    """Least-squares RFT coefficients from drag points: C_S, C_F, C_L (N/m), cot_gamma0, rms."""
    psi = np.radians([pt.psi_deg for pt in points])
    y = np.concatenate([[pt.f_perp for pt in points], [pt.f_par for pt in points]])
    best = None
    for cg in (np.linspace(0.2, 5.0, 97) if cot_grid is None else cot_grid):
        sb = np.sin(np.arctan(cg * np.sin(psi)))
        # unknowns (C_S, C_F, C_L): perp rows [sin b0, sin psi, 0], par rows [0, cos psi, 1-sin psi]
        a = np.vstack([np.c_[sb, np.sin(psi), np.zeros_like(psi)],
                       np.c_[np.zeros_like(psi), np.cos(psi), 1 - np.sin(psi)]])
        coef, *_ = np.linalg.lstsq(a, y, rcond=None)
        coef = np.maximum(coef, 0.0)
        rms = float(np.sqrt(np.mean((a @ coef - y) ** 2)))
        if best is None or rms < best["rms"]:
            best = {"C_S": float(coef[0]), "C_F": float(coef[1]), "C_L": float(coef[2]),
                    "cot_gamma0": float(cg), "rms": rms}
    return best


def lengthwise_to_broadside(cs, cf, cl, cot_g0) -> float:
    """The RFT law's drag along the axis (psi = 0) over its drag across it (psi = 90 deg): the
    shape of the law, which sets a swimmer's eta."""
    fp, fl = rft_forces([0.5 * math.pi, 0.0], cs, cf, cl, cot_g0)
    return float(fl[1] / fp[0])


def swim_eta(fit: dict, cfg=None, cycles: int = 2) -> float:
    """Wave efficiency of the robot of ``cfg`` (default: the seed's 7-segment robot and wave)
    swimming in RFT with the fitted coefficients: what the fit predicts for the DEM swim."""
    from sandswim_core.config import default_config
    from sim_node.model import RFTMedium
    from sim_node.runs import run_wave

    medium = RFTMedium(fit["C_S"], fit["C_F"], fit["C_L"], fit["cot_gamma0"], "drag fit")
    _, metrics = run_wave(cfg or default_config(), cycles=cycles, medium=medium)
    return float(metrics.eta)


def rft_preset(fit: dict, depth: float, source: str) -> dict:
    """A medium preset mapping (like plastic-6mm-reference.yaml) from :func:`fit_rft`."""
    return {"name": "dem-calibrated", "model": "rft", "depth": depth, "C_S": round(fit["C_S"], 4),
            "C_F": round(fit["C_F"], 4), "C_L": round(fit["C_L"], 4),
            "cot_gamma0": round(fit["cot_gamma0"], 4), "source": source}
