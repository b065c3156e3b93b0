#!/usr/bin/env python3
"""A real mismatch (issue 15 item 5): DEM recordings diagnosed against the RFT model.

Our own DEM is the first "reality" the diagnosis can be tried on: nothing in it was built from
the effect library or the discovery terms, so whatever the diagnosis names about the DEM-RFT gap
is a finding, not a construction. At reduced scale it is cheap:

    nice -n 10 env NUMBA_NUM_THREADS=1 .venv/bin/python bench/diagnose_dem_vs_rft.py --out out/dem_dx
    .venv/bin/python bench/diagnose_dem_vs_rft.py --out out/dem_dx --json docs/data/diagnose_dem_vs_rft.json

Steps (each timed; a step whose output exists in ``--out`` is reused, so a rerun only redoes
what is missing, and ``--presets`` alone re-diagnoses the same bags):

1. ``run-dem.yaml``: a small robot (5 segments, 0.20 m, 0.02 x 0.015 m section, top 8 mm deep,
   4 motors, Eq. 3 wave xi = 1, beta0 = 0.55 rad: peak joint speed 2 pi f beta0 = 6.9 rad/s at
   2 Hz, under the servos' 7.48) and ``medium: {model: dem, bed: bed.npz}``;
2. ``python -m sim_node.dem.prepare``: pour, settle, level, carve the robot in (0.48 x 0.08 m,
   0.04 m deep: 7,789 spheres, 11-27 s on one core);
3. ``sandswim sim-run --physics dem`` per frequency (0.5, 1, 1.5, 2 Hz, 3 cycles after the
   ramp): the bags, as sim-run writes them (tracking = the simulated markers, no noise added:
   the DEM's own granular jitter is the only "tracking noise");
4. ``sandswim diagnose --medium PRESET`` on the four bags against the RFT model of the same robot,
   once per RFT medium preset (default ``plastic-6mm-reference``, the seed's reference law, and
   ``dem-calibrated``, the RFT law fitted to this DEM's drag by ``sandswim calibrate drag``);
5. a summary: the DEM's swim (eta, speed per run, from summary.json), RFT's on the same robot
   and wave with each preset, and each diagnosis' verdict, selected effects and discovered terms
   with their 95 % intervals and held-out errors, and the friction_scale that fits each run
   alone (a few seconds of RFT replays). ``--json`` writes it (docs/data/).

Heavy steps run as subprocesses under the caller's niceness; ``--jobs 2`` records two
frequencies at a time (one numba thread each).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

#: the small robot and wave (see the module docstring); lengths m, mass kg, angles rad
ROBOT = {"segments": 5, "length": 0.20, "width": 0.02, "height": 0.015, "depth": 0.008,
         "mass": 0.1}
WAVE = {"motors": 4, "periods": 1.0, "amplitude": 0.55}


def _exe(name: str) -> str:
    return str(Path(sys.executable).with_name(name))


def _env() -> dict:
    env = dict(os.environ)
    env.setdefault("NUMBA_NUM_THREADS", "1")   # shared 2-core host: one thread per process
    # the console scripts next to sys.executable import the package installed (editable) in
    # that venv, which may be another checkout: put this one first so they run its code
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT)] + [p for p in
                                        env.get("PYTHONPATH", "").split(os.pathsep) if p])
    return env


def _run(cmd: list[str], log: Path) -> float:
    """Run ``cmd`` (output to ``log``), raise on failure; returns the wall time (s)."""
    t0 = time.perf_counter()
    with open(log, "w") as fh:
        fh.write(" ".join(cmd) + "\n")
        fh.flush()
        res = subprocess.run(cmd, stdout=fh, stderr=subprocess.STDOUT, env=_env(), cwd=ROOT)
    if res.returncode != 0:
        raise SystemExit(f"failed ({res.returncode}): {' '.join(cmd)}; see {log}")
    return time.perf_counter() - t0


def write_config(out: Path, box: tuple[float, float], bed: Path) -> Path:
    """The run config of the DEM runs (``run-dem.yaml``); returns its path."""
    from sandswim_core.config import default_config

    cfg = default_config().with_changes(
        robot=dict(ROBOT, start={"x": 0.5 * ROBOT["length"] + 0.045, "y": 0.5 * box[1],
                                 "heading": 0.0}),
        wave=WAVE,
        medium={"model": "dem", "preset": "dem-plastic-6mm", "bed": str(bed.resolve())})
    path = out / "run-dem.yaml"
    path.write_text(cfg.to_yaml())
    return path


def rft_swim(cfg_path: Path, preset: str, freqs: list[float], cycles: int) -> list[dict]:
    """RFT's swim of the same robot and wave with medium ``preset``: eta, speed per frequency."""
    from sandswim_core.config import load_config
    from sim_node.runs import run_wave

    cfg = load_config(cfg_path).with_changes(medium={"model": "rft", "preset": preset})
    out = []
    for f in freqs:
        _, m = run_wave(cfg.with_changes(wave={"frequency": f}), cycles=cycles, physics="rft")
        out.append({"frequency": f, "eta": m.eta, "speed": m.speed, "wavelength": m.wavelength})
    return out


