"""``sandswim calibrate impact``: fit the DEM contact law (k, G_n) to a measured impact trace."""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from ._common import finite_float


def register(sub) -> None:
    p = sub.add_parser("calibrate", help="calibrate the DEM medium (impact test)",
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
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def run_impact(args) -> int:
    import numpy as np
    import yaml

    from sandswim_core.errors import UserError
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
    (out / "fit.json").write_text(json.dumps(fit.__dict__, indent=2))
    preset = {k: v for k, v in yaml.safe_load(
        (Path(__file__).resolve().parents[2] / "sandswim_core" / "presets" / f"{args.preset}.yaml"
         ).read_text()).items()}
    preset.update(name="dem-calibrated", k=float(fit.k), G_n=float(fit.G_n),
                  source=f"sandswim calibrate impact --measured {args.measured} --speed {args.speed:g}: "
                         f"rms error {fit.rms_error:.3g} m/s^2 after {fit.evaluations} DEM impacts")
    (out / "dem-calibrated.yaml").write_text(yaml.safe_dump(preset, sort_keys=False))
    t_sim, a_sim = impact_trace(bed, args.speed, bed.params.replace(k=fit.k, G_n=fit.G_n),
                                duration=float(t_meas[-1]))
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(t_meas * 1e3, a_meas, "k.", ms=3, label="measured")
    ax.plot(t_sim * 1e3, a_sim, "r-", label=f"DEM k={fit.k:.3g}, G_n={fit.G_n:.3g}")
    ax.set_xlabel("time from contact (ms)")
    ax.set_ylabel("ball acceleration (m/s$^2$)")
    ax.set_title(f"impact at {args.speed:g} m/s")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "impact_fit.png", dpi=120)
    print(f"k = {fit.k:.4g} N/m^1.5, G_n = {fit.G_n:.4g} kg/(s m^0.5), rms error "
          f"{fit.rms_error:.3g} m/s^2 ({fit.evaluations} DEM impacts); wrote {out}/")
    del np
    return 0
