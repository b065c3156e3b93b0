#!/usr/bin/env python3
"""A reduced-size DEM swim: the 7-segment robot at half size in a small bed, eta vs RFT.

    .venv/bin/python bench/dem_swim_reduced.py --out out/dem_swim          # ~15-30 min on 2 cores
    nice -n 10 .venv/bin/python bench/dem_swim_reduced.py --threads 1 --out out/dem_swim  # background
    .venv/bin/python bench/dem_swim_reduced.py --scale 1 --box 1.10,0.36 --depth 0.14 \\
        --cycles 2 --out out/dem_full                                       # the full-size run

``--scale`` shrinks the robot's length, width, height and depth (the spheres stay 5.87 mm, so a
half-size robot is only ~40 diameters long: coarser than the seed's). Re-running with the same
``--out`` reuses the prepared bed and resumes the swim from its checkpoint. Prints (and writes
``OUT/result.json``) eta, speed, wavelength, peak torque for DEM and for RFT on the same robot.
"""
from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scale", type=float, default=0.5, help="robot size factor (default 0.5)")
    ap.add_argument("--box", default="0.42,0.08", help="bed x,y in m (default 0.42,0.08)")
    ap.add_argument("--depth", type=float, default=0.055, help="bed depth in m (default 0.055)")
    ap.add_argument("--frequency", type=float, default=1.0, help="Hz (default 1)")
    ap.add_argument("--cycles", type=int, default=1, help="measured cycles after the ramp (default 1)")
    ap.add_argument("--ramp", type=float, default=0.25, help="ramp cycles (default 0.25)")
    ap.add_argument("--pour-steps", type=int, default=20000)
    ap.add_argument("--threads", type=int, default=None,
                    help="numba threads (default: all cores). Use 1 for a background run at low "
                         "priority on a busy host: every DEM step waits for all threads at its "
                         "barriers, and a thread that is scheduled rarely then stalls the others")
    ap.add_argument("--dem-param", action="append", default=[], metavar="NAME=VALUE",
                    help="change a contact constant or the contact law of the prepared bed for "
                         "this swim, e.g. mu_pb=0.5, rolling=cdt, mu_r=0.1 (repeatable; names as "
                         "sim_node.dem.swim.CONTACT_OVERRIDES; a new k wants a bed prepared with "
                         "it). The bed can be shared between runs: --bed")
    ap.add_argument("--bed", default=None,
                    help="prepared bed to use (default OUT/bed.npz, made there if missing)")
    ap.add_argument("--prepare-only", action="store_true",
                    help="prepare the bed (--bed, or OUT/bed.npz) and stop: variants can then share it")
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    if args.threads:
        import os
        os.environ["NUMBA_NUM_THREADS"] = str(args.threads)  # before numba is imported
    logging.basicConfig(level=logging.INFO, format="%(message)s")

    from sandswim_core.config import default_config
    from sandswim_core.errors import UserError
    from sim_node.dem import DemParams
    from sim_node.dem.swim import parse_overrides, prepare_robot_bed
    from sim_node.runs import run_wave

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    s = args.scale
    base = default_config()
    r = base.robot
    box = tuple(float(v) for v in args.box.split(","))
    cfg = base.with_changes(
        robot={"length": r.length * s, "width": r.width * s, "height": r.height * s,
               "depth": r.depth * s, "mass": r.mass * s ** 3,
               "start": {"x": 0.5 * r.length * s + 0.04, "y": box[1] / 2, "heading": 0.0}},
        wave={"frequency": args.frequency, "ramp_cycles": args.ramp})
    bed = Path(args.bed) if args.bed else out / "bed.npz"
    try:
        overrides = parse_overrides(args.dem_param)
    except UserError as exc:
        ap.error(f"--dem-param: {exc}")
    t0 = time.perf_counter()
    if not bed.exists():
        prepare_robot_bed(cfg, box, args.depth, pour_steps=args.pour_steps, out=bed)
    prep_s = time.perf_counter() - t0
    if args.prepare_only:
        print(f"bed {bed} ready ({prep_s:.0f} s)")
        return 0
    dem_cfg = cfg.with_changes(medium={"model": "dem", "preset": "dem-plastic-6mm", "bed": str(bed)},
                               dem={"params": overrides})
    t0 = time.perf_counter()
    res, m = run_wave(dem_cfg, cycles=args.cycles, physics="dem", output_dt=0.01,
                      checkpoint=out / "checkpoint.npz", checkpoint_every=0.05)
    dem_s = time.perf_counter() - t0
    _, m_rft = run_wave(cfg, cycles=args.cycles, physics="rft")
    result = {
        "robot_scale": s, "box_m": box, "bed_depth_m": args.depth, "frequency_hz": args.frequency,
        "cycles": args.cycles, "dem_params": overrides,
        "dem_law": DemParams().replace(**overrides).law_name,
        "dem": {"eta": m.eta, "speed_m_s": m.speed, "wavelength_m": m.wavelength,
                "amplitude_ratio": m.amplitude_ratio, "torque_peak_Nm": m.torque_peak,
                "wall_s": dem_s, "bed_prep_wall_s": prep_s},
        "rft": {"eta": m_rft.eta, "speed_m_s": m_rft.speed, "wavelength_m": m_rft.wavelength,
                "torque_peak_Nm": m_rft.torque_peak},
        "seed": {"eta_dem": 0.36, "eta_robot": 0.34, "eta_rft": 0.56},
    }
    (out / "result.json").write_text(json.dumps(result, indent=2))
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
