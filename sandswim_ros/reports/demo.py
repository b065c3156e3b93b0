"""``sandswim demo``'s report: plots of the frequency sweep, the bag checks, and the one
self-contained ``report.html`` (the hardware-in-the-loop and diagnosis parts: :mod:`.mission`).
"""
from __future__ import annotations

import html
import sys
from pathlib import Path

from .page import img_tag, table, write_json

#: The seed paper's figures the report compares with.
SEED = {"eta_dem": 0.36, "eta_robot": 0.34, "eta_rft_smooth": 0.56, "peak_torque": 0.7}


# --------------------------------------------------------------------------------------------
# Plots
# --------------------------------------------------------------------------------------------
def _save(fig, out: Path, name: str) -> str:
    """Lay out, write ``out/name`` (PNG, 110 dpi) and close ``fig``; returns ``name``."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(out / name, dpi=110)
    plt.close(fig)
    return name


def make_plots(out: Path, summary: dict, cfg) -> dict[str, str]:
    """The sweep's plots (PNG) in ``out``: {name: file name}."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from sandswim_core.constants import CONTAINER_LENGTH_M, CONTAINER_WIDTH_M

    runs = summary["runs"]
    files = {}
    top = max(runs, key=lambda r: r["frequency"])

    # 1. trajectories of the mast markers
    fig, ax = plt.subplots(figsize=(9, 3.6))
    ax.add_patch(plt.Rectangle((0, 0), CONTAINER_LENGTH_M, CONTAINER_WIDTH_M, fill=False,
                               color="0.5", lw=1))
    colors = plt.cm.viridis(np.linspace(0, 0.85, len(runs)))
    for r, c in zip(runs, colors):
        res = r["_result"]
        ax.plot(res.head_xy[:, 0], res.head_xy[:, 1], color=c, lw=1.2,
                label=f"head {r['frequency']:g} Hz")
        ax.plot(res.tail_xy[:, 0], res.tail_xy[:, 1], color=c, lw=0.8, ls="--")
    res = top["_result"]
    for k in np.linspace(0, res.t.size - 1, 5).astype(int):
        seg = res.segment_pose[k]
        half = 0.5 * cfg.robot.segment_length
        for x, y, h in seg:
            ax.plot([x - half * np.cos(h), x + half * np.cos(h)],
                    [y - half * np.sin(h), y + half * np.sin(h)], color="k", lw=2.5, alpha=0.35)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title("Mast markers (solid: head S1, dashed: tail S7) in the container frame; "
                 f"body outlines at {top['frequency']:g} Hz", fontsize=9)
    ax.legend(fontsize=7, loc="upper left", ncol=2)
    files["trajectories"] = _save(fig, out, "trajectories.png")

    # 2. speed vs frequency with the eta fit
    f = np.array([r["frequency"] for r in runs])
    v = np.array([r["speed"] for r in runs])
    fit = summary["fit"]
    fig, ax = plt.subplots(figsize=(5.5, 4))
    ax.plot(f, v, "o", color="C0", label="simulated (RFT)")
    ff = np.linspace(0, f.max() * 1.05, 50)
    ax.plot(ff, fit["slope_m"] * ff, "-", color="C0",
            label=f"fit: v = {fit['slope_m']:.3f} m x f  (eta = {fit['eta']:.3f})")
    lam = fit["mean_wavelength"]
    ax.plot(ff, SEED["eta_dem"] * lam * ff, ":", color="C1",
            label=f"seed DEM simulation, eta = {SEED['eta_dem']}")
    ax.plot(ff, SEED["eta_robot"] * lam * ff, "--", color="C2",
            label=f"seed physical robot, eta = {SEED['eta_robot']}")
    ax.set_xlabel("frequency f (Hz)")
    ax.set_ylabel("forward speed v (m/s)")
    ax.set_xlim(0, None)
    ax.set_ylim(0, None)
    ax.legend(fontsize=8)
    ax.set_title("Speed vs frequency (cf. seed Fig. 7)", fontsize=10)
    files["speed"] = _save(fig, out, "speed_vs_frequency.png")

    # 3. torque amplitude per motor
    fig, ax = plt.subplots(figsize=(5.5, 4))
    n = len(top["torque_amplitude"])
    width = 0.8 / len(runs)
    for i, (r, c) in enumerate(zip(runs, colors)):
        ax.bar(np.arange(1, n + 1) + (i - (len(runs) - 1) / 2) * width, r["torque_amplitude"],
               width, color=c, label=f"{r['frequency']:g} Hz")
    ax.axhline(SEED["peak_torque"], color="C3", ls="--", label="seed: 0.7 N m peak (DEM)")
    ax.set_xlabel("motor (1 = head end)")
    ax.set_ylabel("torque amplitude (N m)")
    ax.set_xticks(range(1, n + 1))
    ax.legend(fontsize=8)
    ax.set_title("Joint torque amplitude per motor (cf. seed Fig. 9B)", fontsize=10)
    files["torque"] = _save(fig, out, "torque_amplitude.png")

    # 4. torques and joint angles over time at the top frequency
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    res = top["_result"]
    for j in sorted({0, n // 2, n - 1}):
        a1.plot(res.t, res.torque[:, j], lw=1, label=f"motor {j + 1}")
    a1.set_ylabel("torque (N m)")
    a1.legend(fontsize=8, loc="upper right")
    a1.set_title(f"Motor torque and joint angle at {top['frequency']:g} Hz (cf. seed Fig. 9A)",
                 fontsize=10)
    j = n // 2
    a2.plot(res.t, res.joint_cmd[:, j], lw=1, label=f"joint {j + 1} command")
    a2.plot(res.t, res.joint_angle[:, j], lw=1, label=f"joint {j + 1} simulated (servo model)")
    a2.set_xlabel("time (s)")
    a2.set_ylabel("angle (rad)")
    a2.legend(fontsize=8, loc="upper right")
    files["time"] = _save(fig, out, "torque_and_angle.png")
    return files


# --------------------------------------------------------------------------------------------
# Bag checks
# --------------------------------------------------------------------------------------------
def check_bag(path: Path) -> dict:
    """Read a bag back with our reader and with ``rosbags``: topics and counts from each."""
    from rosbags.highlevel import AnyReader

    from sandswim_ros.bag import BagReader

    ours = {t: c for t, (_, c) in BagReader(path).topics().items()}
    theirs: dict[str, int] = {}
    with AnyReader([path]) as reader:
        for conn, _, raw in reader.messages():
            reader.deserialize(raw, conn.msgtype)   # every message decodes
            theirs[conn.topic] = theirs.get(conn.topic, 0) + 1
    return {"sandswim": ours, "rosbags": theirs, "agree": ours == theirs}


# --------------------------------------------------------------------------------------------
# Report
# --------------------------------------------------------------------------------------------
def write_report(out: Path, summary: dict, cfg, plots: dict, checks: dict, wall_s: float,
                 extra: str = "") -> Path:
    """``out/report.html``: the sweep's tables, plots and bag checks, then ``extra`` (the
    mission's sections)."""
    runs = summary["runs"]
    fit = summary["fit"]
    top = max(runs, key=lambda r: r["frequency"])
    peak_motor = max(range(len(top["torque_amplitude"])), key=lambda i: top["torque_amplitude"][i])
    per_run = table(
        [[f"{r['frequency']:g}", f"{r['speed']:.4f}", f"{r['speed'] / r['frequency'] / cfg.robot.length:.3f}",
          f"{r['wavelength']:.3f}", f"{r['amplitude_ratio']:.3f}", f"{r['eta']:.3f}",
          f"{r['torque_peak']:.3f}", f"{r['sim_time_s']:.1f}", f"{r['wall_time_s']:.2f}",
          r.get("bag", "")] for r in runs],
        ["f (Hz)", "speed (m/s)", "body lengths / cycle", "lambda (m)", "A/lambda", "eta",
         "peak torque (N m)", "simulated (s)", "wall (s)", "bag"])
    torque = table(
        [[f"motor {i + 1}"] + [f"{r['torque_amplitude'][i]:.3f}" for r in runs]
         for i in range(len(top["torque_amplitude"]))],
        ["torque amplitude (N m)"] + [f"{r['frequency']:g} Hz" for r in runs])
    etas = [r["eta"] for r in runs]
    spread = (max(etas) - min(etas)) / (sum(etas) / len(etas))
    compare = table([
        ["eta (slope of speed vs frequency / lambda)", f"{fit['eta']:.3f}",
         f"{SEED['eta_dem']} (DEM simulation), {SEED['eta_robot']} (physical robot)"],
        ["eta spread over the frequencies", f"{100 * spread:.1f} %", "linear up to 1 Hz"],
        ["peak torque amplitude", f"{top['torque_amplitude'][peak_motor]:.3f} N m at motor "
         f"{peak_motor + 1} ({top['frequency']:g} Hz)", f"{SEED['peak_torque']} N m at motors 3, 4"],
        ["torque amplitude at the end motors", f"{top['torque_amplitude'][0]:.3f}, "
         f"{top['torque_amplitude'][-1]:.3f} N m", "smallest at the ends"],
    ], ["measure", "this simulation", "seed paper"])
    bag_rows = [[name, sum(c["rosbags"].values()), "yes" if c["agree"] else "NO",
                 ", ".join(sorted(c["rosbags"]))] for name, c in checks.items()]
    bags = table(bag_rows, ["bag", "messages (rosbags)", "sandswim reader agrees", "topics"])
    imgs = "".join(img_tag(out / f, k) for k, f in plots.items())
    effects = ", ".join(f"{e['effect']}{e['parameters']}" for e in summary["effects"]) or "none"
    page = f"""<!doctype html>
<html><head><meta charset="utf-8"><title>sandswim demo report</title>
<style>body{{font-family:sans-serif;max-width:1000px;margin:2em auto;color:#222}}
table{{border-collapse:collapse;margin:1em 0}}td,th{{border:1px solid #bbb;padding:3px 8px;
font-size:13px;text-align:right}}th{{background:#eee}}figure{{display:inline-block;margin:.5em}}
img{{max-width:100%}}code{{background:#f4f4f4}}pre{{background:#f4f4f4;font-size:12px;
overflow-x:auto}}</style></head><body>
<h1>sandswim demo: the simulated seed robot</h1>
<h2>1. Frequency sweep (RFT)</h2>
<p>{cfg.robot.segments}-segment robot ({cfg.robot.length} m, {cfg.wave.motors} servos,
A/&lambda; from beta0 = {cfg.wave.amplitude:.3f} rad, {cfg.wave.periods:g} period on the body),
{cfg.robot.depth} m deep in the <code>{html.escape(cfg.medium.preset)}</code> medium,
physics <code>{summary['physics']}</code> (resistive force theory, quasi-static body, reference
servo model: time constant {cfg.servo.time_constant} s, max speed {cfg.servo.max_speed} rad/s,
commands held per 20 ms frame). Effects: {html.escape(effects)}.
Each run ramps in over {cfg.wave.ramp_cycles:g} cycle(s), then {summary['cycles']} whole cycles
are measured. Total wall time {wall_s:.1f} s.</p>
<h2>Against the seed paper</h2>{compare}
<h2>Per frequency</h2>{per_run}
<h2>Joint torque amplitudes</h2>{torque}
<h2>Plots</h2>{imgs}
<h2>Bags</h2><p>One rosbag2 MCAP file per frequency, on sim time; read back by sandswim's reader
and by the independent <code>rosbags</code> library (every message decoded).
Inspect with <code>sandswim bag info FILE</code>.</p>{bags}
<p>Numbers: <code>summary.json</code>. Reproduce: <code>sandswim demo --out DIR</code> or
<code>sandswim sim-run --frequency {','.join(f"{r['frequency']:g}" for r in runs)} --cycles
{summary['cycles']} --out DIR</code>.</p>
{extra}
</body></html>
"""
    path = out / "report.html"
    path.write_text(page)
    return path


def build(out: Path, summary: dict, cfg, t0: float, hil_duration: float = 6.0,
          diagnosis_frequency=(0.5, 1.0, 1.5), diagnosis_cycles: int = 3) -> tuple[Path, dict]:
    """Everything ``sandswim demo`` adds to the frequency sweep ``summary`` (bags in ``out``):
    the bag checks, the plots, the hardware-in-the-loop run (``hil_duration`` s; 0 skips it),
    the diagnosis (``diagnosis_cycles`` per run; 0 skips it) and ``report.html`` (its wall time
    counted from ``t0``, a ``time.perf_counter()``). Returns the report's path and the checks."""
    import time

    from sandswim_core.errors import UserError

    from . import mission as M

    checks = {r["bag"]: check_bag(out / r["bag"]) for r in summary["runs"]}
    bad = [name for name, c in checks.items() if not c["agree"]]
    if bad:
        raise UserError(f"bag check failed for {', '.join(bad)}: readers disagree")
    pngs = make_plots(out, summary, cfg)
    extra = ""
    if hil_duration > 0:
        print(f"sandswim demo: hardware-in-the-loop run of the whole graph ({hil_duration:g} s)",
              file=sys.stderr, flush=True)
        hil = M.hil_run(out / "hil", cfg, hil_duration)
        write_json(out / "hil" / "summary.json", hil)
        extra += M.hil_section(hil, out / "hil")
    if diagnosis_cycles > 0:
        print("sandswim demo: sim-to-real diagnosis of runs with a concealed effect",
              file=sys.stderr, flush=True)
        dx = M.diagnosis_part(out / "diagnosis", diagnosis_frequency, diagnosis_cycles)
        write_json(out / "diagnosis" / "demo.json", dx)
        extra += M.diagnosis_section(dx, out / "diagnosis")
    report = write_report(out, summary, cfg, pngs, checks, time.perf_counter() - t0, extra)
    return report, checks
