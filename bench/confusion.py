"""Confusion table of the sim-to-real diagnosis over random sim-to-sim cases.

Each case: three runs (1, 1.5, 2 Hz, 3 cycles after the ramp), random tracking noise (0.3, 0.5
or 1 mm) and seed, and one of these truths (random magnitudes):

* ``none``; one CONTRACT §8 effect (the seven singles); a lateral wobble of the tracked markers
  (not physics, not in any library: must be "unexplained");
* ``composition``: two library effects at once (a random pair of the pairs in :data:`PAIRS`);
* out of the library (must never be reported as a library effect; the right answer is a
  discovered term with the right physics):
  ``one_joint_gain`` / ``one_joint_lag`` (one servo turns a fraction of its commanded angle /
  acts late; made by changing the commands the simulated robot executes, outside the
  simulator's effect hooks, see ``sim2real.synthetic.make_recording(command_transform=)``),
  ``time_varying`` (the servo speed limit falls linearly during a run: ``speed_drift``),
  ``body_force`` (a constant force in the container frame on the tail, random direction away
  from -x, which would be a tether drag), ``medium_drift`` (the body-particle friction changes
  linearly during a run: ``friction_drift``).

Correct: the effect(s) named with parameters within 20 % (joint exact), nothing else selected
and nothing discovered; "none" for no effect; "unexplained" for the wobble; for an
out-of-library case the right term discovered (joint exact, parameter within 20 %; a body force
within 20 % in magnitude and 20 degrees in direction) and no library effect selected.
Coverage: in every case whose model is right (correct verdict), each true parameter inside its
reported 95 % interval.

    .venv/bin/python bench/confusion.py --per-class 3 --seed 1 [--magnitude small]
        [--classes composition,body_force] [--markdown table.md] [--jsonl cases.jsonl]

All cases replay the same commands, so after the first case the nominal replays and the
screening grid come from the process-wide replay cache (``SANDSWIM_DIAGNOSE_CACHE=0`` for cold
diagnoses): the per-case wall times are those of warm diagnoses.
"""
from __future__ import annotations

import argparse
import json
import math
import time
from collections import Counter, defaultdict

import numpy as np

SINGLES = ["servo_speed_limit", "command_latency", "backlash", "joint_offset", "tether_drag",
           "friction_scale", "camera_scale"]
WOBBLE = "wobble (not in library)"
OUT_OF_LIBRARY = ["one_joint_gain", "one_joint_lag", "time_varying", "body_force",
                  "medium_drift"]
CLASSES = ["none"] + SINGLES + ["composition", WOBBLE] + OUT_OF_LIBRARY
NOISES = (0.0003, 0.0005, 0.001)
#: Library pairs of the composition class.
PAIRS = [("backlash", "friction_scale"), ("servo_speed_limit", "tether_drag"),
         ("command_latency", "joint_offset"), ("backlash", "camera_scale"),
         ("friction_scale", "command_latency"), ("servo_speed_limit", "joint_offset")]
#: The discovered term that describes each out-of-library class.
TERM_OF = {"one_joint_gain": "joint_gain", "one_joint_lag": "joint_lag",
           "time_varying": "speed_drift", "body_force": "body_force",
           "medium_drift": "friction_drift"}

#: Magnitude ranges: "typical" (clearly above the noise) and "small" (near the detection limit).
RANGES = {
    "typical": {"max_speed": (3.5, 6.0), "delay": (0.02, 0.1), "width": (0.05, 0.2),
                "offset": (0.05, 0.2), "force": (0.3, 2.0), "log_scale": (0.1, 0.5),
                "camera": (0.015, 0.06), "wobble": (0.002, 0.006),
                "gain": (0.15, 0.4), "lag": (0.03, 0.1), "speed_drift": (0.05, 0.15),
                "body_force": (0.1, 0.4), "friction_drift": (0.05, 0.2)},
    "small": {"max_speed": (6.0, 7.2), "delay": (0.004, 0.02), "width": (0.01, 0.05),
              "offset": (0.01, 0.05), "force": (0.03, 0.3), "log_scale": (0.02, 0.1),
              "camera": (0.002, 0.015), "wobble": (0.0005, 0.0015),
              "gain": (0.05, 0.15), "lag": (0.01, 0.03), "speed_drift": (0.02, 0.05),
              "body_force": (0.03, 0.1), "friction_drift": (0.02, 0.05)},
}


