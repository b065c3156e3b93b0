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
    ap.add_argument("--out", required=True, help="JSON file to write")
    args = ap.parse_args(argv)
    if not args.bed and args.pour_mu is None:
        ap.error("give --bed or --pour-mu")

    from sandswim_core.errors import UserError
    from sim_node.dem import DemParams, DemSystem, packing_fraction
    from sim_node.dem.drag import SEGMENT_SIZE, drag_test, lengthwise_to_broadside, pour_drag_bed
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
    kw = dict(speed=0.25, depth=0.04, travel=0.05, frozen_rotation=args.frozen_rotation)
    along = drag_test(bed, 0.0, guard=args.guard, **kw)
    broad = drag_test(bed, 90.0, guard=args.guard, **kw)
    alone = drag_test(bed, 90.0, guard=0.0, **kw)
    result = {
        "bed": args.bed, "pour_mu": args.pour_mu, "dem_params": overrides,
        "dem_law": bed.params.law_name, "dem_law_params": bed.params.law,
        "frozen_rotation": args.frozen_rotation, "guard_m": args.guard,
        "packing_fraction": packing_fraction(bed, *INTERIOR),
        "f_par_0_N_per_m": along.f_par, "f_perp_90_N_per_m": broad.f_perp,
        "ratio": along.f_par / broad.f_perp,
        "alone_broadside_N": alone.f_perp * SEGMENT_SIZE[0],
        "reference_law_ratio": lengthwise_to_broadside(*medium_from_preset("plastic-6mm-reference").as_array()),
    }
    Path(args.out).write_text(json.dumps(result, indent=2))
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
