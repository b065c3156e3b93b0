"""``sandswim demo``: the mission on the embedded defaults (the simulated seed robot), end to end.

1. A frequency sweep of the 7-segment robot in the reference RFT medium: one bag per frequency
   and ``summary.json`` (as ``sim-run``), the bags read back (our reader and the independent
   ``rosbags`` library), plots of the trajectories, speed against frequency with the eta fit
   beside the seed's, joint torques beside the seed's 0.7 N m peak.
2. A hardware-in-the-loop run of the whole graph (``sandswim run --robot sim``: serial bytes,
   emulated microcontroller, simulated robot, rendered camera, live tracker, recorder), its
   camera video and the tracker's overlay.
3. A sim-to-real diagnosis of "real" runs carrying an effect the report names only after the
   diagnosis, with the fit before and after.

All in one self-contained ``report.html`` (images and VP8/WebM videos embedded). This module is
the command line; the report is made by :mod:`sandswim_ros.reports.demo`.
"""
from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

from ._common import add_config_arg, float_list

log = logging.getLogger("sandswim.demo")

DEFAULT_FREQUENCIES = [0.25, 0.5, 0.75, 1.0]

DESCRIPTION = """\
Run the simulated robot (embedded default configuration: the seed's 7-segment robot, 4 cm deep
in 6 mm plastic particles, RFT physics) through a frequency sweep and write a report:

  DIR/report.html             plots and tables (open in a browser)
  DIR/*.png                   trajectories, speed vs frequency with the eta fit, torques
  DIR/sim_f<F>Hz.mcap         one rosbag2 MCAP bag per frequency (sandswim bag info FILE)
  DIR/summary.json            the numbers (as sandswim sim-run)

  DIR/hil/                    the hardware-in-the-loop run: run.mcap, camera.webm, overlay.webm
  DIR/diagnosis/              the sim-to-real diagnosis (report.json, report.html, plots)

report.html is one self-contained page (images and videos embedded). Takes about 2-3 minutes
on 2 cores (`make venv` has compiled the simulator already).
"""


def register(sub) -> None:
    p = sub.add_parser("demo", help="simulate the seed robot end to end and write a report",
                       description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="out/demo", metavar="DIR",
                   help="output directory (default out/demo)")
    p.add_argument("--frequency", type=float_list, default=None, metavar="F1,F2,...",
                   help=f"frequencies in Hz (default {','.join(map(str, DEFAULT_FREQUENCIES))})")
    p.add_argument("--cycles", type=int, default=3, metavar="C",
                   help="whole cycles measured per frequency after the ramp (default 3)")
    add_config_arg(p)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--hil-duration", type=float, default=6.0, metavar="S",
                   help="seconds of the hardware-in-the-loop run (default 6; 0 = skip it)")
    p.add_argument("--diagnosis-frequency", type=float_list, default=[0.5, 1.0, 1.5],
                   metavar="F1,F2,...", help="frequencies of the diagnosed runs (default 0.5,1,1.5)")
    p.add_argument("--diagnosis-cycles", type=int, default=3, metavar="C",
                   help="cycles per diagnosed run (default 3; 0 = skip the diagnosis)")
    p.set_defaults(func=run)


def run(args) -> int:
    from sandswim_core.errors import UserError
    from sandswim_ros.reports.demo import SEED, build

    from ._common import config_from_args
    from .sim_run import simulate_sweep

    t0 = time.perf_counter()
    cfg = config_from_args(args)
    freqs = args.frequency or DEFAULT_FREQUENCIES
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out}: exists and is not a directory")
    print(f"sandswim demo: simulating {cfg.robot.segments}-segment robot at "
          f"{', '.join(f'{f:g}' for f in freqs)} Hz -> {out}/", file=sys.stderr)
    summary = simulate_sweep(cfg, freqs, cycles=args.cycles, out=out, bags=True,
                             progress=not args.quiet)
    report, checks = build(out, summary, cfg, t0, hil_duration=args.hil_duration,
                           diagnosis_frequency=args.diagnosis_frequency,
                           diagnosis_cycles=args.diagnosis_cycles)
    fit = summary["fit"]
    top = max(summary["runs"], key=lambda r: r["frequency"])
    print(f"eta = {fit['eta']:.3f} (seed: {SEED['eta_dem']} DEM, {SEED['eta_robot']} robot); "
          f"peak torque amplitude {max(top['torque_amplitude']):.3f} N m "
          f"(seed {SEED['peak_torque']} N m)")
    print(f"report: {report}")
    print(f"bags:   {', '.join(str(out / n) for n in checks)}")
    print(f"done in {time.perf_counter() - t0:.1f} s")
    return 0
