"""Confusion table of the sim-to-real diagnosis over random sim-to-sim cases.

Each case: three runs (1, 1.5, 2 Hz, 3 cycles after the ramp) simulated with one random effect
of CONTRACT §8 (random magnitude), or none, or a disturbance outside the library (a lateral
wobble of the tracked markers, random amplitude and frequency), with random tracking noise
(0.3, 0.5 or 1 mm) and seed. The diagnosis (``sim2real.diagnose``, on the arrays: the bag round
trip is covered by the tests) must name the effect (parameters within 20 %, joint exact), find
nothing, or say "unexplained".

    .venv/bin/python bench/confusion.py --per-class 3 --seed 1 [--magnitude small]
        [--markdown table.md] [--jsonl cases.jsonl]

Prints the table (rows: truth, columns: verdict) and the rates. All cases replay the same
commands, so after the first case the nominal replays and the screening grid come from the
process-wide replay cache (``sim2real.replay``; ``SANDSWIM_DIAGNOSE_CACHE=0`` for cold
diagnoses): the per-case wall times are those of warm diagnoses.
"""
from __future__ import annotations

import argparse
import json
import math
import time
from collections import Counter, defaultdict

import numpy as np

CLASSES = ["none", "servo_speed_limit", "command_latency", "backlash", "joint_offset",
           "tether_drag", "friction_scale", "camera_scale", "wobble (not in library)"]
NOISES = (0.0003, 0.0005, 0.001)


#: Magnitude ranges: "typical" (clearly above the noise) and "small" (near the detection limit).
RANGES = {
    "typical": {"max_speed": (3.5, 6.0), "delay": (0.02, 0.1), "width": (0.05, 0.2),
                "offset": (0.05, 0.2), "force": (0.3, 2.0), "log_scale": (0.1, 0.5),
                "camera": (0.015, 0.06), "wobble": (0.002, 0.006)},
    "small": {"max_speed": (6.0, 7.2), "delay": (0.004, 0.02), "width": (0.01, 0.05),
              "offset": (0.01, 0.05), "force": (0.03, 0.3), "log_scale": (0.02, 0.1),
              "camera": (0.002, 0.015), "wobble": (0.0005, 0.0015)},
}


def draw(cls: str, rng: np.random.Generator, magnitude: str = "typical") -> tuple[dict, dict]:
    """(effect parameters, recording options) of one random case of class ``cls``."""
    r = RANGES[magnitude]

    def u(key):
        return float(rng.uniform(*r[key]))

    if cls == "none":
        return {}, {}
    if cls.startswith("wobble"):
        return {}, {"wobble_amplitude": u("wobble"),
                    "wobble_frequency": float(rng.uniform(0.3, 0.6))}
    sgn = float(rng.choice([-1.0, 1.0]))
    p = {"servo_speed_limit": lambda: {"max_speed": u("max_speed")},
         "command_latency": lambda: {"delay": u("delay")},
         "backlash": lambda: {"width": u("width")},
         "joint_offset": lambda: {"joint": int(rng.integers(1, 7)), "offset": sgn * u("offset")},
         "tether_drag": lambda: {"force": u("force")},
         "friction_scale": lambda: {"scale": float(np.exp(sgn * u("log_scale")))},
         "camera_scale": lambda: {"scale": 1.0 + sgn * u("camera")}}[cls]()
    return {k: (int(v) if k == "joint" else float(v)) for k, v in p.items()}, {}


def verdict(rep: dict) -> str:
    if not rep["significant_mismatch"]:
        return "none"
    if not rep["selected"]:
        return "unexplained"
    return "+".join(s["effect"] for s in rep["selected"])