def _single(name: str, rng, r) -> dict:
    def u(key):
        return float(rng.uniform(*r[key]))

    sgn = float(rng.choice([-1.0, 1.0]))
    p = {"servo_speed_limit": lambda: {"max_speed": u("max_speed")},
         # on the 1 ms step of the "real" robot (sim2real.synthetic.TRUTH_DT): a delay acts at
         # the next step, so a value between steps would not be the truth
         "command_latency": lambda: {"delay": round(u("delay"), 3)},
         "backlash": lambda: {"width": u("width")},
         "joint_offset": lambda: {"joint": int(rng.integers(1, 7)), "offset": sgn * u("offset")},
         "tether_drag": lambda: {"force": u("force")},
         "friction_scale": lambda: {"scale": float(np.exp(sgn * u("log_scale")))},
         "camera_scale": lambda: {"scale": 1.0 + sgn * u("camera")}}[name]()
    return {k: (int(v) if k == "joint" else float(v)) for k, v in p.items()}


def gain_transform(joint: int, gain: float):
    """Commands as one servo executes them: joint ``joint`` (1..N) turns ``gain`` x the angle."""
    def tf(ct, cm):
        cm = np.array(cm, float)
        cm[:, joint - 1] *= gain
        return ct, cm
    return tf


def lag_transform(joint: int, lag: float):
    """Commands as executed when joint ``joint`` acts ``lag`` s late: its staircase is resampled
    on a 1 ms grid (written here, independently of sim_node's joint_lag hook)."""
    def tf(ct, cm):
        t = np.arange(0.0, float(ct[-1]) + lag + 0.02, 0.001)
        out = np.empty((t.size, cm.shape[1]))
        for j in range(cm.shape[1]):
            tj = t - (lag if j == joint - 1 else 0.0)
            idx = np.searchsorted(ct, tj + 1e-9, side="right") - 1
            out[:, j] = np.where(idx >= 0, cm[np.maximum(idx, 0), j], 0.0)
        keep = np.concatenate([[True], np.any(np.diff(out, axis=0) != 0, axis=1)])
        return t[keep], out[keep]
    return tf


def draw(cls: str, rng: np.random.Generator, magnitude: str = "typical") -> dict:
    """One random case of class ``cls``: {"effects": [(name, params)], "options": recording
    options, "truth": [(name, params)] (what a correct diagnosis names), "kind"}."""
    r = RANGES[magnitude]

    def u(key):
        return float(rng.uniform(*r[key]))

    if cls == "none":
        return {"effects": [], "options": {}, "truth": [], "kind": "none"}
    if cls == WOBBLE:
        return {"effects": [], "options": {"wobble_amplitude": u("wobble"),
                                           "wobble_frequency": float(rng.uniform(0.3, 0.6))},
                "truth": [], "kind": "unexplained"}
    if cls in SINGLES:
        p = _single(cls, rng, r)
        return {"effects": [(cls, p)], "options": {}, "truth": [(cls, p)], "kind": "library"}
    if cls == "composition":
        a, b = PAIRS[int(rng.integers(len(PAIRS)))]
        fx = [(a, _single(a, rng, r)), (b, _single(b, rng, r))]
        return {"effects": fx, "options": {}, "truth": fx, "kind": "library"}
    if cls == "one_joint_gain":
        j = int(rng.integers(1, 7))
        g = 1.0 + float(rng.choice([-1.0, 1.0])) * u("gain")
        return {"effects": [], "options": {"command_transform": gain_transform(j, g)},
                "truth": [("joint_gain", {"joint": j, "gain": g})], "kind": "discovered"}
    if cls == "one_joint_lag":
        j = int(rng.integers(1, 7))
        d = round(u("lag"), 3)   # on the 1 ms grid of lag_transform
        return {"effects": [], "options": {"command_transform": lag_transform(j, d)},
                "truth": [("joint_lag", {"joint": j, "delay": d})], "kind": "discovered"}
    if cls == "time_varying":
        p = {"rate": -u("speed_drift")}
        return {"effects": [("speed_drift", p)], "options": {},
                "truth": [("speed_drift", p)], "kind": "discovered"}
    if cls == "body_force":
        mag = u("body_force")
        ang = float(rng.uniform(-0.75 * math.pi, 0.75 * math.pi))   # away from -x (a tether)
        p = {"fx": mag * math.cos(ang), "fy": mag * math.sin(ang)}
        return {"effects": [("body_force", p)], "options": {},
                "truth": [("body_force", p)], "kind": "discovered"}
    if cls == "medium_drift":
        p = {"rate": float(rng.choice([-0.5, 1.0])) * u("friction_drift")}
        return {"effects": [("friction_drift", p)], "options": {},
                "truth": [("friction_drift", p)], "kind": "discovered"}
    raise ValueError(cls)


