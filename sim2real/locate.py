"""Locate a mismatch: which runs, frequencies, observables and time windows carry it, and how
significant it is against the measurement noise.

For each run the nominal replay (aligned in space, see :mod:`sim2real.replay`) is compared with
the measurement:

* the trajectory residual: rms (m) and its *excess* over the tracking noise,
  ``sqrt(max(ms - sigma^2, 0))``; a run mismatches when the excess exceeds
  ``max(MISMATCH_RATIO * sigma, MISMATCH_FLOOR)``;
* per cycle (the ramp, then each whole cycle) the same test gives the time windows;
* the observables of :mod:`sim2real.observables` (speed, drift, distance, harmonics, and the
  command delay estimated first) with z-scores; the located observable is the one with the
  largest significant |z| (|z| >= Z_SIGNIFICANT).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from sim_node.effects import Effect

from .problem import Problem
from .observables import (Difference, FLOORS, analysis_window, compare, delay_at_bound,
                          estimate_delay, run_observables)
from .replay import residual

#: A run's trajectory mismatch is significant above this fraction of the noise sigma ...
MISMATCH_RATIO = 0.5
#: ... and above this absolute excess (m): what the model resolves at all.
MISMATCH_FLOOR = 0.0003
#: |z| of an observable difference that counts as significant.
Z_SIGNIFICANT = 4.0


def excess(ms: float, sigma: float) -> float:
    """Systematic part (m) of a mean squared residual ``ms`` (m^2) above white noise ``sigma``."""
    return math.sqrt(max(ms - sigma * sigma, 0.0))


def mismatch_threshold(sigma: float) -> float:
    return max(MISMATCH_RATIO * sigma, MISMATCH_FLOOR)


@dataclass
class RunComparison:
    """Nominal model vs measurement for one run."""

    run: str
    frequency: float
    sigma: float
    rms: float
    excess: float
    significant: bool
    delay: float
    delay_se: float
    differences: list
    windows: list                      # [(t0, t1, excess, significant)]
    residual_head: np.ndarray = field(repr=False, default=None)
    residual_tail: np.ndarray = field(repr=False, default=None)

    def to_dict(self) -> dict:
        return {"run": self.run, "frequency_hz": self.frequency, "noise_m": self.sigma,
                "rms_m": self.rms, "excess_m": self.excess, "significant": self.significant,
                "delay_s": self.delay, "delay_se_s": self.delay_se,
                "observables": [d.to_dict() for d in self.differences],
                "windows": [{"t0": a, "t1": b, "excess_m": e, "significant": s}
                            for a, b, e, s in self.windows]}


def _windows(rec, res, sigma: float) -> list:
    win = analysis_window(rec)
    f = rec.frequency
    edges = [0.0] + [win.t0 + k / f for k in range(win.cycles + 1)]
    if win.cycles == 0:
        edges = [0.0, rec.duration]
    out = []
    for a, b in zip(edges[:-1], edges[1:]):
        if b - a < 1e-6:
            continue
        sh = (rec.head_t >= a) & (rec.head_t < b)
        st = (rec.tail_t >= a) & (rec.tail_t < b)
        n = 2 * (sh.sum() + st.sum())
        if n == 0:
            continue
        ms = (np.sum(res.head[sh] ** 2) + np.sum(res.tail[st] ** 2)) / n
        e = excess(float(ms), sigma)
        out.append((float(a), float(b), e, bool(e > mismatch_threshold(sigma))))
    return out


def compare_runs(problem: Problem, effects: list[Effect] | None = None) -> list[RunComparison]:
    """Compare each run with the replay under ``effects`` (default: the nominal model)."""
    effects = list(effects or [])
    out = []
    for i, rec in enumerate(problem.recordings):
        sigma = float(problem.sigma[i])
        pred = problem.replayer.predict(i, effects, fast=problem.fast)
        res = residual(rec, pred)
        ms = res.mean_sq
        e = excess(ms, sigma)

        def ms_at(d, i=i):
            fx = [x for x in effects if x.name != "command_latency"]
            base = sum(float(x.params["delay"]) for x in effects if x.name == "command_latency")
            p = problem.replayer.predict(i, fx + [Effect("command_latency",
                                                          {"delay": base + d})])
            return residual(rec, p).mean_sq

        d, curv = estimate_delay(ms_at)
        # se of the delay from the curvature of the chi-square (ms * n / sigma^2)
        n = res.count
        se = math.sqrt(2.0 / max(curv * n / sigma ** 2, 1e-30)) if curv > 0 else math.inf
        meas = run_observables(rec, rec.head, rec.tail, sigma)
        model = run_observables(rec, res.aligned.head, res.aligned.tail, sigma)
        diffs = compare(rec, meas, model)
        floor = FLOORS["delay"][0]
        se_d = math.hypot(se, floor)
        # a delay at the bound of its search is not determined: it gets no z-score, so it is
        # never the located observable (it stands for another mismatch, e.g. forward speed)
        z_d = 0.0 if delay_at_bound(d) else d / se_d
        diffs.append(Difference(rec.name, rec.frequency, "delay", d, 0.0, d, se_d, z_d, "s"))
        out.append(RunComparison(rec.name, rec.frequency, sigma, math.sqrt(ms), e,
                                 bool(e > mismatch_threshold(sigma)), d, se, diffs,
                                 _windows(rec, res, sigma), res.head, res.tail))
    return out


@dataclass
class Location:
    """Where the mismatch is (CONTRACT §8 ``located``) plus the ranked significant observables."""

    observable: str
    runs: list
    frequency_hz: list
    joints: list
    time_s: list
    ranked: list

    def contract_dict(self) -> dict:
        return {"observable": self.observable, "runs": list(self.runs),
                "frequency_hz": [float(f) for f in self.frequency_hz],
                "joints": [int(j) for j in self.joints],
                "time_s": [[round(a, 3), round(b, 3)] for a, b in self.time_s]}


def _merge(intervals: list) -> list:
    out: list = []
    for a, b in sorted(intervals):
        if out and a <= out[-1][1] + 1e-6:
            out[-1] = (out[-1][0], max(out[-1][1], b))
        else:
            out.append((a, b))
    return out


def locate(comparisons: list[RunComparison], joints: list | None = None) -> Location:
    """Where the nominal model misses: the most significant observable, the runs (and their
    frequencies) where it is significant, and the cycles whose residual is significant."""
    sig = [d for c in comparisons for d in c.differences if abs(d.z) >= Z_SIGNIFICANT]
    ranked = sorted(sig, key=lambda d: -abs(d.z))
    bad_runs = [c for c in comparisons if c.significant]
    if ranked and bad_runs:
        name = ranked[0].name
        runs = [c for c in comparisons
                if any(d.name == name and abs(d.z) >= Z_SIGNIFICANT for d in c.differences)]
    elif bad_runs:
        name, runs = "head_tail_trajectory", bad_runs
    else:
        return Location("", [], [], [], [], ranked)
    times = _merge([(a, b) for c in runs for a, b, _, s in c.windows if s])
    return Location(name, [c.run for c in runs], sorted({c.frequency for c in runs}),
                    list(joints or []), times, ranked)
