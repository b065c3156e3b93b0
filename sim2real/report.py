"""Write a diagnosis: ``DIR/report.json`` (CONTRACT §8), ``DIR/details.json`` (everything else)
and ``DIR/report.html`` for people, with PNG plots (matplotlib, Agg backend): measured tracks
with the nominal and the fitted replays over them, residuals before and after, the observables
that differ, and the candidate ranking table.
"""
from __future__ import annotations

import html
import json
import math
from pathlib import Path

import numpy as np

from .diagnose import Diagnosis
from .replay import residual


def write_report(dx: Diagnosis, out_dir: str | Path) -> dict[str, Path]:
    """Write report.json, details.json, report.html and the plots into ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"report": out / "report.json", "details": out / "details.json",
             "html": out / "report.html"}
    paths["report"].write_text(json.dumps(dx.report_dict(), indent=2) + "\n")
    paths["details"].write_text(json.dumps(_clean(dx.details_dict()), indent=2) + "\n")
    plots = _plots(dx, out)
    paths["html"].write_text(_html(dx, plots))
    paths.update({f"plot_{k}": v for k, v in plots.items()})
    return paths


def _clean(obj):
    """JSON-safe: numpy scalars to floats, non-finite floats to None."""
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


def _replays(dx: Diagnosis):
    """Per run: (recording, nominal Residual, fitted Residual or None)."""
    pb = dx.problem
    out = []
    for i, rec in enumerate(dx.recordings):
        nom = residual(rec, pb.replayer.predict(i, [], fast=False))
        fx = dx.final_effects or (dx.selected.effects if dx.selected else [])
        fit = residual(rec, pb.replayer.predict(i, fx, fast=False)) if fx else None
        out.append((rec, nom, fit))
    return out


def _plots(dx: Diagnosis, out: Path) -> dict[str, Path]:
    import matplotlib  # noqa: PLC0415 - heavy, only when writing a report
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    reps = _replays(dx)
    n = len(reps)
    paths = {}
    # 1. tracks in the container plane
    fig, axes = plt.subplots(n, 1, figsize=(9, 2.6 * n), squeeze=False)
    for ax, (rec, nom, fit) in zip(axes[:, 0], reps):
        for key, xy, col in (("head", rec.head, "C0"), ("tail", rec.tail, "C1")):
            ax.plot(xy[:, 0], xy[:, 1], ".", ms=1.5, color=col, label=f"{key} measured")
            ax.plot(getattr(nom.aligned, key)[:, 0], getattr(nom.aligned, key)[:, 1], "--",
                    color="0.3", lw=1, label="nominal" if key == "head" else None)
            if fit is not None:
                ax.plot(getattr(fit.aligned, key)[:, 0], getattr(fit.aligned, key)[:, 1], "-",
                        color="C3", lw=1, label="fitted" if key == "head" else None)
        ax.set_title(f"{rec.name} ({rec.frequency:g} Hz)")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.legend(fontsize=7, loc="upper left", ncol=4)
    fig.tight_layout()
    paths["tracks"] = out / "tracks.png"
    fig.savefig(paths["tracks"], dpi=90)
    plt.close(fig)
    # 2. lateral position vs time, head and tail
    fig, axes = plt.subplots(n, 2, figsize=(11, 2.4 * n), squeeze=False)
    for row, (rec, nom, fit) in zip(axes, reps):
        for ax, key, t in ((row[0], "head", rec.head_t), (row[1], "tail", rec.tail_t)):
            meas = getattr(rec, key)
            ax.plot(t, meas[:, 1], ".", ms=1.5, color="C0", label="measured")
            ax.plot(t, getattr(nom.aligned, key)[:, 1], "--", color="0.3", lw=1, label="nominal")
            if fit is not None:
                ax.plot(t, getattr(fit.aligned, key)[:, 1], "-", color="C3", lw=1,
                        label="fitted")
            ax.set_title(f"{rec.name}: {key} marker y", fontsize=9)
            ax.set_xlabel("t (s)")
            ax.set_ylabel("y (m)")
            ax.legend(fontsize=7)
    fig.tight_layout()
    paths["lateral"] = out / "lateral.png"
    fig.savefig(paths["lateral"], dpi=90)
    plt.close(fig)
    # 3. residual magnitude before / after
    fig, axes = plt.subplots(n, 1, figsize=(9, 2.2 * n), squeeze=False)
    for ax, (rec, nom, fit), s in zip(axes[:, 0], reps, dx.noise):
        ax.plot(rec.head_t, 1000 * np.linalg.norm(nom.head, axis=1), color="0.3", lw=1,
                label="head, nominal")
        ax.plot(rec.tail_t, 1000 * np.linalg.norm(nom.tail, axis=1), color="0.6", lw=1,
                label="tail, nominal")
        if fit is not None:
            ax.plot(rec.head_t, 1000 * np.linalg.norm(fit.head, axis=1), color="C3", lw=1,
                    label="head, fitted")
            ax.plot(rec.tail_t, 1000 * np.linalg.norm(fit.tail, axis=1), color="C1", lw=1,
                    label="tail, fitted")
        ax.axhline(1000 * s * math.sqrt(2), color="C2", ls=":", label="noise (rms distance)")
        ax.set_title(f"{rec.name}: residual |measured - model|", fontsize=9)
        ax.set_xlabel("t (s)")
        ax.set_ylabel("mm")
        ax.legend(fontsize=7, ncol=5)
    fig.tight_layout()
    paths["residuals"] = out / "residuals.png"
    fig.savefig(paths["residuals"], dpi=90)
    plt.close(fig)
    # 4. the observables that differ most (z-scores)
    top = dx.location.ranked[:15]
    if top:
        fig, ax = plt.subplots(figsize=(9, 0.3 * len(top) + 1.2))
        labels = [f"{d.run}: {d.name}" for d in top]
        ax.barh(range(len(top)), [d.z for d in top], color="C0")
        ax.set_yticks(range(len(top)), labels, fontsize=7)
        ax.invert_yaxis()
        ax.set_xlabel("z = (measured - nominal model) / standard error")
        ax.set_title("observables that differ (nominal model)")
        fig.tight_layout()
        paths["observables"] = out / "observables.png"
        fig.savefig(paths["observables"], dpi=90)
        plt.close(fig)
    return paths


def _html(dx: Diagnosis, plots: dict[str, Path]) -> str:
    r = dx.report_dict()
    esc = html.escape
    rows = []
    for c in dx.candidates:
        params = ", ".join(f"{k} = {v:.4g}" for k, v in c.values.items())
        ci = ", ".join(f"{k}: [{v[0]:.4g}, {v[1]:.4g}]" for k, v in c.ci.items()
                       if not k.endswith(".joint"))
        mark = " (selected)" if dx.selected is c else ""
        rows.append(f"<tr><td>{esc(c.name)}{mark}</td><td>{esc(params)}</td><td>{esc(ci)}</td>"
                    f"<td>{c.heldout_error_before * 1000:.2f}</td>"
                    f"<td>{c.heldout_error_after * 1000:.2f}</td><td>{c.bic_delta:.0f}</td>"
                    f"<td>{esc(', '.join(c.undetermined)) or '-'}</td></tr>")
    runs = []
    for b, a in zip(dx.before, dx.after):
        runs.append(f"<tr><td>{esc(b.run)}</td><td>{b.frequency:g}</td><td>{b.sigma * 1000:.2f}"
                    f"</td><td>{b.rms * 1000:.2f}</td><td>{b.excess * 1000:.2f}</td>"
                    f"<td>{a.rms * 1000:.2f}</td><td>{a.excess * 1000:.2f}</td>"
                    f"<td>{b.delay * 1000:.0f}</td><td>{'yes' if b.significant else 'no'}</td></tr>")
    obs = "".join(f"<tr><td>{esc(d.run)}</td><td>{esc(d.name)}</td><td>{d.measured:.4g}</td>"
                  f"<td>{d.model:.4g}</td><td>{esc(d.unit)}</td><td>{d.z:.1f}</td></tr>"
                  for d in dx.location.ranked[:15])
    imgs = "".join(f'<h3>{esc(k)}</h3><img src="{esc(p.name)}" alt="{esc(k)}">'
                   for k, p in plots.items())
    kinds = []
    if r["selected"]:
        kinds.append("known effect: " + ", ".join(s["effect"] for s in r["selected"]))
    if r.get("discovered"):
        kinds.append("discovered: " + ", ".join(d["term"] for d in r["discovered"]))
    verdict = ("no significant mismatch" if not r["significant_mismatch"] else
               "; ".join(kinds) if kinds else "significant mismatch, unexplained")
    sel_rows = "".join(
        f"<tr><td>{esc(s['effect'])}</td><td>{esc(_params_text(s['parameters']))}</td>"
        f"<td>{esc(_ci_text(s['ci']))}</td></tr>" for s in r["selected"])
    disc_rows = "".join(
        f"<tr><td>{esc(d['term'])}</td><td>{esc(_params_text(d['parameters']))}</td>"
        f"<td>{esc(_ci_text(d['ci']))}</td><td>{d['heldout_error_before'] * 1000:.2f}</td>"
        f"<td>{d['heldout_error_after'] * 1000:.2f}</td><td>{esc(d['description'])}</td></tr>"
        for d in r.get("discovered", []))
    found = ""
    if sel_rows:
        found += ("<h2>Known effects (CONTRACT §8 library), calibrated 95 % intervals</h2>"
                  "<table><tr><th>effect</th><th>parameters</th><th>95 % interval</th></tr>"
                  f"{sel_rows}</table>")
    if disc_rows:
        found += ("<h2>Discovered beyond the library (correction terms)</h2>"
                  "<table><tr><th>term</th><th>parameters</th><th>95 % interval</th>"
                  "<th>held-out before (mm)</th><th>held-out after (mm)</th><th>physics</th>"
                  f"</tr>{disc_rows}</table>")
    if r["significant_mismatch"] and not kinds:
        found += ("<h2>Unexplained</h2><p>Neither the library nor the correction terms explain "
                  "the residual; where it lives is shown below (runs, observables, plots).</p>")
    loc = r["located"]
    return f"""<!doctype html><html><head><meta charset="utf-8"><title>sandswim diagnosis</title>