def verdict(rep: dict) -> str:
    if not rep["significant_mismatch"]:
        return "none"
    names = sorted(s["effect"] for s in rep["selected"]) + \
        sorted("discovered:" + d["term"] for d in rep.get("discovered", []))
    return "+".join(names) if names else "unexplained"


def _close(found: float, true: float, tol: float = 0.2) -> bool:
    return abs(found - true) <= tol * abs(true)


def params_ok(found: dict, true: dict) -> bool:
    if set(true) == {"fx", "fy"}:   # a force: magnitude and direction
        fx, fy = found.get("fx", 0.0), found.get("fy", 0.0)
        m_t, m_f = math.hypot(true["fx"], true["fy"]), math.hypot(fx, fy)
        d_ang = abs((math.atan2(fy, fx) - math.atan2(true["fy"], true["fx"]) + math.pi)
                    % (2 * math.pi) - math.pi)
        return _close(m_f, m_t) and d_ang <= math.radians(20)
    for k, v in true.items():
        if k == "joint":
            if found.get(k) != v:
                return False
        elif k not in found or not _close(found[k], v):
            return False
    return True


def judge(case: dict, rep: dict) -> tuple[bool, list]:
    """(correct, [(parameter, true value, interval) per true parameter with an interval])."""
    kind, truth = case["kind"], case["truth"]
    v = verdict(rep)
    if kind == "none":
        return v == "none", []
    if kind == "unexplained":
        return v == "unexplained", []
    if kind == "library":
        sel = {s["effect"]: s for s in rep["selected"]}
        ok = (sorted(sel) == sorted(n for n, _ in truth) and not rep.get("discovered")
              and all(params_ok(sel[n]["parameters"], p) for n, p in truth))
        cover = [(f"{n}.{k}", val, sel[n]["ci"].get(k)) for n, p in truth if n in sel
                 for k, val in p.items() if k != "joint"]
        return ok, cover
    disc = {d["term"]: d for d in rep.get("discovered", [])}
    ok = (not rep["selected"] and sorted(disc) == sorted(n for n, _ in truth)
          and all(params_ok(disc[n]["parameters"], p) for n, p in truth))
    cover = [(f"{n}.{k}", val, disc[n]["ci"].get(k)) for n, p in truth if n in disc
             for k, val in p.items() if k != "joint"]
    return ok, cover


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--per-class", type=int, default=3, help="random cases per class")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--magnitude", choices=tuple(RANGES), default="typical",
                    help="effect sizes: typical, or small (near the detection limit)")
    ap.add_argument("--classes", default=None,
                    help="comma-separated subset of: " + ", ".join(CLASSES))
    ap.add_argument("--markdown", default=None, help="also write the table as markdown here")
    ap.add_argument("--jsonl", default=None, help="append one JSON line per case here")
    args = ap.parse_args()
    classes = CLASSES if not args.classes else [c.strip() for c in args.classes.split(",")]
    bad = [c for c in classes if c not in CLASSES]
    if bad:
        ap.error(f"unknown classes {bad}; known: {', '.join(CLASSES)}")

    from tqdm import tqdm

    from sim2real import diagnose
    from sim2real.synthetic import make_recordings
    from sim_node.effects import effect

    rng = np.random.default_rng(args.seed)
    table: dict[str, Counter] = defaultdict(Counter)
    correct = Counter()
    rows = []
    # every class draws in every round (same random stream whatever --classes selects)
    cases = [(c, k) for k in range(args.per_class) for c in CLASSES]
    t_all = time.perf_counter()
    for cls, k in tqdm(cases, desc="cases"):
        case = draw(cls, rng, args.magnitude)
        noise = float(rng.choice(NOISES))
        seed = int(rng.integers(1 << 30))
        if cls not in classes:
            continue
        fx = [effect(n, **p) for n, p in case["effects"]]
        recs = make_recordings(effects=fx, noise=noise, seed=seed, **case["options"])
        t0 = time.perf_counter()
        dx = diagnose(recs)
        rep = dx.report_dict()
        dt = time.perf_counter() - t0
        v = verdict(rep)
        ok, cover = judge(case, rep)
        table[cls][v] += 1
        correct[cls] += ok
        inside = [bool(iv is not None and iv[0] <= val <= iv[1]) for _, val, iv in cover]
        truth_names = {n for n, _ in case["truth"]}
        named = {s["effect"] for s in rep["selected"]} | \
            {d["term"] for d in rep.get("discovered", [])}
        row = {"truth": cls, "kind": case["kind"],
               "true_effects": [[n, p] for n, p in case["truth"]],
               "options": {k: v for k, v in case["options"].items() if k != "command_transform"},
               "noise_m": noise, "seed": seed, "verdict": v, "correct": bool(ok),
               "selected": rep["selected"], "discovered": rep.get("discovered", []),
               "coverage": [[name, val, iv, ins] for (name, val, iv), ins in zip(cover, inside)],
               "spurious": bool(truth_names and truth_names < named),
               "wrong_library": bool(case["kind"] in ("discovered", "unexplained") and
                                     rep["selected"]),
               "wall_s": dt, "simulations": dx.timings["simulations"],
               "cached_runs": dx.timings.get("cached_runs", 0)}
        rows.append(row)
        if args.jsonl:
            with open(args.jsonl, "a") as fh:
                fh.write(json.dumps(row) + "\n")
    text = render(rows, classes, table, correct, args, time.perf_counter() - t_all)
    print(text)
    if args.markdown:
        with open(args.markdown, "w") as fh:
            fh.write(text)
    return 0


