"""``sandswim diagnose``: sim-to-real diagnosis of recorded runs (CONTRACT §8)."""
from __future__ import annotations

import argparse
import logging
import sys

DESCRIPTION = """\
Find what the simulator leaves out. Each BAG is one recorded run (CONTRACT §4: run config,
/joint_commands and /tracking/head + /tracking/tail; runs at several frequencies or amplitudes of
the same robot). Every run's commands are replayed through the nominal model (RFT by default),
the replay is aligned with the tracked markers (rigid placement; the command delay is estimated
first) and compared: head and tail tracks, forward speed, heading drift, head-tail distance,
lateral amplitude and phase of each marker per harmonic (1f..3f), per cycle.

Then every candidate effect (servo_speed_limit max_speed rad/s, command_latency delay s,
backlash width rad, joint_offset joint 1..N + offset rad, tether_drag force N, friction_scale
scale, camera_scale scale, torque_limit max_torque N m) is fitted (bounded), ranked by
leave-one-run-out error (needs >= 2 runs; 3-4 are better) and BIC, and selected only when it
beats the nominal model on held-out runs by a clear margin; two effects are combined when one
is not enough.

Writes DIR/report.json (CONTRACT §8), DIR/details.json (per-run observables, intervals,
timings) and DIR/report.html with plots (tracks, lateral motion, residuals before/after).
Exit status 0 whatever the verdict; 2 on bad input.
"""


def register(sub) -> None:
    p = sub.add_parser("diagnose", help="sim-to-real diagnosis of recorded runs (report.json/html)",
                       description=DESCRIPTION,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("bags", nargs="+", metavar="BAG", help="recorded runs (.mcap), one per run")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory (created)")
    p.add_argument("--calibration", default=None, metavar="CALIB.yaml",
                   help="tracking calibration (CONTRACT §7) for bags that hold camera images "
                        "but no /tracking topics: the tracker is run on their video first")
    p.add_argument("--physics", choices=("rft", "dem"), default="rft",
                   help="nominal model's medium physics (default rft; dem is much slower)")
    p.add_argument("--medium", default=None, metavar="PRESET",
                   help="with --physics rft: the RFT medium preset of the nominal model, e.g. "
                        "plastic-6mm-reference or dem-calibrated (default: the runs' "
                        "medium.preset; runs recorded in DEM name a DEM preset, so they need it)")
    p.add_argument("--exclude", default="", metavar="NAME,...",
                   help="candidate effects to leave out of the library (comma-separated)")
    p.add_argument("--no-compositions", action="store_true",
                   help="never combine two effects")
    p.add_argument("--no-discovery", action="store_true",
                   help="never fit correction terms beyond the effect library (sim2real.discovery)")
    p.add_argument("--workers", type=int, default=None, metavar="K",
                   help="simulator processes, >= 1 (default: the CPU cores available, at most "
                        "4; or SANDSWIM_DIAGNOSE_WORKERS)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args) -> int:
    from tqdm import tqdm

    from sandswim_core.errors import UserError
    from sandswim_ros.bag import load_run
    from sim2real import diagnose, from_run_data, write_report
    from sim2real.recording import with_rft_medium
    from sim2real.library import effect_names

    log = logging.getLogger("sandswim.diagnose")
    exclude = [e.strip() for e in args.exclude.split(",") if e.strip()]
    known = effect_names()
    unknown = [e for e in exclude if e not in known]
    if unknown:
        raise UserError(f"--exclude: unknown effect(s) {', '.join(unknown)}; known: "
                        f"{', '.join(known)}")
    if args.workers is not None and args.workers < 1:
        raise UserError(f"--workers = {args.workers}: must be >= 1")
    if args.medium is not None and args.physics != "rft":
        raise UserError("--medium names an RFT medium preset: it applies to --physics rft only")
    recs = []
    for path in args.bags:
        run_data = load_run(path)
        if not run_data.has_tracking:
            run_data = _track(run_data, args.calibration, log)
        rec = from_run_data(run_data)
        recs.append(with_rft_medium(rec, args.medium) if args.physics == "rft" else rec)
        log.info("loaded %s: %d commands, %d head / %d tail samples", path,
                 run_data.commands_t.size, recs[-1].head_t.size, recs[-1].tail_t.size)
    bar = None if args.quiet else tqdm(desc="diagnose", unit="step", file=sys.stderr)

    def progress(step: str) -> None:
        if bar is not None:
            bar.set_postfix_str(step)
            bar.update(1)

    try:
        dx = diagnose(recs, exclude=exclude, physics=args.physics, progress=progress,
                      compositions=not args.no_compositions, workers=args.workers,
                      discovery=not args.no_discovery)
    finally:
        if bar is not None:
            bar.close()
    paths = write_report(dx, args.out)
    rep = dx.report_dict()
    found = []
    if rep["selected"]:
        found.append("selected " + ", ".join(s["effect"] for s in rep["selected"]))
    if rep["discovered"]:
        found.append("discovered " + ", ".join(d["term"] for d in rep["discovered"]))
    verdict = ("no significant mismatch" if not rep["significant_mismatch"] else
               "; ".join(found) if found else "unexplained mismatch")
    print(f"{verdict}: {paths['report']} ({dx.timings['total_s']:.1f} s, "
          f"{dx.timings['simulations']} simulations)")
    print(rep["explanation"])
    return 0


def _track(run_data, calibration, log):
    """Fill a bag's missing /tracking/head,/tail by running the tracker on its camera images."""
    from sandswim_core.errors import UserError
    from sim2real.tracked import track_images
    from tracking.calibration import load_calibration

    if calibration is None:
        raise UserError(f"{run_data.path}: no /tracking/head + /tracking/tail, only camera "
                        f"images ({run_data.image_topic}): give --calibration CALIB.yaml so the "
                        f"tracker can be run on them")
    calib = load_calibration(calibration)
    log.info("tracking %d frames of %s", run_data.image_count, run_data.path)
    ht, h, tt, tl = track_images(run_data.images(), calib, run_data.config)
    run_data.head_t, run_data.head, run_data.tail_t, run_data.tail = ht, h, tt, tl
    return run_data