def params_ok(rep: dict, params: dict) -> bool:
    sel = rep["selected"][0]["parameters"]
    for k, v in params.items():
        if k == "joint":
            if sel.get(k) != v:
                return False
        elif abs(sel.get(k, math.inf) - v) > 0.2 * abs(v):
            return False
    return True


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--per-class", type=int, default=3, help="random cases per class")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--magnitude", choices=tuple(RANGES), default="typical",
                    help="effect sizes: typical, or small (near the detection limit)")
    ap.add_argument("--markdown", default=None, help="also write the table as markdown here")
    ap.add_argument("--jsonl", default=None, help="append one JSON line per case here")
    args = ap.parse_args()

    from tqdm import tqdm

    from sim2real import diagnose
    from sim2real.synthetic import make_recordings
    from sim_node.effects import effect

    rng = np.random.default_rng(args.seed)
    table: dict[str, Counter] = defaultdict(Counter)
    correct = Counter()
    rows = []
    cases = [(c, k) for k in range(args.per_class) for c in CLASSES]
    t_all = time.perf_counter()
    for cls, k in tqdm(cases, desc="cases"):
        params, opts = draw(cls, rng, args.magnitude)
        noise = float(rng.choice(NOISES))
        seed = int(rng.integers(1 << 30))
        fx = [effect(cls, **params)] if params else []
        recs = make_recordings(effects=fx, noise=noise, seed=seed, **opts)
        t0 = time.perf_counter()
        dx = diagnose(recs)
        rep = dx.report_dict()
        dt = time.perf_counter() - t0
        v = verdict(rep)
        table[cls][v] += 1
        if cls == "none":
            ok = v == "none"
        elif cls.startswith("wobble"):
            ok = v == "unexplained"
        else:
            ok = v == cls and params_ok(rep, params)
        correct[cls] += ok
        row = {"truth": cls, "params": params, "options": opts, "noise_m": noise, "seed": seed,
               "verdict": v, "correct": bool(ok), "selected": rep["selected"], "wall_s": dt,
               "simulations": dx.timings["simulations"],
               "cached_runs": dx.timings.get("cached_runs", 0)}
        rows.append(row)
        if args.jsonl:
            with open(args.jsonl, "a") as fh:
                fh.write(json.dumps(row) + "\n")
    cols = ["none"] + CLASSES[1:-1] + ["unexplained", "other"]
    lines = ["| truth \\ verdict | " + " | ".join(cols) + " | correct |",
             "|---" * (len(cols) + 2) + "|"]
    for cls in CLASSES:
        cnt = table[cls]
        other = sum(n for v, n in cnt.items() if v not in cols)
        cells = [str(cnt.get(c, 0)) if c != "other" else str(other) for c in cols]
        lines.append(f"| {cls} | " + " | ".join(cells) + f" | {correct[cls]}/{args.per_class} |")
    eff = [c for c in CLASSES[1:-1]]
    n_eff = len(eff) * args.per_class
    ident = sum(correct[c] for c in eff) / n_eff
    wrong_pick = sum(sum(n for v, n in table[c].items() if v not in ("none", "unexplained", c))
                     for c in eff) / n_eff
    false_alarm = 1.0 - table["none"]["none"] / args.per_class
    unexpl = correct[CLASSES[-1]] / args.per_class
    wall = [r["wall_s"] for r in rows]
    sims = [r["simulations"] for r in rows]
    cached = [r["cached_runs"] for r in rows]
    summary = [
        f"cases: {len(rows)} ({args.per_class} per class, seed {args.seed}, "
        f"{args.magnitude} magnitudes); "
        f"diagnosis wall time per case: median {np.median(wall):.1f} s, max {max(wall):.1f} s; "
        f"whole run {time.perf_counter() - t_all:.0f} s; simulations per case: median "
        f"{np.median(sims):.0f} (first case {sims[0]}), runs reused from the replay cache: "
        f"median {np.median(cached):.0f}",
        f"correct identification (effect named, parameters within 20 %, joint exact): "
        f"{ident:.0%} of {n_eff} effect cases",
        f"wrong effect named: {wrong_pick:.0%} of effect cases",
        f"false alarms (no effect, but a mismatch reported): {false_alarm:.0%} of "
        f"{args.per_class} no-effect cases",
        f"out-of-library disturbance reported as unexplained: {unexpl:.0%} of {args.per_class}",
    ]
    text = "\n".join(lines) + "\n\n" + "\n".join(f"- {s}" for s in summary) + "\n"
    print(text)
    if args.markdown:
        with open(args.markdown, "w") as fh:
            fh.write(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
