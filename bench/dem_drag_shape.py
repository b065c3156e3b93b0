#!/usr/bin/env python3
"""What sets the shape of the DEM medium's drag law? Guarded drag at psi = 0 and 90 deg.

The ratio of lengthwise to broadside drag per unit length (guarded block, see
sim_node/dem/drag.py) decides the robot's eta in RFT (docs/dem.md: 0.12 in our DEM gives 0.55;
the reference law's 0.35 gives 0.34). This probe measures it for one variant of the medium:

    .venv/bin/python bench/dem_drag_shape.py --bed drag_bed.npz --out probe.json            # as is
    .venv/bin/python bench/dem_drag_shape.py --bed drag_bed.npz --dem-param mu_pb=0.6 --out p.json
    .venv/bin/python bench/dem_drag_shape.py --bed drag_bed.npz --frozen-rotation --out p.json
    .venv/bin/python bench/dem_drag_shape.py --pour-mu 0.5 --out p.json   # a looser bed, poured
                                                                          # with more friction

``drag_bed.npz``: `sandswim calibrate drag --save-bed drag_bed.npz ...`. Each variant takes
3 drag runs (guarded 0 and 90 deg, the block alone at 90 deg), 5-10 min on 2 cores. Prints and
writes the forces (N/m), the ratio, the lone block's broadside force (N) and the packing
fraction of the bed's interior.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

INTERIOR = ((0.05, 0.05, 0.02), (0.25, 0.19, 0.08))  # m: packing-fraction box in the drag bed
#: cot gamma_0 of the 7-angle fit of the default law on the default bed (docs/dem.md): the
#: two-angle probes take it as given to predict an eta (the 7-angle fit has C_L = 0)
COT_GAMMA0_DEFAULT = 2.85


def two_angle_law(f_par_0: float, f_perp_90: float, cot_g0: float = COT_GAMMA0_DEFAULT) -> dict:
    """RFT coefficients through the guarded drag at 0 and 90 deg with ``cot_g0`` given and
    C_L = 0 (CONTRACT §6's law: F_par(0) = C_F, F_perp(90) = C_S sin(atan(cot_g0)) + C_F)."""
    import math
    cf = max(f_par_0, 0.0)
    cs = max(f_perp_90 - cf, 0.0) / math.sin(math.atan(cot_g0))
    return {"C_S": cs, "C_F": cf, "C_L": 0.0, "cot_gamma0": cot_g0, "rms": float("nan")}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bed", help="levelled drag bed (.npz); without it one is poured (--pour-mu)")
    ap.add_argument("--pour-mu", type=float, default=None,
                    help="pour a bed with this sphere and wall friction (looser packing for higher "
                         "values), then level, settle and restore the preset's friction")
    ap.add_argument("--dem-param", action="append", default=[], metavar="NAME=VALUE",
                    help="contact constant or law for the drag runs (repeatable), e.g. mu_pp=0.3, "
                         "rolling=cdt, mu_r=0.1, tangential=sliding")
    ap.add_argument("--frozen-rotation", action="store_true", help="spheres cannot rotate")
    ap.add_argument("--guard", type=float, default=0.0343, help="guard block length, m")
    ap.add_argument("--angles", default="0,90", metavar="A1,A2,...",
                    help="guarded drag angles, deg (must include 0 and 90; with 3 or more the "
                         "RFT law is fitted and the eta it predicts for the robot reported)")
    ap.add_argument("--travel", type=float, default=0.05,
                    help="drag distance, m (forces averaged over its second half)")
    ap.add_argument("--threads", type=int, default=None, help="numba threads (default: all)")
    ap.add_argument("--out", required=True, help="JSON file to write")
    args = ap.parse_args(argv)
    if not args.bed and args.pour_mu is None:
        ap.error("give --bed or --pour-mu")
    try:
        angles = sorted({float(a) for a in args.angles.split(",")})
    except ValueError:
        ap.error(f"--angles {args.angles!r}: comma-separated numbers, e.g. 0,30,60,90")
    if angles[0] != 0.0 or angles[-1] != 90.0:
        ap.error(f"--angles {args.angles!r}: must include 0 and 90")

    if args.threads:
        import os
        os.environ["NUMBA_NUM_THREADS"] = str(args.threads)  # before numba is imported
    from sandswim_core.errors import UserError
    from sim_node.dem import DemParams, DemSystem, packing_fraction
    from sim_node.dem.drag import (SEGMENT_SIZE, drag_test, fit_rft, lengthwise_to_broadside,
                                   pour_drag_bed, swim_eta)
    from sim_node.model import medium_from_preset
    from sim_node.dem.swim import parse_overrides

    try:
        overrides = parse_overrides(args.dem_param)
    except UserError as exc:
        ap.error(f"--dem-param: {exc}")
    if args.bed:
        bed = DemSystem.load(args.bed)
    else:
        nominal = DemParams()
        bed = pour_drag_bed(nominal.replace(mu_pp=args.pour_mu, mu_pw=args.pour_mu), progress=True)
        bed.params = bed.params.replace(mu_pp=nominal.mu_pp, mu_pw=nominal.mu_pw)
        bed.run(2000, progress=True, desc="settle, preset friction")
    bed.params = bed.params.replace(**overrides)
    kw = dict(speed=0.25, depth=0.04, travel=args.travel, frozen_rotation=args.frozen_rotation)
    points = [drag_test(bed, a, guard=args.guard, **kw) for a in angles]
    along, broad = points[0], points[-1]
    alone = drag_test(bed, 90.0, guard=0.0, **kw)
    fit = fit_rft(points) if len(points) >= 3 else two_angle_law(along.f_par, broad.f_perp)
    result = {
        "bed": args.bed, "pour_mu": args.pour_mu, "dem_params": overrides,
        "dem_law": bed.params.law_name, "dem_law_params": bed.params.law,
        "frozen_rotation": args.frozen_rotation, "guard_m": args.guard,
        "packing_fraction": packing_fraction(bed, *INTERIOR),
        "f_par_0_N_per_m": along.f_par, "f_perp_90_N_per_m": broad.f_perp,
        "ratio": along.f_par / broad.f_perp,
        "alone_broadside_N": alone.f_perp * SEGMENT_SIZE[0],
        "points": [pt.__dict__ for pt in points],
        "fit": fit, "fit_kind": "least squares" if len(points) >= 3 else
        f"two angles, cot_gamma0 = {COT_GAMMA0_DEFAULT} given", "rft_swim_eta": swim_eta(fit),
        "fit_ratio": lengthwise_to_broadside(fit["C_S"], fit["C_F"], fit["C_L"], fit["cot_gamma0"]),
        "reference_law_ratio": lengthwise_to_broadside(*medium_from_preset("plastic-6mm-reference").as_array()),
    }
    Path(args.out).write_text(json.dumps(result, indent=2))
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
