#!/usr/bin/env python3
"""Simulator speed: simulated seconds per wall second ("x real time").

    .venv/bin/python bench/sim_speed.py [--json]

Target (issue 4): ``sim-run`` of the 7-segment robot at least 100x faster than real time.
Run it 2-3 times on a shared machine and quote the load average with each figure.
Measures (a) the physics alone (``simulate``), (b) a whole ``sim-run`` per frequency including
the bag (rosbag2 MCAP, all topics at the camera rate), for the 7-segment robot and larger
chains. Wall and process CPU time are both shown: on a shared, loaded machine the CPU figure is
the one that says what the code costs. The numba compile is excluded (warm-up run first); the
first bag of a process also loads the ``rosbags`` type store and ROS message tables (~0.5 s once),
shown separately ("first in process") and excluded from the steady-state sim-run figure.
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
sys.path.insert(0, str(ROOT))

from sandswim_core.wave import amplitude_for_ratio  # noqa: E402
from sandswim_core.config import default_config  # noqa: E402
from sim_node.runs import run_duration, wave_commands  # noqa: E402
from sim_node.rft import RFTStepper as Simulator  # noqa: E402
from sim_node.simulate import simulate, warm_up  # noqa: E402


def physics_only(cfg, f: float, cycles: int, repeat: int = 3) -> dict:
    duration = run_duration(cfg, f, cycles)
    ct, cm = wave_commands(cfg, f, duration)
    best_wall, best_cpu = float("inf"), float("inf")
    for _ in range(repeat):
        w0, c0 = time.perf_counter(), time.process_time()
        res = simulate(cfg, ct, cm, t_end=duration)
        best_wall = min(best_wall, time.perf_counter() - w0)
        best_cpu = min(best_cpu, time.process_time() - c0)
    sim = Simulator(cfg)
    sim.advance(duration, ct, cm, res.t[1:])
    steps = int(sim.stats[1])
    return {"segments": cfg.robot.segments, "frequency": f, "sim_time_s": res.sim_time_s,
            "wall_s": best_wall, "cpu_s": best_cpu, "x_realtime_wall": res.sim_time_s / best_wall,
            "x_realtime_cpu": res.sim_time_s / best_cpu, "steps": steps,
            "evaluations_per_step": float(sim.stats[0]) / max(steps, 1),
            "us_per_step_cpu": 1e6 * best_cpu / max(steps, 1)}


def full_sim_run(cfg, freqs, cycles: int, bags: bool = True) -> dict:
    sys.path.insert(0, str(ROOT))
    from sandswim_ros.cli.sim_run import simulate_sweep

    with tempfile.TemporaryDirectory() as tmp:
        w0, c0 = time.perf_counter(), time.process_time()
        s = simulate_sweep(cfg, freqs, cycles=cycles, out=Path(tmp), bags=bags, progress=False)
        wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    sim_t = sum(r["sim_time_s"] for r in s["runs"])
    bag_wall = sum(r.get("bag_wall_time_s", 0.0) for r in s["runs"])
    phys_wall = sum(r["wall_time_s"] for r in s["runs"])
    return {"frequencies": freqs, "sim_time_s": sim_t, "wall_s": wall, "cpu_s": cpu,
            "physics_wall_s": phys_wall, "other_wall_s": wall - phys_wall - bag_wall,
            "x_realtime_wall": sim_t / wall, "x_realtime_cpu": sim_t / cpu,
            "bag_wall_s": bag_wall, "bag_x_realtime_wall": sim_t / bag_wall if bag_wall else None,
            "physics_x_realtime_per_run": [r["realtime_factor"] for r in s["runs"]]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--cycles", type=int, default=3)
    args = ap.parse_args()
    base = default_config()
    warm_up(base)
    rows = [physics_only(base, f, args.cycles) for f in (0.25, 1.0)]
    for n in (15, 48):
        cfg = base.with_changes(robot={"segments": n}, wave={
            "motors": n - 1, "amplitude": amplitude_for_ratio(0.2, n - 1, 1.0)})
        warm_up(cfg)
        rows.append(physics_only(cfg, 1.0, args.cycles, repeat=1))
    cold = full_sim_run(base, [0.25, 0.5, 0.75, 1.0], args.cycles)   # pays the one-time imports
    full = full_sim_run(base, [0.25, 0.5, 0.75, 1.0], args.cycles)
    nobags = full_sim_run(base, [0.25, 0.5, 0.75, 1.0], args.cycles, bags=False)
    out = {"host_cpus": os.cpu_count(), "load_average": os.getloadavg()[0],
           "physics": rows, "sim_run_7_segments": full,
           "sim_run_7_segments_first_in_process": cold, "sim_run_7_segments_no_bags": nobags}
    if args.json:
        print(json.dumps(out, indent=2))
        return 0
    print(f"host: {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}")
    print(f"{'segments':>8} {'f Hz':>5} {'sim s':>6} {'wall s':>7} {'cpu s':>7} "
          f"{'x RT wall':>9} {'x RT cpu':>9} {'evals/step':>10} {'us/step':>8}")
    for r in rows:
        print(f"{r['segments']:>8} {r['frequency']:>5g} {r['sim_time_s']:>6.2f} {r['wall_s']:>7.3f} "
              f"{r['cpu_s']:>7.3f} {r['x_realtime_wall']:>9.0f} {r['x_realtime_cpu']:>9.0f} "
              f"{r['evaluations_per_step']:>10.1f} {r['us_per_step_cpu']:>8.1f}")
    print(f"sim-run (7 segments, 0.25/0.5/0.75/1 Hz, {args.cycles} cycles, bags written): "
          f"{full['sim_time_s']:.1f} s simulated in {full['wall_s']:.2f} s wall "
          f"({full['x_realtime_wall']:.0f}x real time; {full['x_realtime_cpu']:.0f}x per CPU second); "
          f"bag writing alone {full['bag_wall_s']:.2f} s wall ({full['bag_x_realtime_wall']:.0f}x)")
    print(f"  where the wall time goes: physics {full['physics_wall_s']:.3f} s, bags "
          f"{full['bag_wall_s']:.3f} s, the rest (commands, metrics, run config) "
          f"{full['other_wall_s']:.3f} s")
    print(f"  same, first in process (one-time rosbags/ROS imports): {cold['wall_s']:.2f} s wall "
          f"({cold['x_realtime_wall']:.0f}x real time; {cold['x_realtime_cpu']:.0f}x per CPU second)")
    print(f"sim-run --no-bags (same runs, summary.json only): {nobags['sim_time_s']:.1f} s simulated "
          f"in {nobags['wall_s']:.2f} s wall ({nobags['x_realtime_wall']:.0f}x real time; "
          f"{nobags['x_realtime_cpu']:.0f}x per CPU second)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