def scale_per_run(bags: list[str], preset: str, n: int = 41) -> list[dict]:
    """The friction_scale that fits each run best on its own (log grid over the effect's
    bounds 0.25-4, parabolic refinement in the log): a stand-in that differs between
    frequencies is a rate dependence the quasi-static RFT cannot express."""
    import math

    import numpy as np
    from sandswim_ros.bag import load_run
    from sim2real import Replayer, from_run_data, residual
    from sim2real.recording import with_rft_medium
    from sim_node.effects import effect

    recs = [with_rft_medium(from_run_data(load_run(b)), preset) for b in bags]
    rp = Replayer(recs, shared=False)
    u = np.linspace(math.log(0.25), math.log(4.0), n)
    out = []
    for i, r in enumerate(recs):
        rms = np.array([math.sqrt(residual(r, rp.predict(
            i, [effect("friction_scale", scale=float(math.exp(v)))])).mean_sq) for v in u])
        k = int(np.clip(np.argmin(rms), 1, n - 2))
        y0, y1, y2 = rms[k - 1:k + 2] ** 2
        den = y0 - 2 * y1 + y2
        best = u[k] + (0.5 * (y0 - y2) / den * (u[1] - u[0]) if den > 0 else 0.0)
        out.append({"run": r.name, "frequency_hz": r.frequency, "scale": float(math.exp(best)),
                    "rms_m": float(rms.min()), "nominal_rms_m": math.sqrt(residual(
                        r, rp.predict(i, [])).mean_sq)})
    return out


