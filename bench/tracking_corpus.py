"""The tracker on a corpus it was not designed against (issue 20, "Must show").

Renders randomised variants with the independent generator of ``tests/tracking/
independent_synth.py`` (its own camera, image model, robot kinematics and H.264 encoder; no
code shared with ``sim_node.render``), tracks each with ``tracking.pipeline.track_video`` given
only the CONTRACT §7 calibration file and the gait (no marker size or colour hints), and prints
one row per variant:

* ``det head/tail``: detected (and within 5 mm of the truth) / in-view, unoccluded frames (%)
* ``rms head/tail``: RMS error (mm) of the detected points in those frames
* ``swap``: frames whose labels are wrong after the tracker's corrections (uncorrected swaps)
* ``speed``: forward-speed error (%) against the generator's true body speed
* ``ok``: det >= 95 % on both, RMS < 1.5 mm on both, no uncorrected swap, |speed| < 2 %
* ``warning``: the first warning the tracker wrote into summary.json (a failing variant
  must have one that names the cause)

    .venv/bin/python bench/tracking_corpus.py --variants 30 [--width 960 --height 540]
        [--markdown] [--json OUT.json] [--keep DIR]
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests" / "tracking"))

import independent_synth as synth  # noqa: E402
from sandswim_core.config import default_config  # noqa: E402
from tracking import link, pipeline  # noqa: E402
from tracking.calibration import load_calibration  # noqa: E402

#: A detection farther than this from the truth is a wrong object, not a detection (m).
WRONG_OBJECT = 0.005


def evaluate(truth: synth.Truth, res) -> dict:
    """Scores of one tracked variant against its truth (see the module docstring)."""
    t_ok = np.allclose(res.times - res.times[0], truth.times - truth.times[0], atol=2e-3)
    row = {"seed": truth.variant.seed, "tags": list(truth.variant.tags),
           "ball_mm": round(truth.variant.ball * 1000, 1), "timestamps_ok": bool(t_ok)}
    n = min(len(res.times), len(truth.times))
    wrong_label = 0
    for j, (name, est, st) in enumerate((("head", res.head, res.head_status),
                                         ("tail", res.tail, res.tail_status))):
        true = (truth.head, truth.tail)[j][:n]
        other = (truth.tail, truth.head)[j][:n]
        vis = truth.visible[:n, j]
        det = (st[:n] == link.DETECTED) & np.all(np.isfinite(est[:n]), axis=1)
        err = np.linalg.norm(est[:n] - true, axis=1)
        err_other = np.linalg.norm(est[:n] - other, axis=1)
        good = det & vis & (err < WRONG_OBJECT)
        row[f"{name}_det"] = float(good.sum() / max(vis.sum(), 1))
        sel = det & vis & np.isfinite(err)
        row[f"{name}_rms_mm"] = float(np.sqrt(np.mean(err[sel] ** 2)) * 1000) if sel.any() else None
        wrong_label += int(np.sum(det & (err_other < 0.5 * err) & (err_other < WRONG_OBJECT)))
    row["uncorrected_swaps"] = wrong_label
    row["corrected_swaps"] = len(res.swaps)
    v = res.kinematics.get("speed")
    row["speed_err_pct"] = None if v is None else float(100 * (v / truth.speed - 1))
    row["warnings"] = list(res.warnings)
    row["ok"] = bool(t_ok and min(row["head_det"], row["tail_det"]) >= 0.95
                     and all(row[f"{m}_rms_mm"] is not None and row[f"{m}_rms_mm"] < 1.5
                             for m in ("head", "tail"))
                     and wrong_label == 0 and v is not None and abs(row["speed_err_pct"]) < 2)
    return row


def run_variant(seed: int, width: int, height: int, duration: float, root: Path) -> dict:
    v = synth.random_variant(seed, width, height, duration)
    t0 = time.perf_counter()
    truth = synth.make(v, root / f"v{seed:03d}.mp4")
    t_render = time.perf_counter() - t0
    cfg = default_config().with_changes(**synth.run_config_mapping(v))
    t0 = time.perf_counter()
    res = pipeline.track_video(truth.video, load_calibration(truth.calibration), cfg)
    row = evaluate(truth, res)
    row["render_s"], row["track_s"] = round(t_render, 1), round(time.perf_counter() - t0, 1)
    return row


def _f(x, fmt="{:.0f}"):
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else fmt.format(x)


def table(rows: list[dict], markdown: bool) -> str:
    head = ["seed", "ball mm", "tags", "det head %", "det tail %", "rms head mm", "rms tail mm",
            "swaps (uncorr.)", "speed err %", "ok", "warning"]
    lines = []
    if markdown:
        lines.append("| " + " | ".join(head) + " |")
        lines.append("|" + "---|" * len(head))
    for r in rows:
        cells = [str(r["seed"]), _f(r["ball_mm"], "{:.1f}"), ", ".join(r["tags"]) or "plain",
                 _f(100 * r["head_det"]), _f(100 * r["tail_det"]),
                 _f(r["head_rms_mm"], "{:.2f}"), _f(r["tail_rms_mm"], "{:.2f}"),
                 f"{r['corrected_swaps']} ({r['uncorrected_swaps']})",
                 _f(r["speed_err_pct"], "{:+.2f}"), "yes" if r["ok"] else "NO",
                 (r["warnings"][0][:110] if r["warnings"] else "")]
        lines.append(("| " + " | ".join(cells) + " |") if markdown else "  ".join(cells))
    n_ok = sum(r["ok"] for r in rows)
    bad = [r for r in rows if not r["ok"]]
    unexplained = [r["seed"] for r in bad if not r["warnings"]]
    lines.append("")
    lines.append(f"{n_ok} of {len(rows)} variants pass ({100 * n_ok / max(len(rows), 1):.0f} %); "
                 f"failing without a warning: {unexplained or 'none'}")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--variants", type=int, default=30)
    ap.add_argument("--first-seed", type=int, default=1)
    ap.add_argument("--width", type=int, default=960)
    ap.add_argument("--height", type=int, default=540)
    ap.add_argument("--duration", type=float, default=1.6)
    ap.add_argument("--markdown", action="store_true")
    ap.add_argument("--json", default=None)
    ap.add_argument("--keep", default=None, help="keep the videos in this directory")
    args = ap.parse_args(argv)
    import logging

    logging.basicConfig(level=logging.ERROR)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(args.keep or tmp)
        root.mkdir(parents=True, exist_ok=True)
        rows = []
        for seed in range(args.first_seed, args.first_seed + args.variants):
            rows.append(run_variant(seed, args.width, args.height, args.duration, root))
            r = rows[-1]
            print(f"seed {seed}: ok={r['ok']} det {r['head_det']:.2f}/{r['tail_det']:.2f} "
                  f"rms {r['head_rms_mm']}/{r['tail_rms_mm']} speed {r['speed_err_pct']} "
                  f"({r['render_s']} s render, {r['track_s']} s track) {r['warnings'][:1]}",
                  file=sys.stderr, flush=True)
    print(table(rows, args.markdown))
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
