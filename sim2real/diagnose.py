"""The sim-to-real diagnosis: compare, locate, fit candidate effects, select, explain.

    from sim2real import diagnose
    dx = diagnose(recordings)            # list of sim2real.Recording
    dx.report_dict()                     # CONTRACT §8 report.json content

Steps (each reported): (1) replay every run's commands with the nominal model and compare
(:mod:`sim2real.locate`; the command delay is estimated first); (2) fit each candidate of the
library on all runs and score it by leave-one-run-out error and BIC (a quick grid fit for all,
refinement for the cheap measurement-side effects and the most promising physical ones);
(3) select the best candidate only when it beats the nominal model on held-out runs by a clear
margin *and* explains most of the systematic mismatch; when the best single effect helps but
leaves a significant residual, try two-effect compositions; (4) replay the selection through
the simulator (every effect simulated, no shortcut) and compare again.

Selection rule (documented in docs/diagnosis.md):
``heldout_after <= SELECT_RATIO * heldout_before`` (raw rms), the held-out *excess* over the noise cut to
``<= EXPLAINED_RATIO`` of the nominal model's, and ``bic_delta <= BIC_MIN``.
"""
from __future__ import annotations

import logging
import math
import os
import time
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from sim_node.effects import REGISTRY

from .candidates import Candidate, CompositeCandidate, EffectCandidate
from .library import default_library
from .observables import delay_at_bound
from .locate import (Location, compare_runs, excess, locate,
                     mismatch_threshold)
from .recording import Recording, RecordingError
from .problem import Problem
from .replay import Replayer
from .search import Fit
from .selection import finalize_selection, run_discovery

log = logging.getLogger(__name__)

SELECT_RATIO = 0.8
EXPLAINED_RATIO = 0.3
BIC_MIN = -10.0
#: Physical (simulated) candidates refined after the quick screening fit.
REFINE_TOP = 3
#: Runner-up within this factor of the best held-out error: reported as a close alternative.
AMBIGUOUS_RATIO = 1.15


@dataclass
class Diagnosis:
    """Everything the report needs."""

    recordings: list
    significant_mismatch: bool
    location: Location
    selected: Fit | None
    candidates: list
    before: list
    after: list
    explanation: str
    noise: list
    problem: Problem = field(repr=False, default=None)
    timings: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)
    #: CONTRACT §8 ``discovered`` entries (sim2real.discovery) and every effect of the final
    #: model (selected library effects + discovered terms)
    discovered: list = field(default_factory=list)
    final_effects: list = field(default_factory=list)

    def report_dict(self) -> dict:
        """``report.json`` exactly as CONTRACT §8."""
        return {"significant_mismatch": bool(self.significant_mismatch),
                "located": self.location.contract_dict(),
                "selected": self.selected.selected_dicts() if self.selected else [],
                "candidates": [c.candidate_dict() for c in self.candidates],
                "explanation": self.explanation,
                "discovered": list(self.discovered)}

    def details_dict(self) -> dict:
        """Everything else (``details.json``): per-run comparisons, intervals, flags, timings."""
        return {
            "runs": [{"name": r.name, "source": r.source, "frequency_hz": r.frequency,
                      "duration_s": r.duration} for r in self.recordings],
            "noise_m": [float(s) for s in self.noise],
            "before": [c.to_dict() for c in self.before],
            "after": [c.to_dict() for c in self.after],
            "located_observables": [d.to_dict() for d in self.location.ranked[:20]],
            "calibration": getattr(self.selected, "calibration", {}) if self.selected else {},
            "candidates": [{**c.candidate_dict(), "ci": _ci(c), "undetermined": c.undetermined,
                            "heldout_excess_after": self._excess(c.heldout_error_after),
                            "heldout_excess_before": self._excess(c.heldout_error_before)}
                           for c in self.candidates],
            "selection_rule": {"select_ratio": SELECT_RATIO, "explained_ratio": EXPLAINED_RATIO,
                               "bic_min": BIC_MIN},
            "timings_s": self.timings, "notes": self.notes}

    def _excess(self, err: float) -> float:
        return excess(err * err, float(np.sqrt(np.mean(np.square(self.noise)))))


def _ci(fit: Fit) -> dict:
    return {k: [float(v[0]), float(v[1])] for k, v in fit.ci.items()}


def _passes(fit: Fit, noise: float) -> tuple[bool, bool]:
    """(beats nominal by a clear margin, explains most of the systematic mismatch)."""
    margin = (fit.heldout_error_after <= SELECT_RATIO * fit.heldout_error_before
              and fit.bic_delta <= BIC_MIN)
    ex_b = excess(fit.heldout_error_before ** 2, noise)
    ex_a = excess(fit.heldout_error_after ** 2, noise)
    return margin, margin and ex_a <= EXPLAINED_RATIO * ex_b


