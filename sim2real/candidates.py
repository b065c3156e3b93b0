"""Candidate effects: physical models with parameters, bounds and priors that the simulator can
switch on, each with ``fit(problem)`` and ``score(problem, fit)`` (PySINDy-style composable
objects; the physics is :mod:`sim_node.effects`, simulated by :mod:`sim2real.replay`; the
library built from the effect registry is :mod:`sim2real.library`).

* :class:`EffectCandidate`: one effect with one free parameter (bounded; searched on a grid in
  a linear or log coordinate, then refined by safeguarded parabolic steps; a weak Gaussian prior
  in that coordinate regularises flat directions; :mod:`sim2real.search`).
* :class:`JointCandidate`: a joint-specific effect (``joint_offset``): the joint index
  (discrete, 1..N) and its parameter.
* :class:`CompositeCandidate`: two effects at once, fitted by alternating 1-D fits from the two
  single-effect fits.

``score`` ranks by leave-one-run-out error and by BIC relative to the nominal model.
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from sim_node.effects import Effect, effect

from .coords import ParamSpec
from .problem import Problem
from .search import Fit, fit_from_history, hist_arrays, interp_at, parabolic_min, search_1d, \
    search_1d_continue


class Candidate:
    """Base class: a named physical effect model with parameters, bounds and priors."""

    name: str = ""
    params: tuple = ()
    explanation: str = ""
    joint_specific: bool = False
    refine: bool = True

    def fit(self, problem: Problem) -> Fit:  # pragma: no cover - interface
        raise NotImplementedError

    def screening_effects(self) -> list[list[Effect]]:
        """The effect lists of the quick grid fit (to simulate them all at once, in parallel)."""
        specs = [(self.spec, getattr(self, "make", None))]
        if isinstance(self, JointCandidate):
            specs = [(self.spec, self._make(j)) for j in range(1, self.n_joints + 1)]
        out = []
        for spec, make in specs:
            out += [make(v) for v in spec.grid]
        return out

    def score(self, problem: Problem, fit: Fit) -> Fit:
        """Held-out (leave one run out) error and BIC of ``fit`` against the nominal model."""
        nom = problem.nominal()
        fit.heldout_error_before = float(math.sqrt(np.mean(nom.ms)))
        held = fit.heldout_ms_runs if fit.heldout_ms_runs is not None else fit.ms_runs
        fit.heldout_error_after = float(math.sqrt(np.mean(held)))
        fit.bic_delta = float(fit.chi2 - float(np.sum(nom.chi2))
                              + fit.n_params * math.log(problem.n_obs))
        return fit


class EffectCandidate(Candidate):
    """One sim_node effect with one free parameter ``spec`` (others fixed by ``fixed``)."""

    def __init__(self, name: str, spec: ParamSpec, explanation: str = "",
                 fixed: dict | None = None, n_refine: int = 4, refine: bool = True):
        self.name = name
        self.spec = spec
        self.params = (spec,)
        self.fixed = dict(fixed or {})
        self.explanation = explanation
        self.n_refine = n_refine
        #: False: fitted on its grid only (never refined, never composed); see torque_limit
        self.refine = refine

    def make(self, value: float) -> list[Effect]:
        if self.spec.neutral is not None and value == self.spec.neutral:
            return []
        return [effect(self.name, **{self.spec.name: float(value)}, **self.fixed)]

    def fit(self, problem: Problem, base: Sequence[Effect] = (),
            around: float | None = None, n_refine: int | None = None) -> Fit:
        """Fit on all runs (``base``: effects held fixed underneath; ``around``: start value,
        then a local grid is searched instead of the coarse one; ``n_refine``: parabolic
        refinement steps, 0 for a quick grid-only screening fit)."""
        n_refine = self.n_refine if n_refine is None else n_refine
        hist = search_1d(problem, self.spec, lambda v: list(base) + self.make(v),
                         n_refine=n_refine if self.refine else 0,
                         around=around if self.refine else None)
        return fit_from_history(self.name, self.spec, hist, problem,
                                lambda v: list(base) + self.make(v), prefix=self.name)


class JointCandidate(Candidate):
    """A joint-specific effect (e.g. ``joint_offset``): which joint (1..N, discrete) it acts on
    and its parameter ``spec``."""

    joint_specific = True

    def __init__(self, n_joints: int, spec: ParamSpec, explanation: str = "",
                 n_refine: int = 4, refine_joints: int = 2, name: str = "joint_offset"):
        self.name = name
        self.n_joints = n_joints
        self.spec = spec
        self.params = (ParamSpec("joint", "", 1, n_joints, tuple(range(1, n_joints + 1))), spec)
        self.explanation = explanation
        self.n_refine = n_refine
        self.refine_joints = refine_joints

    def _make(self, j: int, base: Sequence[Effect] = ()):
        base = list(base)
        return lambda v: base + ([] if v == self.spec.neutral else
                                 [effect(self.name, joint=j, **{self.spec.name: float(v)})])

    def fit(self, problem: Problem, n_refine: int | None = None,
            base: Sequence[Effect] = ()) -> Fit:
        """Fit every joint's offset (grid), refine the best ``refine_joints``; ``base``: effects
        held fixed underneath (for compositions)."""
        n_refine = self.n_refine if n_refine is None else n_refine
        mk = {j: self._make(j, base) for j in range(1, self.n_joints + 1)}
        problem.evaluate_many([mk[j](v) for j in mk for v in self.spec.grid])
        hists = {j: search_1d(problem, self.spec, mk[j], n_refine=0) for j in mk}
        best = sorted(hists, key=lambda j: min(hist_arrays(dict(hists[j]), self.spec)[1]))
        for j in best[:self.refine_joints]:
            if n_refine:
                hists[j] = search_1d_continue(problem, self.spec, mk[j], hists[j], n_refine)
        fits = {j: fit_from_history(self.name, self.spec, hists[j], problem, mk[j],
                                    self.name, {"joint": j}) for j in best[:self.refine_joints]}
        jb = min(fits, key=lambda j: fits[j].chi2)
        fit = fits[jb]
        p = self.spec.name
        fit.parts[0]["parameters"] = {"joint": jb, p: fit.values[p]}
        fit.parts[0]["ci"] = {"joint": [jb, jb], p: fit.parts[0]["ci"][p]}
        fit.n_params = 2
        # leave one run out over the joint too: each fold picks its own joint
        held = np.empty(problem.n_runs)
        folds = []
        for k in range(problem.n_runs):
            train = np.array([r for r in range(problem.n_runs) if r != k]) \
                if problem.n_runs > 1 else np.array([0])
            best_j, best_c, best_h, best_v = None, np.inf, np.inf, 0.0
            for j, hist in hists.items():
                us = np.array([u for u, _ in hist])
                cost = np.array([(float(np.sum(e.chi2[train])) if e.ok else np.inf)
                                 + self.spec.penalty(u) for u, e in hist])
                uk, _, idk = parabolic_min(us, cost)
                c = interp_at(us, cost, idk, uk) if idk.size >= 3 else float(np.min(cost))
                if c < best_c:
                    ms_k = np.array([e.ms[k] if e.ok else np.inf for _, e in hist])
                    h = interp_at(us, ms_k, idk, uk) if np.all(np.isfinite(ms_k[idk])) \
                        else float(np.min(ms_k))
                    best_j, best_c, best_h, best_v = j, c, h, self.spec.from_u(uk)
            held[k] = best_h
            folds.append({"joint": best_j, p: best_v})
        fit.heldout_ms_runs = held
        fit.fold_values = folds
        # the joint is determined when the folds agree on it
        if len({f["joint"] for f in folds}) > 1:
            fit.undetermined = list(fit.undetermined) + [f"{self.name}.joint"]
        fit.history = {j: [(self.spec.from_u(u), float(np.sum(e.chi2))) for u, e in h]
                       for j, h in hists.items()}
        return fit


class CompositeCandidate(Candidate):
    """Two effects at once, from their single fits: alternating 1-D refits (each effect's
    parameter with the other held), ``rounds`` times."""

    def __init__(self, first: Candidate, second: Candidate, rounds: int = 2):
        self.first, self.second = first, second
        self.name = f"{first.name}+{second.name}"
        self.params = tuple(first.params) + tuple(second.params)
        self.explanation = first.explanation + " " + second.explanation
        self.rounds = rounds

    def fit(self, problem: Problem, fit_a: Fit | None = None, fit_b: Fit | None = None) -> Fit:
        fit_a = fit_a or self.first.fit(problem)
        fit_b = fit_b or self.second.fit(problem)
        fx_a = [e for e in fit_a.effects if e.name == self.first.name]
        fx_b = [e for e in fit_b.effects if e.name == self.second.name]
        fa = fb = None
        for _ in range(self.rounds):
            fb = _refit(self.second, problem, fx_a, fit_b)
            fx_b = list(fb.effects)
            fa = _refit(self.first, problem, fx_b, fit_a)
            fx_a = list(fa.effects)
        effects = fx_a + fx_b
        ev = problem.evaluate(effects)
        # held-out: each run's error with both parameters from the folds of the last refits
        held = np.empty(problem.n_runs)
        for k in range(problem.n_runs):
            fa_k = _fold_effects(self.first, fa, k)
            fb_k = _fold_effects(self.second, fb, k)
            held[k] = problem.evaluate(fa_k + fb_k).ms[k]
        return Fit(self.name, effects, fa.parts + fb.parts,
                   list(fa.undetermined) + list(fb.undetermined), float(np.sum(ev.chi2)), ev.ms,
                   held, n_params=fa.n_params + fb.n_params)


def _refit(cand: Candidate, problem: Problem, base: list, prev: Fit) -> Fit:
    if isinstance(cand, JointCandidate):
        j = int(prev.values["joint"])
        p = cand.spec.name
        make = (lambda v: base + cand._make(j)(v))
        hist = search_1d(problem, cand.spec, make, n_refine=3, around=prev.values[p])
        f = fit_from_history(cand.name, cand.spec, hist, problem, make, cand.name, {"joint": j})
        f.parts[0]["parameters"] = {"joint": j, p: f.values[p]}
        f.parts[0]["ci"] = {"joint": [j, j], p: f.parts[0]["ci"][p]}
        f.effects = [e for e in f.effects if e.name == cand.name]
        return f
    assert isinstance(cand, EffectCandidate)
    v0 = prev.values[cand.spec.name]
    f = cand.fit(problem, base=base, around=v0)
    f.effects = [e for e in f.effects if e.name == cand.name] or \
        [effect(cand.name, **{cand.spec.name: f.values[cand.spec.name]}, **cand.fixed)]
    return f


def _fold_effects(cand: Candidate, fit: Fit, k: int) -> list:
    v = fit.fold_values[k] if k < len(fit.fold_values) else None
    if v is None:
        return list(fit.effects)
    if isinstance(cand, JointCandidate):
        j = int(fit.values["joint"])
        p = cand.spec.name
        return [effect(cand.name, joint=j, **{p: float(v if not isinstance(v, dict) else v[p])})]
    assert isinstance(cand, EffectCandidate)
    return [effect(cand.name, **{cand.spec.name: float(v)}, **cand.fixed)]
