"""``sandswim bench TARGET``: throughput benchmarks that print figures (CONTRACT §7, §9).

Targets are registered in ``BENCH_TARGETS`` (name -> (help, add_arguments, run)); ``dem`` is the
standard DEM bed. Another target adds one entry.
"""
from __future__ import annotations

import argparse
import json
import os
import time


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f"{text!r}: must be a positive integer")
    return value


def _non_negative_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"{text!r}: must be >= 0")
    return value


# ---------------------------------------------------------------------------------- dem
def _dem_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--particles", type=_positive_int, default=22599, metavar="N",
                   help="spheres in the bed (default 22599 = the standard 27x27x31 lattice; other "
                        "sizes keep 31 layers and change the footprint)")
    p.add_argument("--steps", type=_positive_int, default=10000, metavar="S",
                   help="timed steps of 1e-5 s after settling (default 10000)")
    p.add_argument("--settle-steps", type=_non_negative_int, default=30000, metavar="S0",
                   help="untimed settling steps before timing (default 30000 = 0.3 s, CONTRACT §9; "
                        "shorten only for quick checks: an unsettled bed is not the standard bed)")
    p.add_argument("--threads", type=_positive_int, default=None,
                   help="numba threads (default: all cores, NUMBA_NUM_THREADS)")
    p.add_argument("--threading", choices=("team", "pool"), default="team",
                   help="team (default): persistent threads meeting at spin barriers; pool: "
                        "numba's thread pool, one launch per phase (the same numbers, slower; "
                        "for comparison). The team's spin-waits count as CPU time.")
    p.add_argument("--seed", type=int, default=0, help="seed of the lattice jitter (default 0)")
    p.add_argument("--bed", metavar="BED.npz", default=None,
                   help="start from a saved bed (e.g. one settled earlier with --save) instead of "
                        "the lattice; --particles is then ignored")
    p.add_argument("--save", metavar="BED.npz", default=None,
                   help="save the settled bed (reload with sim_node.dem.DemSystem.load)")
    p.add_argument("--dem-param", action="append", default=[], metavar="NAME=VALUE",
                   help="contact law or constant for the run, e.g. rolling=cdt, mu_r=0.1, "
                        "tangential=sliding (repeatable; the standard bed of CONTRACT §9 is the "
                        "default law: compare variants on one saved --bed)")
    p.add_argument("--json", action="store_true",
                   help="print one JSON object: particles, steps, wall_s, particle_steps_per_s, "
                        "threads, dem_law")


def _dem_run(args) -> int:
    import numba

    from sim_node.dem import DemSystem, standard_bed
    from sim_node.dem.swim import parse_overrides

    overrides = parse_overrides(args.dem_param)  # checked before any work
    if args.threads:
        if args.threads > numba.config.NUMBA_NUM_THREADS:
            from sandswim_core.errors import UserError
            raise UserError(f"--threads {args.threads}: at most {numba.config.NUMBA_NUM_THREADS} "
                            "(set NUMBA_NUM_THREADS to allow more)")
    if args.bed:
        system = DemSystem.load(args.bed, threads=args.threads)
    else:
        x, rad, params = standard_bed(args.particles, seed=args.seed)
        system = DemSystem(x, rad, params, threads=args.threads)
    system.persistent_threads = args.threading == "team"
    if overrides:
        system.params = system.params.replace(**overrides)
    show = not args.json
    system.run(20, desc="compile")  # JIT warm-up (cached after the first run), not timed
    t0 = time.perf_counter()
    system.run(max(args.settle_steps - 20, 0), progress=show, desc="settle")
    settle_s = time.perf_counter() - t0
    rebuilds0 = system.rebuilds
    t0, c0 = time.perf_counter(), time.process_time()
    system.run(args.steps, progress=show, desc="timed")
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    if args.save:
        system.save(args.save)
    result = {
        "particles": system.n, "steps": args.steps, "wall_s": round(wall, 6),
        "particle_steps_per_s": system.n * args.steps / wall, "threads": system.threads,
        "threading": args.threading, "dem_law": system.params.law_name, "settle_steps": args.settle_steps, "settle_wall_s": round(settle_s, 3),
        "rebuilds_timed": system.rebuilds - rebuilds0,
        "bed_height_m": round(system.surface_height(), 5),
        "load_average": round(os.getloadavg()[0], 2),
        # CPU of all threads over the timed steps: on a shared host, what the code costs
        "cpu_s": round(cpu, 6), "cpu_ns_per_particle_step": round(cpu * 1e9 / (system.n * args.steps), 1),
    }
    if args.json:
        print(json.dumps(result))
    else:
        print(f"{result['particles']} spheres, {args.steps} steps in {wall:.2f} s on "
              f"{result['threads']} thread(s) ({args.threading}, law {result['dem_law']}): {result['particle_steps_per_s']:.3g} particle-steps/s "
              f"(settling {args.settle_steps} steps took {settle_s:.1f} s; bed height "
              f"{result['bed_height_m'] * 1000:.1f} mm; {result['rebuilds_timed']} list rebuilds while timed)")
    return 0


BENCH_TARGETS = {
    "dem": ("DEM throughput on the standard bed of CONTRACT §9", _dem_args, _dem_run),
}


def register(sub) -> None:
    p = sub.add_parser("bench", help="throughput benchmarks (dem)",
                       description="Throughput benchmarks that print figures. "
                                   "`sandswim bench dem --help` for the DEM bed.")
    targets = p.add_subparsers(dest="target", metavar="TARGET")
    for name, (help_text, add_args, run) in BENCH_TARGETS.items():
        t = targets.add_parser(name, help=help_text, description=DEM_DESCRIPTION if name == "dem" else help_text,
                               formatter_class=argparse.RawDescriptionHelpFormatter)
        add_args(t)
        t.set_defaults(func=run)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


DEM_DESCRIPTION = """\
DEM throughput on the standard bed (CONTRACT §9): spheres of mean diameter 5.87 mm (half 0.95x,
half 1.05x), 1060 kg/m^3, started on a 6.4 mm simple cubic lattice in a 0.18 x 0.18 m box (floor
and 4 walls, open top), Hertz contacts k = 2e5 N/m^1.5, G_n = 5 kg/(s m^0.5), tangential history,
mu 0.1, time step 1e-5 s. The bed settles for --settle-steps (untimed), then
throughput = particles x steps / wall seconds over the --steps that follow.
"""