def diagnose(recordings: Sequence[Recording], library: Sequence[Candidate] | None = None,
             exclude: Sequence[str] = (), physics: str = "rft", progress=None,
             compositions: bool = True, workers: int | None = None,
             discovery: bool = True) -> Diagnosis:
    """Diagnose ``recordings`` (runs of the same robot) against the nominal model.

    ``library``: candidate objects (default :func:`sim2real.library.default_library`,
    without the names in ``exclude``); ``physics``: the simulator's "rft" or "dem";
    ``progress``: optional callable(str) told of each step (the CLI's progress bar);
    ``workers``: simulator processes (default: the CPU cores available, at most 4);
    ``discovery``: fit generic correction terms (:mod:`sim2real.discovery`) when the library
    leaves a significant residual."""
    recs = list(recordings)
    if not recs:
        raise RecordingError("no recordings to diagnose")
    n = {r.n_joints for r in recs}
    if len(n) > 1:
        raise RecordingError(f"recordings have different joint counts {sorted(n)}: diagnose runs "
                             f"of one robot together")
    names = [r.name for r in recs]
    if len(set(names)) != len(names):
        for k, r in enumerate(recs):
            r.name = f"{r.name}#{k + 1}"
    tell = progress or (lambda s: None)
    if workers is None:
        workers = default_workers()
    t0 = time.perf_counter()
    problem = Problem(recs, Replayer(recs, physics=physics))
    noise = float(np.sqrt(np.mean(problem.sigma ** 2)))
    tell("nominal replay")
    before = compare_runs(problem)
    significant = any(c.significant for c in before)
    t_cmp = time.perf_counter()
    lib = list(library) if library is not None else default_library(recs, exclude)
    fits: dict[str, Fit] = {}
    cands = {c.name: c for c in lib}
    # quick screening fit of everything, then refinement of the cheap and the promising
    tell(f"screening ({workers} worker{'s' if workers > 1 else ''})")
    problem.replayer.set_workers(workers)
    try:
        problem.evaluate_many([fx for c in lib if not _shortcut(c)
                               for fx in c.screening_effects()])
        for c in lib:
            tell(f"fit {c.name} (screening)")
            fits[c.name] = c.score(problem, c.fit(problem, n_refine=0))
        physical = [c for c in lib if not _shortcut(c) and c.refine]
        top = sorted(physical, key=lambda c: fits[c.name].chi2)[:REFINE_TOP if significant else 1]
        for c in [c for c in lib if _shortcut(c)] + top:
            tell(f"fit {c.name}")
            fits[c.name] = c.score(problem, c.fit(problem))
        ranked = sorted(fits.values(), key=lambda f: f.heldout_error_after)
        selected, notes = None, []
        if significant:
            passing = [f for f in ranked if _passes(f, noise)[1]]
            helping = [f for f in ranked if _passes(f, noise)[0]]
            if passing:
                selected = min(passing[:2], key=lambda f: (f.heldout_error_after, f.bic_delta)) \
                    if len(passing) > 1 and passing[1].heldout_error_after <= \
                    AMBIGUOUS_RATIO * passing[0].heldout_error_after else passing[0]
                alt = [f for f in passing if f is not selected
                       and f.heldout_error_after <= AMBIGUOUS_RATIO * selected.heldout_error_after]
                if alt:
                    notes.append(f"{alt[0].name} fits almost as well "
                                 f"(held-out {alt[0].heldout_error_after * 1000:.2f} mm vs "
                                 f"{selected.heldout_error_after * 1000:.2f} mm)")
            base = selected or (helping[0] if helping else None)
            if compositions and base is not None and "+" not in base.name and \
                    _residual_significant(base, problem):
                # the best single effect helps but leaves a significant residual: screen every
                # other effect on top of it (and on top of a single effect that fits about as
                # well), then fit the two best pairs jointly
                bases = [base] + [f for f in helping if f is not base and "+" not in f.name and
                                  f.heldout_error_after <= AMBIGUOUS_RATIO *
                                  base.heldout_error_after][:1]
                comp = None
                for b in bases:
                    c2 = _best_composition(problem, lib, cands, b, noise, tell)
                    if c2 is not None and (comp is None or
                                           c2.heldout_error_after < comp.heldout_error_after):
                        comp = c2
                if comp is not None:
                    fits[comp.name] = comp
                    if _passes(comp, noise)[1] and \
                            comp.heldout_error_after <= 0.7 * base.heldout_error_after and \
                            comp.chi2 - base.chi2 + (comp.n_params - base.n_params) * \
                            math.log(problem.n_obs) <= BIC_MIN:
                        selected = comp
                ranked = sorted(fits.values(), key=lambda f: f.heldout_error_after)
        # --- calibrated intervals, parsimony, discovery (sim2real.selection, .discovery) ---
        t_sel = time.perf_counter()
        tell("intervals")
        selected = finalize_selection(problem, selected, fits, cands, before, notes,
                                      lambda f: _passes(f, noise)[1], workers)
        calib_s = time.perf_counter() - t_sel
        discovered, final_fx = [], list(selected.effects) if selected else []
        if significant and discovery:
            tell("discovery")
            selected, discovered, final_fx = run_discovery(problem, selected, cands, before,
                                                           notes, workers, tell)
        discovery_s = time.perf_counter() - t_sel - calib_s
        # --- end of calibrated intervals, parsimony, discovery ---
    finally:
        problem.replayer.close()
    t_fit = time.perf_counter()
    # final replay of the selection, every effect through the simulator
    tell("replay")
    exact = Problem(recs, problem.replayer, sigmas=problem.sigma, fast=False)
    after = compare_runs(exact, final_fx) if final_fx else before
    joints = []
    if selected:
        for p in selected.parts:
            if p["effect"] == "joint_offset":
                joints.append(int(p["parameters"]["joint"]))
    joints += [int(d["parameters"]["joint"]) for d in discovered if "joint" in d["parameters"]]
    location = locate(before, joints)
    dx = Diagnosis(recs, significant, location, selected, ranked, before, after, "",
                   list(problem.sigma), problem, notes=notes, discovered=discovered,
                   final_effects=final_fx)
    dx.explanation = explain(dx, cands)
    dx.timings = {"compare_s": t_cmp - t0, "fit_s": t_fit - t_cmp,
                  "total_s": time.perf_counter() - t0, "simulations": problem.replayer.n_sims,
                  "cached_runs": problem.replayer.n_shared, "workers": workers,
                  "simulation_s": problem.replayer.sim_wall_s, "intervals_s": calib_s,
                  "discovery_s": discovery_s}
    log.info("diagnosis: %s in %.1f s (%d simulations)", dx.report_dict()["selected"],
             dx.timings["total_s"], problem.replayer.n_sims)
    return dx