def _column(v: str) -> str:
    if v in ("none", "unexplained") or v in SINGLES:
        return v
    if v.startswith("discovered:") and "+" not in v:
        return "discovered term"
    if "discovered:" in v:
        return "library + discovered" if not v.startswith("discovered:") else "discovered term"
    return "library pair" if v.count("+") == 1 else "other"


def render(rows, classes, table, correct, args, wall_all) -> str:
    cols = ["none"] + SINGLES + ["library pair", "library + discovered", "discovered term",
                                 "unexplained", "other"]
    n_per = Counter(r["truth"] for r in rows)
    lines = ["| truth \\ verdict | " + " | ".join(cols) + " | correct |",
             "|---" * (len(cols) + 2) + "|"]
    for cls in classes:
        cnt = Counter()
        for v, n in table[cls].items():
            cnt[_column(v)] += n
        lines.append(f"| {cls} | " + " | ".join(str(cnt.get(c, 0)) for c in cols) +
                     f" | {correct[cls]}/{n_per[cls]} |")
    summary = [f"cases: {len(rows)} ({args.per_class} per class, seed {args.seed}, "
               f"{args.magnitude} magnitudes); diagnosis wall time per case: median "
               f"{np.median([r['wall_s'] for r in rows]):.1f} s, max "
               f"{max(r['wall_s'] for r in rows):.1f} s; whole run {wall_all:.0f} s; "
               f"simulations per case: median {np.median([r['simulations'] for r in rows]):.0f}"]

    def rate(sel, pred, label):
        sub = [r for r in rows if sel(r)]
        if sub:
            k = sum(bool(pred(r)) for r in sub)
            summary.append(f"{label}: {k}/{len(sub)} ({k / len(sub):.0%})")

    rate(lambda r: r["truth"] in SINGLES, lambda r: r["correct"],
         "single library effects correct (named, parameters within 20 %, joint exact)")
    rate(lambda r: r["truth"] == "composition", lambda r: r["correct"],
         "compositions correct (both named, nothing else, parameters within 20 %)")
    rate(lambda r: r["truth"] == "none", lambda r: r["correct"], "no-effect cases clean")
    rate(lambda r: r["truth"] == WOBBLE, lambda r: r["correct"],
         "wobble reported as unexplained")
    rate(lambda r: r["kind"] == "discovered", lambda r: not r["wrong_library"],
         "out-of-library cases not reported as a library effect")
    rate(lambda r: r["kind"] == "discovered", lambda r: r["correct"],
         "out-of-library cases correctly described (right term, joint, parameters)")
    rate(lambda r: r["kind"] in ("library", "discovered"), lambda r: not r["spurious"],
         "no spurious extra effect or term")
    cov = [c for r in rows if r["correct"] for c in r["coverage"]]
    cases_cov = [r for r in rows if r["correct"] and r["coverage"]]
    if cov:
        k = sum(c[3] for c in cov)
        kc = sum(all(c[3] for c in r["coverage"]) for r in cases_cov)
        summary.append(f"95 % intervals covering the truth where the model is right: "
                       f"{kc}/{len(cases_cov)} cases ({kc / len(cases_cov):.0%}), "
                       f"{k}/{len(cov)} parameters ({k / len(cov):.0%})")
    return "\n".join(lines) + "\n\n" + "\n".join(f"- {s}" for s in summary) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
