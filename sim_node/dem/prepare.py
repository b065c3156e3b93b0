"""Prepare a DEM bed with the robot in it: ``python -m sim_node.dem.prepare --out bed.npz``.

Pour the lattice (CONTRACT §9 recipe), settle, level at the bed depth, place the straight
robot ``robot.depth`` below the surface (removing the spheres in its way), settle again, save.
"""
from __future__ import annotations

import argparse
import logging
import sys

from sandswim_core.config import load_config
from sandswim_core.errors import UserError

from .params import DEFAULT_PRESET, DemParams
from .swim import POUR_STEPS, REDUCED_BOX, REDUCED_DEPTH, RESETTLE_STEPS, prepare_robot_bed


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sim_node.dem.prepare", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default=None, help="run configuration (CONTRACT §5); default: seed robot")
    ap.add_argument("--out", required=True, help="bed file to write (.npz)")
    ap.add_argument("--box", default=f"{REDUCED_BOX[0]},{REDUCED_BOX[1]}",
                    help="container x,y in m (default %(default)s; the lab's is 1.10,0.36)")
    ap.add_argument("--depth", type=float, default=REDUCED_DEPTH, help="bed depth in m (default %(default)s)")
    ap.add_argument("--preset", default=DEFAULT_PRESET, help="DEM medium preset (default %(default)s)")
    ap.add_argument("--pour-steps", type=int, default=POUR_STEPS, help="settling steps after the pour")
    ap.add_argument("--resettle-steps", type=int, default=RESETTLE_STEPS,
                    help="settling steps after levelling and after placing the robot")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    try:
        cfg = load_config(args.config)
        box = tuple(float(v) for v in args.box.split(","))
        if len(box) != 2 or min(box) <= 0:
            raise UserError(f"--box {args.box!r}: must be two positive lengths x,y in m")
        params = DemParams.from_preset(args.preset)
        system, robot = prepare_robot_bed(cfg, box, args.depth, params, seed=args.seed,
                                          pour_steps=args.pour_steps,
                                          resettle_steps=args.resettle_steps, out=args.out)
    except UserError as exc:
        print(f"prepare: error: {exc}", file=sys.stderr)
        return 2
    print(f"{args.out}: {system.n} spheres, surface at {robot.surface_z:.4f} m, robot placed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