def _shortcut(c: Candidate) -> bool:
    """A candidate whose effect is applied to cached replays (cheap: always refined)."""
    model = REGISTRY.get(c.name)
    return bool(model is not None and model.shortcut)


def _residual_significant(fit: Fit, problem: Problem) -> bool:
    """Does ``fit`` still leave a significant systematic residual in some run?"""
    return any(excess(float(ms), float(s)) > mismatch_threshold(float(s))
               for ms, s in zip(fit.ms_runs, problem.sigma))


def _best_composition(problem: Problem, lib, cands: dict, base: Fit, noise: float,
                      tell) -> Fit | None:
    """Screen each other candidate with ``base``'s effects held underneath, fit the two most
    promising pairs jointly (alternating refits) and return the best pair by held-out error."""
    base_fx = [e for e in base.effects if e.name == base.name]
    partners = []
    for c in lib:
        if c.name == base.name or not c.refine:
            continue
        tell(f"screen {c.name} on top of {base.name}")
        if isinstance(c, EffectCandidate):
            f = c.fit(problem, base=base_fx, n_refine=0)
        else:
            f = c.fit(problem, n_refine=0, base=base_fx)
        partners.append((f.chi2, c.name, f))
    best = None
    for _, name, f in sorted(partners, key=lambda x: x[0])[:2]:
        tell(f"fit {base.name}+{name}")
        comp = CompositeCandidate(cands[base.name], cands[name])
        fc = comp.score(problem, comp.fit(problem, base, f))
        if best is None or fc.heldout_error_after < best.heldout_error_after:
            best = fc
    return best


def default_workers() -> int:
    """Simulator processes: ``SANDSWIM_DIAGNOSE_WORKERS`` or the cores available (max 4)."""
    env = os.environ.get("SANDSWIM_DIAGNOSE_WORKERS")
    if env:
        try:
            return max(1, int(env))
        except ValueError:
            raise RecordingError(f"SANDSWIM_DIAGNOSE_WORKERS = {env!r}: must be an integer") \
                from None
    n = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return max(1, min(4, n or 1))


def _fmt_params(fit: Fit) -> str:
    out = []
    for p in fit.parts:
        for k, v in p["parameters"].items():
            lo, hi = p["ci"].get(k, [v, v])
            if k == "joint":
                out.append(f"joint {int(v)}")
            else:
                out.append(f"{k} = {v:.4g} (95 % interval {lo:.4g} to {hi:.4g})")
    return ", ".join(out)


