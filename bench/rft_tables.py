#!/usr/bin/env python3
"""Reference-model results table (RFT, plastic-6mm-reference) -> docs/sim_results.md.

    .venv/bin/python bench/rft_tables.py            # prints the tables and rewrites the doc
    .venv/bin/python bench/rft_tables.py --no-write # print only

What it shows, against the seed paper:
  1. forward speed proportional to frequency 0.25-1 Hz (eta constant within 3 %),
  2. eta of the 7-segment robot at A/lambda = 0.2,
  3. eta against the number of segments of a 0.48 m body (5, 7, 15, 48, ...) rising and levelling
     off (seed Fig. 8), and the smooth-body limit (seed: 0.56),
  4. joint torque amplitudes per motor, largest in the middle (seed Fig. 9), peak vs 0.7 N m.
"""
from __future__ import annotations

import argparse
import datetime
import math
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sandswim_core.wave import amplitude_for_ratio, amplitude_ratio  # noqa: E402
from sandswim_core.config import default_config  # noqa: E402
from sandswim_core.errors import UserError  # noqa: E402
from sim_node.model import medium_from_preset  # noqa: E402
from sim_node.robot import seed_body_config  # noqa: E402
from sim_node.runs import run_wave  # noqa: E402
from sim_node.simulate import DEFAULT_DT, warm_up  # noqa: E402
from sim_node.theory import smooth_body_eta  # noqa: E402

CYCLES = 3


def md_table(header, rows) -> str:
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(out)