<style>body{{font-family:sans-serif;max-width:1100px;margin:auto}}table{{border-collapse:collapse}}
td,th{{border:1px solid #ccc;padding:2px 6px;font-size:13px}}img{{max-width:100%}}</style></head>
<body><h1>Sim-to-real diagnosis: {esc(verdict)}</h1>
<p>{esc(r["explanation"])}</p>
{found}
<h2>Where</h2><p>observable: <b>{esc(loc["observable"] or "-")}</b>; runs: {esc(", ".join(loc["runs"]) or "-")};
frequencies: {esc(", ".join(f"{f:g}" for f in loc["frequency_hz"]) or "-")} Hz;
joints: {esc(", ".join(str(j) for j in loc["joints"]) or "-")};
time windows: {esc(", ".join(f"{a:g}-{b:g} s" for a, b in loc["time_s"]) or "-")}</p>
<h2>Runs (residuals in mm; excess = systematic part above the tracking noise)</h2>
<table><tr><th>run</th><th>f (Hz)</th><th>noise</th><th>rms nominal</th><th>excess nominal</th>
<th>rms fitted</th><th>excess fitted</th><th>delay (ms)</th><th>mismatch</th></tr>{"".join(runs)}</table>
<h2>Candidates, ranked by held-out (leave-one-run-out) error (mm)</h2>
<table><tr><th>effect</th><th>parameters</th><th>95 % interval</th><th>held-out before</th>
<th>held-out after</th><th>BIC change</th><th>not determined</th></tr>{"".join(rows)}</table>
<h2>Observables that differ most (nominal model)</h2>
<table><tr><th>run</th><th>observable</th><th>measured</th><th>model</th><th>unit</th><th>z</th></tr>{obs}</table>
<h2>Plots</h2>{imgs}
<p>Timings: {esc(json.dumps({k: round(v, 2) if isinstance(v, float) else v for k, v in dx.timings.items()}))}</p>
</body></html>
"""


def _params_text(params: dict) -> str:
    return ", ".join(f"{k} = {int(v)}" if k == "joint" else f"{k} = {v:.4g}"
                     for k, v in params.items())


def _ci_text(ci: dict) -> str:
    return ", ".join(f"{k}: [{v[0]:.4g}, {v[1]:.4g}]" for k, v in ci.items() if k != "joint")