def explain(dx: Diagnosis, cands: dict) -> str:
    """The plain-language account: what differs, where, and which physics was left out."""
    loc = dx.location
    worst = max(dx.before, key=lambda c: c.excess)
    noise_mm = float(np.sqrt(np.mean(np.square(dx.noise)))) * 1000
    if not dx.significant_mismatch:
        return (f"No significant mismatch: the nominal model reproduces all "
                f"{len(dx.recordings)} runs to within the tracking noise "
                f"(largest systematic residual {worst.excess * 1000:.2f} mm against "
                f"{noise_mm:.2f} mm noise). No effect is needed.")
    what = (f"The nominal model misses the measurements: systematic head/tail residual up to "
            f"{worst.excess * 1000:.1f} mm (noise {noise_mm:.2f} mm) in run(s) "
            f"{', '.join(c.run for c in dx.before if c.significant)}.")
    if loc.ranked:
        top = loc.ranked[0]
        what += (f" The clearest difference is {top.name.replace('_', ' ')} "
                 f"(measured {top.measured:.4g} vs model {top.model:.4g} {top.unit}, "
                 f"{abs(top.z):.0f} standard errors) at {', '.join(f'{f:g}' for f in loc.frequency_hz)} Hz.")
    delays = [c.delay for c in dx.before]
    if max(abs(d) for d in delays) > 0.01:
        what += (f" Estimated command delay per run: "
                 f"{', '.join(f'{d * 1000:.0f} ms' for d in delays)}.")
        if any(delay_at_bound(d) for d in delays):
            what += (" A delay at the bound of its search (-100 or 300 ms) is not determined "
                     "by the data: the time shift is absorbing another mismatch.")
    if dx.discovered:
        return what + " " + explain_discovered(dx, cands)
    if dx.selected is None:
        best = dx.candidates[0] if dx.candidates else None
        extra = ""
        if best is not None:
            extra = (f" The best candidate, {best.name}, only brings the held-out error from "
                     f"{best.heldout_error_before * 1000:.2f} to "
                     f"{best.heldout_error_after * 1000:.2f} mm.")
        return (what + " Unexplained: no effect in the library (" +
                ", ".join(cands) + ") explains it on held-out runs." + extra +
                " The missing physics is something the library does not model (for example a "
                "disturbance, a medium different from the preset, or a tracking artefact).")
    fit = dx.selected
    physics = "; ".join(cands[p["effect"]].explanation if p["effect"] in cands
                        else p["effect"] for p in fit.parts)
    txt = (what + f" Selected: {fit.name} ({_fmt_params(fit)}): it cuts the held-out "
           f"(leave-one-run-out) error from {fit.heldout_error_before * 1000:.2f} to "
           f"{fit.heldout_error_after * 1000:.2f} mm (BIC change {fit.bic_delta:.0f}). "
           f"Physics left out of the nominal model: {physics}.")
    if fit.undetermined:
        txt += f" Not determined by these data: {', '.join(fit.undetermined)}."
    worst_after = max(dx.after, key=lambda c: c.excess)
    if worst_after.significant:
        txt += (f" A significant residual remains (up to {worst_after.excess * 1000:.1f} mm in run "
                f"{worst_after.run}) that neither the library nor the correction terms "
                f"explain: part of the physics is still unexplained.")
    for n in dx.notes:
        txt += f" Note: {n}."
    return txt


def explain_discovered(dx: Diagnosis, cands: dict) -> str:
    """The account when correction terms beyond the library were discovered."""
    txt = ""
    if dx.selected is not None:
        physics = "; ".join(cands[p["effect"]].explanation if p["effect"] in cands
                            else p["effect"] for p in dx.selected.parts)
        txt += (f"Known effect selected: {dx.selected.name} ({_fmt_params(dx.selected)}); "
                f"physics left out of the nominal model: {physics}. It leaves a significant "
                f"residual, and beyond the library ")
    else:
        txt += ("No effect in the library (" + ", ".join(cands) + ") explains it on held-out "
                "runs; beyond the library ")
    d0, d1 = dx.discovered[0], dx.discovered[-1]
    txt += ("the diagnosis discovered " + ("a correction term" if len(dx.discovered) == 1 else
                                           f"{len(dx.discovered)} correction terms") + ": "
            + "; ".join(d["description"] for d in dx.discovered)
            + f". With them the held-out (leave-one-run-out) error goes from "
            f"{d0['heldout_error_before'] * 1000:.2f} to {d1['heldout_error_after'] * 1000:.2f} mm"
            f" (nominal model: {dx.candidates[0].heldout_error_before * 1000:.2f} mm)."
            if dx.candidates else ".")
    worst = max(dx.after, key=lambda c: c.excess)
    if worst.significant:
        txt += (f" A residual remains (up to {worst.excess * 1000:.1f} mm in run {worst.run}): "
                f"part of the physics is still unexplained.")
    for n in dx.notes:
        txt += f" Note: {n}."
    return txt
