"""``sandswim calibrate impact|drag``: fit the DEM contact law (k, G_n) to a measured impact trace;
fit the RFT law to DEM drag tests of a segment-sized block. The fit files, presets and plots are
written by :mod:`sandswim_ros.reports.calibrate`."""
from __future__ import annotations

import argparse
from pathlib import Path

from ._common import finite_float, float_list


def register(sub) -> None:
    p = sub.add_parser("calibrate", help="calibrate the DEM medium (impact and drag tests)",
                       description="Calibrate the DEM medium against measurements.")
    targets = p.add_subparsers(dest="target", metavar="TEST")
    t = targets.add_parser(
        "impact", formatter_class=argparse.RawDescriptionHelpFormatter,
        help="fit k and G_n to a ball-impact acceleration trace",
        description="""\
Impact test (seed Fig. 2): an aluminium ball (6.35 cm, 385 g) hits the settled bed at --speed
(0.5-3 m/s; the seed fitted at 1.4 m/s). The DEM ball's acceleration (contact force / mass,
upward positive, m/s^2) is fitted to the measured trace by varying the Hertz stiffness k
(N/m^1.5) and damping G_n (kg/(s m^0.5)) of F_n = k*delta^1.5 - G_n*v_n*delta^0.5.

--measured CSV: header `t,accel`, t in s from first contact, accel in m/s^2 (gravity removed).
Writes DIR/fit.json, DIR/impact_fit.png and DIR/dem-calibrated.yaml (a medium preset; copy it
to sandswim_core/presets/ to use it by name). Each trial runs one DEM impact (seconds to minutes).""")
    t.add_argument("--measured", required=True, metavar="ACCEL.csv", help="measured trace (t,accel)")
    t.add_argument("--speed", type=finite_float, default=1.4, help="impact speed m/s, 0.5-3 (default 1.4)")
    t.add_argument("--bed", metavar="BED.npz", default=None,
                   help="settled bed to drop into (default: settle the standard bed first, ~0.3 s sim)")
    t.add_argument("--preset", default="dem-plastic-6mm", help="starting DEM preset (default %(default)s)")
    t.add_argument("--evaluations", type=int, default=25, help="max DEM impacts to run (default 25)")
    t.add_argument("--out", required=True, metavar="DIR", help="output directory")
    t.set_defaults(func=run_impact)

    d = targets.add_parser(
        "drag", formatter_class=argparse.RawDescriptionHelpFormatter,
        help="drag a segment-sized block at 0-90 deg and fit the RFT law -> dem-calibrated preset",
        description="""\
Drag test: a block the size of one robot segment (0.0686 x 0.028 x 0.054 m) is dragged at
--speed (m/s) with its top --depth below the surface, its velocity at each of --angles (deg) to
its long axis. A guard block --guard m long rides at each end of its axis, so that, as for a
segment inside the robot's chain, no grains meet the measured block's end faces. The mean
resistive force per unit length (N/m) on the middle block is fitted to the RFT law of
CONTRACT §6 (C_S, C_F, C_L, cot gamma_0). The block is also dragged alone broadside, the seed's
drag measurement (3.2 N at 4 cm, 0.25 m/s), for comparison. Writes DIR/drag.json,
DIR/drag_fit.png and DIR/dem-calibrated.yaml, a medium preset for the RFT simulator (copy it to
sandswim_core/presets/). Default bed: pour and level 0.30 x 0.24 m, 0.11 m deep (~6e4 spheres;
tens of minutes on 2 cores; --save-bed keeps it for the next run).""")
    d.add_argument("--angles", type=float_list, default=[0, 15, 30, 45, 60, 75, 90], metavar="A1,A2,...",
                   help="angles psi (deg, 0-90) between velocity and block axis (default 0,15,...,90)")
    d.add_argument("--speed", type=finite_float, default=0.25, help="m/s (default 0.25, the seed's)")
    d.add_argument("--depth", type=finite_float, default=0.04, help="block top below surface, m (default 0.04)")
    d.add_argument("--travel", type=finite_float, default=0.05, help="drag distance, m (default 0.05)")
    d.add_argument("--guard", type=finite_float, default=round(0.5 * 0.48 / 7, 4),
                   help="guard block length at each end, m (default %(default)s, half a segment; "
                        "0: the block alone, end faces included)")
    d.add_argument("--dem-param", action="append", default=[], metavar="NAME=VALUE",
                   help="change a contact constant or the contact law for the drag runs, e.g. "
                        "mu_pb=0.5, tangential=sliding, rolling=cdt, mu_r=0.1 (repeatable; "
                        "one of k, G_n, mu_pp, mu_pb, mu_pw, kt_ratio, Gt_ratio, mu_r, slip_v0, "
                        "roll_w0, tangential, rolling; the bed is poured with the preset's values)")
    d.add_argument("--bed", metavar="BED.npz", default=None, help="levelled bed (default: pour one)")
    d.add_argument("--save-bed", metavar="BED.npz", default=None, help="save the poured bed here")
    d.add_argument("--out", required=True, metavar="DIR", help="output directory")
    d.set_defaults(func=run_drag)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def run_impact(args) -> int:
    import numpy as np

    from sandswim_core.errors import UserError
    from sandswim_ros.reports.calibrate import plot_impact, write_impact_fit
    from sim_node.dem import DemParams, DemSystem, standard_bed
    from sim_node.dem.calibrate import fit_impact, impact_trace, read_trace

    if not 0.5 <= args.speed <= 3.0:
        raise UserError(f"--speed {args.speed:g}: must be in [0.5, 3] m/s (the seed's test range)")
    t_meas, a_meas = read_trace(args.measured)
    params = DemParams.from_preset(args.preset)
    if args.bed:
        bed = DemSystem.load(args.bed)
    else:
        x, r, p = standard_bed(params=params)
        bed = DemSystem(x, r, p)
        bed.run(30000, progress=True, desc="settle bed")
    fit = fit_impact(bed, t_meas, a_meas, args.speed, start=bed.params.replace(
        k=params.k, G_n=params.G_n), max_evaluations=args.evaluations, progress=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    write_impact_fit(out, fit, bed.params.law_name, args.preset, args.measured, args.speed)
    t_sim, a_sim = impact_trace(bed, args.speed, bed.params.replace(k=fit.k, G_n=fit.G_n),
                                duration=float(t_meas[-1]))
    plot_impact(out / "impact_fit.png", t_meas, a_meas, t_sim, a_sim, fit, args.speed)
    print(f"k = {fit.k:.4g} N/m^1.5, G_n = {fit.G_n:.4g} kg/(s m^0.5), rms error "
          f"{fit.rms_error:.3g} m/s^2 ({fit.evaluations} DEM impacts); wrote {out}/")
    del np
    return 0


def run_drag(args) -> int:
    from tqdm import tqdm

    from sandswim_core.errors import UserError
    from sandswim_ros.reports.calibrate import SEED_BROADSIDE_N, write_drag
    from sim_node.dem.drag import SEGMENT_SIZE, drag_test, fit_rft, lengthwise_to_broadside, swim_eta
    from sim_node.dem.swim import parse_overrides

    if not args.angles or min(args.angles) < 0 or max(args.angles) > 90:
        raise UserError(f"--angles {args.angles}: each must be in [0, 90] deg")
    if len(args.angles) < 3:
        raise UserError("--angles: need at least 3 angles to fit the RFT law")
    if args.guard < 0:
        raise UserError(f"--guard {args.guard}: must be >= 0 m")
    overrides = parse_overrides(args.dem_param)
    bed = _drag_bed(args.bed, args.save_bed)
    bed.params = bed.params.replace(**overrides)
    kw = dict(speed=args.speed, depth=args.depth, travel=args.travel)

    def drag(angle, guard):
        try:
            return drag_test(bed, angle, guard=guard, **kw)
        except ValueError as exc:
            raise UserError(f"drag test at {angle:g} deg: {exc} (shorten --travel or --guard, "
                            f"or use a larger bed)") from None

    points = [drag(a, args.guard) for a in tqdm(args.angles, desc="drag tests", unit="angle")]
    alone = drag(90.0, 0.0)
    broadside_n = alone.f_perp * SEGMENT_SIZE[0]
    fit = fit_rft(points)
    eta = swim_eta(fit)
    ratio = lengthwise_to_broadside(fit["C_S"], fit["C_F"], fit["C_L"], fit["cot_gamma0"])
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    write_drag(out, points, fit, alone, broadside_n, eta, ratio, overrides, bed.params.law_name,
               bed.params.law, speed=args.speed, depth=args.depth, guard=args.guard,
               angles=args.angles)
    print(f"C_S = {fit['C_S']:.3g} N/m, C_F = {fit['C_F']:.3g} N/m, C_L = {fit['C_L']:.3g} N/m, "
          f"cot_gamma0 = {fit['cot_gamma0']:.3g} (lengthwise / broadside {ratio:.2f}); one block alone broadside {broadside_n:.3g} N "
          f"(seed {SEED_BROADSIDE_N:g} N); the 7-segment robot in RFT with this fit swims at eta "
          f"{eta:.3g}; contact law {bed.params.law_name}; wrote {out}/")
    return 0


def _drag_bed(path, save_path):
    """The bed to drag through: loaded from ``path``, or poured, levelled and settled."""
    from sim_node.dem import DemSystem
    from sim_node.dem.drag import pour_drag_bed

    if path:
        return DemSystem.load(path)
    bed = pour_drag_bed(progress=True)
    if save_path:
        bed.save(save_path)
    return bed