def summarize_diagnosis(d: Path) -> dict:
    """The verdict of one ``sandswim diagnose`` output directory, in a few numbers."""
    rep = json.loads((d / "report.json").read_text())
    det = json.loads((d / "details.json").read_text())
    kind = ("none" if not rep["significant_mismatch"] else
            "library" if rep["selected"] and not rep["discovered"] else
            "library + discovered" if rep["selected"] else
            "discovered" if rep["discovered"] else "unexplained")
    # report.json's selected entries carry effect, parameters, ci (CONTRACT §8); the held-out
    # errors are those of the matching candidate ("a+b" for a pair)
    cands = {c["effect"]: c for c in rep["candidates"]}
    sel_name = "+".join(s["effect"] for s in rep["selected"])
    sel_cand = cands.get(sel_name, {})
    selected = []
    for s in rep["selected"]:
        e = {k: s.get(k) for k in ("effect", "parameters", "ci")}
        for k in ("heldout_error_before", "heldout_error_after", "bic_delta"):
            e[k] = sel_cand.get(k)
        selected.append(e)
    out = {"verdict": kind, "significant_mismatch": rep["significant_mismatch"],
           "selected": selected,
           "discovered": [{k: t.get(k) for k in ("term", "parameters", "ci", "description",
                                                   "heldout_error_before", "heldout_error_after")}
                          for t in rep.get("discovered", [])],
           "candidates": rep["candidates"],
           "located": rep.get("located"), "explanation": rep["explanation"],
           "noise_m": det.get("noise_m"), "timings": det.get("timings_s")}
    for key in ("before", "after"):   # per run: rms residual, estimated delay, top observables
        if key in det:
            out[f"runs_{key}"] = [
                {"run": c["run"], "frequency_hz": c["frequency_hz"], "rms_m": c["rms_m"],
                 "excess_m": c["excess_m"], "significant": c["significant"],
                 "delay_s": c["delay_s"],
                 "top_observables": sorted(c["observables"], key=lambda o: -abs(o["z"]))[:4]}
                for c in det[key]]
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True, metavar="DIR")
    ap.add_argument("--frequencies", default="0.5,1,1.5,2", help="Hz, one DEM run each")
    ap.add_argument("--cycles", type=int, default=3, help="whole cycles after the ramp")
    ap.add_argument("--box", default="0.48,0.08", help="bed x,y (m)")
    ap.add_argument("--depth", type=float, default=0.04, help="bed depth (m)")
    ap.add_argument("--pour-steps", type=int, default=12000)
    ap.add_argument("--resettle-steps", type=int, default=2000)
    ap.add_argument("--presets", default="plastic-6mm-reference,dem-calibrated",
                    help="RFT medium presets to diagnose against (comma-separated)")
    ap.add_argument("--jobs", type=int, default=1, help="DEM runs at a time")
    ap.add_argument("--workers", type=int, default=2,
                    help="diagnose --workers (processes; 1 on a host with one core to spare)")
    ap.add_argument("--json", default=None, metavar="FILE", help="write the summary here too")
    args = ap.parse_args(argv)

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    box = tuple(float(v) for v in args.box.split(","))
    freqs = [float(f) for f in args.frequencies.split(",")]
    presets = [p.strip() for p in args.presets.split(",") if p.strip()]
    timings: dict = {}
    if (out / "summary.json").exists():   # the wall times of the steps reused from a past run
        timings.update(json.loads((out / "summary.json").read_text()).get("timings_s", {}))
    bed = out / "bed.npz"
    cfg_path = write_config(out, box, bed)

    if not bed.exists():
        timings["prepare_bed_s"] = _run(
            [sys.executable, "-m", "sim_node.dem.prepare", "--config", str(cfg_path), "--out",
             str(bed), "--box", f"{box[0]},{box[1]}", "--depth", str(args.depth),
             "--pour-steps", str(args.pour_steps), "--resettle-steps", str(args.resettle_steps)],
            out / "prepare.log")
        print(f"bed prepared in {timings['prepare_bed_s']:.0f} s", flush=True)

    def record(f: float) -> tuple[float, float | None]:
        d = out / f"dem_{f:g}Hz"
        if (d / "summary.json").exists():
            return f, None
        return f, _run([_exe("sandswim"), "sim-run", "--config", str(cfg_path), "--physics",
                        "dem", "--frequency", f"{f:g}", "--cycles", str(args.cycles), "--quiet",
                        "--out", str(d)], out / f"sim-run_{f:g}Hz.log")

    with ThreadPoolExecutor(max(1, args.jobs)) as pool:   # longest runs first
        for f, wall in pool.map(record, sorted(freqs)):
            if wall is not None:
                timings[f"record_{f:g}Hz_s"] = wall
                print(f"DEM run at {f:g} Hz recorded in {wall:.0f} s", flush=True)

    dem_runs, bags = [], []
    for f in freqs:
        s = json.loads((out / f"dem_{f:g}Hz" / "summary.json").read_text())
        r = s["runs"][0]
        dem_runs.append({k: r[k] for k in ("frequency", "eta", "speed", "wavelength",
                                           "lateral_speed", "torque_peak", "wall_time_s",
                                           "sim_time_s")})
        bags.append(str(out / f"dem_{f:g}Hz" / r["bag"]))

    diagnoses = {}
    for preset in presets:
        d = out / f"diagnose_{preset}"
        if not (d / "report.json").exists():
            wall = _run([_exe("sandswim"), "diagnose", *bags, "--medium", preset, "--quiet",
                         "--workers", str(args.workers), "--out", str(d)],
                        out / f"diagnose_{preset}.log")
            timings[f"diagnose_{preset}_s"] = wall
            print(f"diagnosed against RFT ({preset}) in {wall:.0f} s", flush=True)
        diagnoses[preset] = summarize_diagnosis(d)
        t0 = time.perf_counter()
        diagnoses[preset]["friction_scale_per_run"] = scale_per_run(bags, preset)
        timings[f"scale_per_run_{preset}_s"] = time.perf_counter() - t0

    from sim_node.dem import DemSystem

    n_spheres = int(DemSystem.load(bed).n)
    summary = {
        "robot": ROBOT, "wave": WAVE, "box_m": list(box), "bed_depth_m": args.depth,
        "spheres": n_spheres, "cycles": args.cycles,
        "dem": dem_runs,
        "rft": {p: rft_swim(cfg_path, p, freqs, args.cycles) for p in presets},
        "diagnoses": diagnoses, "timings_s": timings,
        "command": "bench/diagnose_dem_vs_rft.py " + " ".join(argv if argv is not None
                                                                else sys.argv[1:]),
    }
    text = json.dumps(summary, indent=2)
    (out / "summary.json").write_text(text + "\n")
    if args.json:
        Path(args.json).write_text(text + "\n")
    print_summary(summary)
    return 0


def _mm(v) -> str:
    return "?" if v is None else f"{1000 * v:.2f}"


def print_summary(s: dict) -> None:
    print(f"\nDEM bed {s['box_m'][0]} x {s['box_m'][1]} m, {s['spheres']} spheres")
    print("f (Hz) | DEM eta | " + " | ".join(f"RFT eta ({p})" for p in s["rft"]))
    for k, r in enumerate(s["dem"]):
        print(f"{r['frequency']:g} | {r['eta']:.3f} | "
              + " | ".join(f"{s['rft'][p][k]['eta']:.3f}" for p in s["rft"]))
    for p, d in s["diagnoses"].items():
        print(f"\nagainst RFT ({p}): {d['verdict']}")
        for e in d["selected"]:
            print(f"  selected {e['effect']} {e['parameters']} ci {e['ci']} held-out "
                  f"{_mm(e['heldout_error_before'])} -> {_mm(e['heldout_error_after'])} mm")
        for t in d["discovered"]:
            print(f"  discovered {t['term']} {t['parameters']} ci {t['ci']} held-out "
                  f"{_mm(t['heldout_error_before'])} -> {_mm(t['heldout_error_after'])} mm: "
                  f"{t['description']}")
        print("  " + d["explanation"].replace("\n", "\n  "))
        print("  best friction_scale per run alone: " + ", ".join(
            f"{r['frequency_hz']:g} Hz {r['scale']:.2f} ({_mm(r['rms_m'])} mm)"
            for r in d.get("friction_scale_per_run", [])))


if __name__ == "__main__":
    sys.exit(main())
