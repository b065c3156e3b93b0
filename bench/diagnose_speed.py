"""Benchmark: wall time of ``sandswim diagnose`` on four recorded runs (target: < 60 s on
2 cores, discovery included). The runs are sim-to-sim recordings (0.5, 0.75, 1.0, 1.5 Hz, 3 cycles after the
ramp, 0.5 mm tracking noise) with a servo speed limit of 4.6 rad/s, written as bags; the timing
covers loading the bags, the diagnosis and the report (HTML + plots). It is a cold diagnosis:
a fresh process, so nothing comes from the process-wide replay cache (``cached_runs`` 0).

    .venv/bin/python bench/diagnose_speed.py [--effect servo_speed_limit=4.6] [--json]
    .venv/bin/python bench/diagnose_speed.py --effect joint_gain.joint=3,joint_gain.gain=0.7
        # out of the library: the discovery runs (a generic term is found)
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "sim2real"))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--effect", default="servo_speed_limit=4.6",
                    help="effect of the 'real' runs, NAME=VALUE (sim_node.effects syntax)")
    ap.add_argument("--frequencies", default="0.5,0.75,1.0,1.5", help="Hz, one run each")
    ap.add_argument("--cycles", type=int, default=3)
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args()

    from sim2real import diagnose, from_run_data, write_report
    from sim2real.synthetic import make_recordings
    from sim_node.effects import parse_effects
    from sandswim_ros.bag import load_run
    from sim2real_bagutil import write_recording_bag

    freqs = [float(f) for f in args.frequencies.split(",")]
    effects = parse_effects(args.effect) if args.effect else []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        t0 = time.perf_counter()
        recs = make_recordings(freqs, args.cycles, effects, noise=0.0005, seed=11)
        bags = [write_recording_bag(r, tmp / f"{r.name}.mcap") for r in recs]
        t_make = time.perf_counter() - t0
        t0 = time.perf_counter()
        loaded = [from_run_data(load_run(b)) for b in bags]
        t_load = time.perf_counter() - t0
        t0 = time.perf_counter()
        c0 = os.times()
        dx = diagnose(loaded)
        c1 = os.times()
        t_dx = time.perf_counter() - t0
        cpu = (c1.user - c0.user) + (c1.system - c0.system) + \
            (c1.children_user - c0.children_user) + (c1.children_system - c0.children_system)
        t0 = time.perf_counter()
        write_report(dx, tmp / "out")
        t_rep = time.perf_counter() - t0
    rep = dx.report_dict()
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    out = {"runs": len(bags), "frequencies_hz": freqs, "cycles": args.cycles,
           "effect": args.effect, "selected": rep["selected"],
           "discovered": [{k: d[k] for k in ("term", "parameters")} for d in rep["discovered"]],
           "intervals_s": round(dx.timings.get("intervals_s", 0.0), 2),
           "discovery_s": round(dx.timings.get("discovery_s", 0.0), 2),
           "load_s": round(t_load, 2), "diagnose_s": round(t_dx, 2), "report_s": round(t_rep, 2),
           "total_s": round(t_load + t_dx + t_rep, 2), "simulations": dx.timings["simulations"],
           "cached_runs": dx.timings.get("cached_runs", 0),
           "simulation_s": round(dx.timings["simulation_s"], 2),
           "diagnose_cpu_s": round(cpu, 2), "workers": dx.timings.get("workers"),
           "making_recordings_s": round(t_make, 2), "cores": cores,
           "load_average": os.getloadavg()[0] if hasattr(os, "getloadavg") else None}
    if args.json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            print(f"{k:20s} {v}")
        print(f"target: total < 60 s on 2 cores -> {'OK' if out['total_s'] < 60 else 'SLOW'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