def chain_cfg(base, segments: int, periods: float = 1.0, ratio: float = 0.2):
    """A 0.48 m body of ``segments`` equal segments at A/lambda = ratio (or the largest
    reachable with beta0 <= pi/2). Returns (cfg, beta0, kinematic A/lambda, reachable?)."""
    n = segments - 1
    try:
        b0 = amplitude_for_ratio(ratio, n, periods)
        ok = True
    except UserError:
        b0 = math.pi / 2
        ok = False
    cfg = base.with_changes(robot={"segments": segments},
                            wave={"motors": n, "periods": periods, "amplitude": b0})
    return cfg, b0, amplitude_ratio(b0, n, periods), ok


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--no-write", action="store_true", help="print only, do not rewrite the doc")
    ap.add_argument("--out", default=str(ROOT / "docs" / "sim_results.md"))
    args = ap.parse_args()
    t_start = time.perf_counter()
    base = default_config()
    warm_up(base)
    sections = []

    # 1. speed vs frequency ----------------------------------------------------------------
    rows, etas, fv = [], [], []
    for f in (0.25, 0.5, 0.75, 1.0):
        _, m = run_wave(base, f, cycles=CYCLES)
        etas.append(m.eta)
        fv.append((f, m.speed, m.wavelength))
        rows.append([f"{f:g}", f"{m.speed:.4f}", f"{m.speed / f / base.robot.length:.3f}",
                     f"{m.wavelength:.4f}", f"{m.amplitude_ratio:.3f}", f"{m.eta:.4f}"])
    f_arr = np.array([x[0] for x in fv])
    v_arr = np.array([x[1] for x in fv])
    slope = float(f_arr @ v_arr / (f_arr @ f_arr))
    lam = float(np.mean([x[2] for x in fv]))
    spread = (max(etas) - min(etas)) / np.mean(etas)
    sections.append(
        "## 1. Speed is proportional to frequency\n\n"
        f"7-segment robot (embedded default: beta0 = {base.wave.amplitude} rad, xi = 1, reference "
        f"servo), ramp of {base.wave.ramp_cycles:g} cycle then {CYCLES} measured cycles.\n\n"
        + md_table(["f (Hz)", "speed (m/s)", "body lengths/cycle", "lambda (m, simulated shape)",
                    "A/lambda (simulated)", "eta"], rows)
        + f"\n\nFit through the origin: v = {slope:.4f} m x f, eta = slope / lambda = "
          f"**{slope / lam:.3f}**. Spread of eta over 0.25-1 Hz: **{100 * spread:.1f} %** "
          f"(target < 3 %). The small drop at 1 Hz is the servo model: the joints lag the "
          f"commands (time constant {base.servo.time_constant} s) and touch the "
          f"{base.servo.max_speed} rad/s speed limit, so the shape loses a little amplitude. "
          "Seed: linear up to 1 Hz, eta = 0.36 +- 0.02 (DEM simulation), 0.34 +- 0.02 (robot).\n")

    # 2. the 7-segment robot at A/lambda = 0.2 -----------------------------------------------
    cfg7, b07, r07, _ = chain_cfg(base, 7)
    rows = []
    for f in (0.25, 1.0):
        _, m = run_wave(cfg7, f, cycles=CYCLES)
        rows.append([f"{f:g}", f"{b07:.4f}", f"{r07:.3f}", f"{m.amplitude_ratio:.3f}",
                     f"{m.eta:.4f}"])
    _, m_seed = run_wave(seed_body_config(cfg7), 1.0, cycles=CYCLES)
    rows.append(["1 (seed's 49-segment body, every 7th joint driven)", f"{b07:.4f}", f"{r07:.3f}",
                 f"{m_seed.amplitude_ratio:.3f}", f"{m_seed.eta:.4f}"])
    eta7 = rows[1][-1]
    sections.append(
        "## 2. eta of the 7-segment robot at A/lambda = 0.2\n\n"
        "beta0 from the chain kinematics (CONTRACT §2 measure, commanded shape); the simulated "
        "shape is measured the same way on the simulated joint and end points.\n\n"
        + md_table(["f (Hz)", "beta0 (rad)", "A/lambda (commanded)", "A/lambda (simulated)",
                    "eta"], rows)
        + f"\n\n**eta = {eta7}** at 1 Hz (seed: 0.36 +- 0.02 DEM, 0.34 +- 0.02 physical robot).\n")

    # 3. eta vs number of segments -----------------------------------------------------------
    med = medium_from_preset(base.medium.preset)
    rows = []
    seg_eta = {}
    for n in (5, 6, 7, 10, 15, 24, 48, 96):
        cfg, b0, r, ok = chain_cfg(base, n)
        _, m = run_wave(cfg, 1.0, cycles=CYCLES)
        seg_eta[n] = m.eta
        rows.append([str(n), f"{b0:.4f}", f"{r:.3f}" + ("" if ok else " (max at beta0 = pi/2)"),
                     f"{m.amplitude_ratio:.3f}", f"{m.eta:.4f}", f"{max(m.torque_amplitude):.3f}"])
    long_rows = []
    for n, xi in ((48, 2), (96, 3), (96, 4)):
        cfg, b0, r, ok = chain_cfg(base, n, periods=xi)
        _, m = run_wave(cfg, 1.0, cycles=2)
        long_rows.append([f"{n} segments, xi = {xi}", f"{m.amplitude_ratio:.3f}", f"{m.eta:.4f}",
                          f"{smooth_body_eta(m.amplitude_ratio, med):.4f}"])
    smooth_s = smooth_body_eta(0.2, med, "serpenoid")
    smooth_w = smooth_body_eta(0.2, med, "sine")
    long_rows.append(["smooth infinite body, serpenoid (the chain's limit)", "0.200", f"{smooth_s:.4f}",
                      f"{smooth_s:.4f}"])
    long_rows.append(["smooth infinite body, sine wave", "0.200", f"{smooth_w:.4f}", f"{smooth_w:.4f}"])
    sections.append(
        "## 3. eta against the number of segments (0.48 m body, f = 1 Hz, A/lambda = 0.2)\n\n"
        + md_table(["segments", "beta0 (rad)", "A/lambda (commanded)", "A/lambda (simulated)",
                    "eta", "peak torque amplitude (N m)"], rows)
        + "\n\neta rises with the number of segments and levels off from about 15 segments "
          f"(15: {seg_eta[15]:.3f}, 48: {seg_eta[48]:.3f}, 96: {seg_eta[96]:.3f}), the shape of "
          "the seed's Fig. 8 (which plateaus near 0.5 from N ~ 15, with DEM); the RFT plateau of "
          "a one-period body is lower, since such a short body yaws (recoils) every half cycle. "
          "A 5-segment chain cannot reach A/lambda = 0.2 by the CONTRACT §2 measure with "
          "|beta0| <= pi/2; it is run at pi/2.\n\n"
          "Smooth-body limit. A single-period body yaws and slips at its ends; bodies carrying "
          "more waves approach the infinite smooth swimmer (computed independently in "
          "`sim_node/theory.py`: steady sliding along a fixed serpenoid or sine, zero net thrust "
          "per wavelength), evaluated at the same simulated A/lambda:\n\n"
        + md_table(["body", "A/lambda", "eta", "smooth infinite body at this A/lambda"], long_rows)
        + f"\n\nSmooth-body limit **{smooth_s:.3f}** (serpenoid) / {smooth_w:.3f} (sine) against the "
          "seed's RFT value 0.56 and CONTRACT §6's ~0.55.\n")

    # 4. torques ----------------------------------------------------------------------------
    _, m1 = run_wave(base, 1.0, cycles=CYCLES)
    _, m25 = run_wave(base, 0.25, cycles=CYCLES)
    rows = [[f"{i + 1}", f"{a:.3f}", f"{b:.3f}"] for i, (a, b) in
            enumerate(zip(m1.torque_amplitude, m25.torque_amplitude))]
    peak = int(np.argmax(m1.torque_amplitude))
    sections.append(
        "## 4. Joint torque amplitudes (7-segment robot, 4 cm deep)\n\n"
        "Half the peak-to-peak torque over the measured cycles; the torque motor j exerts on the "
        "distal part of the body (RFT is rate independent, so torques barely depend on f).\n\n"
        + md_table(["motor (1 = head end)", "1 Hz (N m)", "0.25 Hz (N m)"], rows)
        + f"\n\nLargest at motor {peak + 1} ({m1.torque_amplitude[peak]:.3f} N m), smallest at the "
          f"ends ({m1.torque_amplitude[0]:.3f} and {m1.torque_amplitude[-1]:.3f} N m): the "
          "seed's Fig. 9 pattern. **Peak torque amplitude "
          f"{m1.torque_amplitude[peak]:.3f} N m** against the seed's 0.7 N m (DEM). The reference "
          "RFT preset is calibrated to the seed's 3.2 N broadside drag of one segment; the seed's "
          "0.7 N m comes from its DEM simulation, and this reference model gives about half of "
          "it (the comparison with the DEM medium belongs to the DEM physics). Largest "
          f"instantaneous torque {m1.torque_peak:.3f} N m after the ramp; servo stall torque "
          "2.94 N m.\n")

    host = f"{platform.node()} ({os.cpu_count()} CPUs, load {os.getloadavg()[0]:.1f})"
    doc = ("# Reference-model results (RFT)\n\n"
           "Produced by `.venv/bin/python bench/rft_tables.py` "
           f"({datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC, "
           f"{time.perf_counter() - t_start:.0f} s on {host}). Medium preset "
           f"`{base.medium.preset}` (CONTRACT §6), quasi-static body, reference servo model, "
           f"integration step {DEFAULT_DT * 1e3:g} ms, 4 Gauss points per segment (converged: see "
           "`tests/sim_node/test_physics.py::test_quadrature_and_time_step_converged`).\n\n"
           + "\n".join(sections))
    print(doc)
    if not args.no_write:
        Path(args.out).write_text(doc)
        print(f"\nwrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
