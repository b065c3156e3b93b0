"""Candidate effects: physical models with parameters, bounds and priors that the simulator can
switch on, each with ``fit(problem)`` and ``score(problem, fit)`` (PySINDy-style composable
objects; the physics is :mod:`sim_node.effects`, simulated by :mod:`sim2real.replay`).

* :class:`Problem` holds the recordings, their noise and a cached replayer; ``evaluate(effects)``
  gives per-run chi-square (residual / tracking noise) and mean squared error after alignment.
* :class:`EffectCandidate`: one effect with one free parameter (bounded; searched on a grid in
  a linear or log coordinate, then refined by safeguarded parabolic steps; a weak Gaussian prior
  in that coordinate regularises flat directions).
* :class:`JointOffsetCandidate`: ``joint_offset``, the joint index (discrete, 1..N) and offset.
* :class:`CompositeCandidate`: two effects at once, fitted by alternating 1-D fits from the two
  single-effect fits.

``score`` ranks by leave-one-run-out error (fold k: parameters fitted on the other runs, error on
run k; for 1-D fits by parabolic interpolation of each run's error curve through the evaluated
points, so held-out scoring needs no extra simulations) and by BIC relative to the nominal
model. Confidence intervals are profile intervals (chi-square rise of 3.84, inflated by the
reduced chi-square when the fit is not at the noise level); a parameter whose interval reaches
its bounds or spans most of them is flagged as not determined by the data.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from sim_node.effects import Effect, effect

from .observables import noise_sigma, recording_sigma
from .recording import Recording
from .replay import Replayer, effect_key, residual

#: chi-square rise that bounds a 95 % profile interval for one parameter.
CHI2_95 = 3.84
#: Mean squared error (m^2) above which a replay counts as failed (the body left the bed).
FAILED_MS = 0.05 ** 2


@dataclass
class Eval:
    """Per-run chi-square (sum of squared residual / sigma^2) and mean squared error (m^2)."""

    chi2: np.ndarray
    ms: np.ndarray

    @property
    def ok(self) -> bool:
        return bool(np.all(np.isfinite(self.chi2)) and np.all(self.ms < FAILED_MS))


class Problem:
    """The recordings to explain, with their noise (m) and a cached replayer."""

    def __init__(self, recordings: Sequence[Recording], replayer: Replayer | None = None,
                 sigmas: Sequence[float] | None = None, fast: bool = True):
        self.recordings = list(recordings)
        self.replayer = replayer or Replayer(self.recordings)
        self.sigma = np.array(sigmas if sigmas is not None
                              else [self._noise(i) for i in range(len(self.recordings))])
        self.fast = fast
        self._evals: dict[tuple, Eval] = {}
        self.counts = np.array([2 * (r.head_t.size + r.tail_t.size) for r in self.recordings])

    def _noise(self, i: int) -> float:
        """Tracking noise (m) of run ``i``: the high-frequency content of the measured tracks,
        or of their residual from the nominal replay if smaller (the servos' 20 ms command
        staircase puts real jerk into the tracks; the replay has it too, so the residual's
        third differences are closer to the noise alone)."""
        rec = self.recordings[i]
        raw = recording_sigma(rec)
        try:
            res = residual(rec, self.replayer.predict(i, [], fast=True))
        except (FloatingPointError, ValueError):
            return raw
        if not (np.all(np.isfinite(res.head)) and np.all(np.isfinite(res.tail))):
            return raw
        rs = math.sqrt(0.5 * (noise_sigma(res.head) ** 2 + noise_sigma(res.tail) ** 2))
        return min(raw, rs)

    @property
    def n_runs(self) -> int:
        return len(self.recordings)

    @property
    def n_obs(self) -> int:
        return int(self.counts.sum())

    def evaluate(self, effects: Sequence[Effect]) -> Eval:
        key = effect_key(effects)
        hit = self._evals.get(key)
        if hit is not None:
            return hit
        chi2 = np.empty(self.n_runs)
        ms = np.empty(self.n_runs)
        if self.fast:   # the runs in parallel (when the replayer has workers)
            self.replayer.prefetch((i, effects) for i in range(self.n_runs))
        for i, rec in enumerate(self.recordings):
            try:
                pred = self.replayer.predict(i, effects, fast=self.fast)
                if not (np.all(np.isfinite(pred.head)) and np.all(np.isfinite(pred.tail))):
                    raise FloatingPointError("non-finite replay")
                res = residual(rec, pred)
                ms[i] = res.mean_sq
                chi2[i] = res.sum_sq / self.sigma[i] ** 2
            except (FloatingPointError, ValueError, np.linalg.LinAlgError):
                ms[i], chi2[i] = np.inf, np.inf
        ev = Eval(chi2, ms)
        self._evals[key] = ev
        return ev

    def evaluate_many(self, effect_lists: Sequence[Sequence[Effect]]) -> list[Eval]:
        """:meth:`evaluate` for several effect lists, simulating what is missing in parallel."""
        self.replayer.prefetch((i, fx) for fx in effect_lists
                               if effect_key(fx) not in self._evals
                               for i in range(self.n_runs))
        return [self.evaluate(fx) for fx in effect_lists]

    def nominal(self) -> Eval:
        return self.evaluate([])


# --------------------------------------------------------------------------------------------
# One-dimensional search and parabolic interpolation
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ParamSpec:
    """A free parameter: bounds (lo, hi) in its unit, the value that is no effect at all
    (``neutral``, or None), search coordinate ``log`` or linear, coarse ``grid`` (in the
    parameter's unit), prior mean and sd in the search coordinate."""

    name: str
    unit: str
    lo: float
    hi: float
    grid: tuple
    neutral: float | None = None
    log: bool = False
    prior_mean: float | None = None
    prior_sd: float | None = None

    def to_u(self, v: float) -> float:
        return math.log(v) if self.log else float(v)

    def from_u(self, u: float) -> float:
        return math.exp(u) if self.log else float(u)

    @property
    def u_lo(self) -> float:
        return self.to_u(self.lo)

    @property
    def u_hi(self) -> float:
        return self.to_u(self.hi)

    def penalty(self, u: float) -> float:
        if self.prior_mean is None or not self.prior_sd:
            return 0.0
        return ((u - self.to_u(self.prior_mean)) / self.prior_sd) ** 2


def _parabola(u3: np.ndarray, y3: np.ndarray) -> tuple[float, float, float]:
    """Coefficients (a, b, c) of y = a u^2 + b u + c through three points."""
    a, b, c = np.polyfit(u3, y3, 2)
    return float(a), float(b), float(c)


def _local3(u: np.ndarray, k: int) -> np.ndarray:
    """Indices of three neighbouring points around index k (sorted u)."""
    lo = min(max(k - 1, 0), max(u.size - 3, 0))
    return np.arange(lo, min(lo + 3, u.size))


def parabolic_min(u: np.ndarray, y: np.ndarray) -> tuple[float, float, np.ndarray]:
    """Minimum of y(u) through the evaluated points: (u*, curvature 2a, indices used).
    Falls back to the best point when the local parabola is not convex."""
    fin = np.flatnonzero(np.isfinite(y))
    if fin.size == 0:
        return float(u[0]), 0.0, np.array([0])
    # failed replays (inf) are left out: the parabola goes through finite neighbours only
    order = fin[np.argsort(u[fin])]
    u, y = u[order], y[order]
    k = int(np.argmin(y))
    idx = _local3(u, k)
    if idx.size < 3 or not np.all(np.isfinite(y[idx])):
        return float(u[k]), 0.0, order[[k]]
    a, b, _ = _parabola(u[idx], y[idx])
    if a <= 0:
        return float(u[k]), 0.0, order[idx]
    us = min(max(-b / (2 * a), u[idx[0]]), u[idx[-1]])
    return float(us), 2 * a, order[idx]


def interp_at(u: np.ndarray, y: np.ndarray, idx: np.ndarray, us: float) -> float:
    """Value at ``us`` of the parabola (or line/point) through points ``idx``."""
    if idx.size >= 3:
        a, b, c = _parabola(u[idx], y[idx])
        val = a * us * us + b * us + c
        # conservative: never below the best evaluated point (the refinement puts points
        # close to the minimum, so this overestimates a held-out error only slightly)
        return float(max(val, float(np.min(y[idx]))))
    return float(y[idx[0]])


@dataclass
class Fit:
    """A fitted candidate: ``parts`` (one per effect: effect name, parameters, ci), flags for
    parameters the data do not determine, its all-run chi-square and its scores."""

    name: str
    effects: list
    parts: list
    undetermined: list
    chi2: float
    ms_runs: np.ndarray
    heldout_ms_runs: np.ndarray | None = None
    heldout_error_before: float = math.nan
    heldout_error_after: float = math.nan
    bic_delta: float = math.nan
    n_params: int = 1
    fold_values: list = field(default_factory=list)
    history: object = None

    @property
    def values(self) -> dict:
        """Parameters: ``{param: value}`` for one effect, ``{"effect.param": value}`` for two."""
        if len(self.parts) == 1:
            return dict(self.parts[0]["parameters"])
        return {f"{p['effect']}.{k}": v for p in self.parts for k, v in p["parameters"].items()}

    @property
    def ci(self) -> dict:
        return {f"{p['effect']}.{k}": v for p in self.parts for k, v in p["ci"].items()}

    def candidate_dict(self) -> dict:
        """The CONTRACT §8 ``candidates`` entry."""
        return {"effect": self.name, "parameters": _jsonable(self.values),
                "heldout_error_before": float(self.heldout_error_before),
                "heldout_error_after": float(self.heldout_error_after),
                "bic_delta": float(self.bic_delta)}

    def selected_dicts(self) -> list[dict]:
        """The CONTRACT §8 ``selected`` entries (one per effect of a composition)."""
        return [{"effect": p["effect"], "parameters": _jsonable(p["parameters"]),
                 "ci": _jsonable(p["ci"])} for p in self.parts]


def _jsonable(d: dict) -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, (list, tuple)):
            out[k] = [float(x) for x in v]
        elif isinstance(v, dict):
            out[k] = _jsonable(v)
        elif isinstance(v, (int, np.integer)) and not isinstance(v, bool):
            out[k] = int(v)
        else:
            out[k] = float(round(float(v), 6))
    return out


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
        if isinstance(self, JointOffsetCandidate):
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


def search_1d(problem: Problem, spec: ParamSpec, make: Callable[[float], list],
              n_refine: int = 4, around: float | None = None) -> list[tuple[float, Eval]]:
    """Evaluate ``make(value)`` on a grid then refine the total cost's minimum parabolically.
    Returns the history [(u, Eval)] in the search coordinate."""
    hist: dict[float, Eval] = {}

    def run(u: float) -> None:
        u = min(max(u, spec.u_lo), spec.u_hi)
        if any(abs(u - v) < 1e-9 for v in hist):
            return
        hist[u] = problem.evaluate(make(spec.from_u(u)))

    if around is None:
        grid = [spec.to_u(v) for v in spec.grid]
        if spec.neutral is not None and math.isfinite(spec.neutral):
            grid.append(spec.to_u(spec.neutral))
    else:
        uc = spec.to_u(around)
        span = 0.15 * (spec.u_hi - spec.u_lo)
        grid = [uc - span, uc, uc + span]
    grid = [min(max(u, spec.u_lo), spec.u_hi) for u in grid]
    problem.evaluate_many([make(spec.from_u(u)) for u in grid])
    for u in grid:
        run(u)
    span = spec.u_hi - spec.u_lo
    for _ in range(n_refine):
        us, cost = _hist_arrays(hist, spec)
        fin = np.isfinite(cost)
        u_new, _, idx = parabolic_min(us, cost)
        if fin.sum() >= 2:
            uf, cf = us[fin], cost[fin]
            kb = int(np.argmin(cf))
            srt = np.sort(uf)
            failed = us[~fin]
            # the parabola through the best point and its neighbours has its minimum inside
            # what was evaluated: take that step even when the best point is at the edge
            inside = srt[0] + 1e-3 * span < u_new < srt[-1] - 1e-3 * span
            # the minimum at the edge of what was evaluated: step outwards (the parabola
            # cannot extrapolate past its bracket), golden-ratio expansion up to the bound,
            # but never onto or past a failed replay (halfway towards it instead)
            if not inside and uf[kb] == srt[-1] and uf[kb] < spec.u_hi - 1e-9 * span:
                u_new = min(uf[kb] + 1.618 * (uf[kb] - srt[-2]), spec.u_hi)
                beyond = failed[failed > uf[kb]]
                if beyond.size:
                    u_new = min(u_new, 0.5 * (uf[kb] + float(beyond.min())))
                run(u_new)
                continue
            if not inside and uf[kb] == srt[0] and uf[kb] > spec.u_lo + 1e-9 * span:
                u_new = max(uf[kb] - 1.618 * (srt[1] - uf[kb]), spec.u_lo)
                beyond = failed[failed < uf[kb]]
                if beyond.size:
                    u_new = max(u_new, 0.5 * (uf[kb] + float(beyond.max())))
                run(u_new)
                continue
        if any(abs(u_new - v) < 2e-3 * span for v in hist):
            # step into the wider neighbouring interval (golden section) instead
            k = int(np.argmin(np.abs(us - u_new)))
            srt = np.sort(us)
            j = int(np.searchsorted(srt, us[k]))
            left = srt[j - 1] if j > 0 else None
            right = srt[j + 1] if j + 1 < srt.size else None
            if left is None and right is None:
                break
            if right is None or (left is not None and us[k] - left > right - us[k]):
                u_new = us[k] - 0.382 * (us[k] - left)
            else:
                u_new = us[k] + 0.382 * (right - us[k])
            if min(abs(u_new - v) for v in hist) < 1e-4 * span:
                break
        run(u_new)
    return sorted(hist.items())


def _hist_arrays(hist, spec: ParamSpec, runs: np.ndarray | None = None):
    us = np.array([u for u in (hist if isinstance(hist, dict) else dict(hist))])
    evs = list((hist if isinstance(hist, dict) else dict(hist)).values())
    cost = np.array([(float(np.sum(e.chi2 if runs is None else e.chi2[runs]))
                      if e.ok else np.inf) + spec.penalty(u) for u, e in zip(us, evs)])
    return us, cost


def fit_from_history(name: str, spec: ParamSpec, hist: list[tuple[float, Eval]],
                     problem: Problem, make: Callable[[float], list], prefix: str,
                     extra_values: dict | None = None) -> Fit:
    """A :class:`Fit` from a 1-D search history: best value, profile CI, LOO held-out errors."""
    us = np.array([u for u, _ in hist])
    evs = [e for _, e in hist]
    total = np.array([(float(np.sum(e.chi2)) if e.ok else np.inf) + spec.penalty(u)
                      for u, e in hist])
    u_best, curv, idx = parabolic_min(us, total)
    value = spec.from_u(u_best)
    value = min(max(value, spec.lo), spec.hi)
    ev_best = problem.evaluate(make(value))
    chi2_best = float(np.sum(ev_best.chi2))
    # profile interval, inflated by the reduced chi-square of the fit
    dof = max(problem.n_obs - 1, 1)
    inflate = max(1.0, chi2_best / dof)
    ci, undetermined = profile_ci(spec, us, total, u_best, curv, CHI2_95 * inflate)
    # leave one run out: fit on the others, error on the held-out run
    held = np.empty(problem.n_runs)
    folds = []
    for k in range(problem.n_runs):
        train = np.array([r for r in range(problem.n_runs) if r != k])
        if train.size == 0:
            held[k] = ev_best.ms[k]
            folds.append(value)
            continue
        cost_k = np.array([(float(np.sum(e.chi2[train])) if e.ok else np.inf) + spec.penalty(u)
                           for u, e in hist])
        uk, _, idk = parabolic_min(us, cost_k)
        ms_k = np.array([e.ms[k] if e.ok else np.inf for e in evs])
        if np.all(np.isfinite(ms_k[idk])):
            held[k] = interp_at(us, ms_k, idk, uk)
        else:
            held[k] = float(ms_k[int(np.argmin(np.abs(us - uk)))])
        folds.append(spec.from_u(uk))
    values = dict(extra_values or {})
    values[spec.name] = value
    cis = {spec.name: ci}
    for k, v in (extra_values or {}).items():
        cis[k] = [v, v]
    part = {"effect": name, "parameters": values, "ci": cis}
    return Fit(name, make(value), [part], [f"{prefix}.{spec.name}"] if undetermined else [],
               chi2_best, ev_best.ms, held, fold_values=folds,
               n_params=1 + len(extra_values or {}),
               history=[(spec.from_u(u), float(t)) for u, t in zip(us, total)])


def profile_ci(spec: ParamSpec, us: np.ndarray, total: np.ndarray, u_best: float, curv: float,
               rise: float) -> tuple[list, bool]:
    """Profile confidence interval [lo, hi] (parameter unit) where the total chi-square stays
    within ``rise`` of its minimum: from the evaluated points where they bracket the rise,
    else from the local curvature; ``undetermined`` when it reaches a bound or spans > 60 % of
    the search range (the data do not fix the parameter)."""
    fin = np.isfinite(total)
    tmin = float(np.min(total[fin])) if fin.any() else 0.0
    if curv > 0:
        half = math.sqrt(2 * rise / curv)
        lo_u, hi_u = u_best - half, u_best + half
    else:
        lo_u, hi_u = spec.u_lo, spec.u_hi
    # evaluated points beyond the rise bound the interval from outside
    order = np.argsort(us)
    su, st = us[order], total[order]
    below = np.where(st <= tmin + rise)[0]
    if below.size:
        if below[0] == 0:
            lo_u = min(lo_u, su[0]) if su[0] <= spec.u_lo + 1e-9 else min(lo_u, su[0])
        if below[-1] == su.size - 1:
            hi_u = max(hi_u, su[-1])
    lo_u, hi_u = max(lo_u, spec.u_lo), min(hi_u, spec.u_hi)
    span = spec.u_hi - spec.u_lo
    at_bound = (lo_u <= spec.u_lo + 1e-6 * span and spec.neutral is not None and
                abs(spec.to_u(spec.lo) - u_best) > 1e-9) or \
               (hi_u >= spec.u_hi - 1e-6 * span)
    undetermined = bool(curv <= 0 or (hi_u - lo_u) > 0.6 * span or
                        (at_bound and (hi_u - lo_u) > 0.2 * span))
    return [spec.from_u(lo_u), spec.from_u(hi_u)], undetermined


class JointOffsetCandidate(Candidate):
    """``joint_offset``: which joint (1..N, discrete) holds its neutral off, and by how much."""

    name = "joint_offset"
    joint_specific = True

    def __init__(self, n_joints: int, spec: ParamSpec, explanation: str = "",
                 n_refine: int = 4, refine_joints: int = 2):
        self.n_joints = n_joints
        self.spec = spec
        self.params = (ParamSpec("joint", "", 1, n_joints, tuple(range(1, n_joints + 1))), spec)
        self.explanation = explanation
        self.n_refine = n_refine
        self.refine_joints = refine_joints

    def _make(self, j: int, base: Sequence[Effect] = ()):
        base = list(base)
        return lambda v: base + ([] if v == 0.0 else
                                 [effect("joint_offset", joint=j, offset=float(v))])

    def fit(self, problem: Problem, n_refine: int | None = None,
            base: Sequence[Effect] = ()) -> Fit:
        """Fit every joint's offset (grid), refine the best ``refine_joints``; ``base``: effects
        held fixed underneath (for compositions)."""
        n_refine = self.n_refine if n_refine is None else n_refine
        mk = {j: self._make(j, base) for j in range(1, self.n_joints + 1)}
        problem.evaluate_many([mk[j](v) for j in mk for v in self.spec.grid])
        hists = {j: search_1d(problem, self.spec, mk[j], n_refine=0) for j in mk}
        best = sorted(hists, key=lambda j: min(_hist_arrays(dict(hists[j]), self.spec)[1]))
        for j in best[:self.refine_joints]:
            if n_refine:
                hists[j] = search_1d_continue(problem, self.spec, mk[j], hists[j], n_refine)
        fits = {j: fit_from_history(self.name, self.spec, hists[j], problem, mk[j],
                                    self.name, {"joint": j}) for j in best[:self.refine_joints]}
        jb = min(fits, key=lambda j: fits[j].chi2)
        fit = fits[jb]
        fit.parts[0]["parameters"] = {"joint": jb, "offset": fit.values["offset"]}
        fit.parts[0]["ci"] = {"joint": [jb, jb], "offset": fit.parts[0]["ci"]["offset"]}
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
            folds.append({"joint": best_j, "offset": best_v})
        fit.heldout_ms_runs = held
        fit.fold_values = folds
        # the joint is determined when the folds agree on it
        if len({f["joint"] for f in folds}) > 1:
            fit.undetermined = list(fit.undetermined) + ["joint_offset.joint"]
        fit.history = {j: [(self.spec.from_u(u), float(np.sum(e.chi2))) for u, e in h]
                       for j, h in hists.items()}
        return fit


def search_1d_continue(problem, spec, make, hist, n_refine):
    """More parabolic refinement steps on an existing 1-D history."""
    d = dict(hist)
    spec2 = ParamSpec(spec.name, spec.unit, spec.lo, spec.hi, tuple(spec.from_u(u) for u in d),
                      spec.neutral, spec.log, spec.prior_mean, spec.prior_sd)
    return search_1d(problem, spec2, make, n_refine=n_refine)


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
    if isinstance(cand, JointOffsetCandidate):
        j = int(prev.values["joint"])
        make = (lambda v: base + cand._make(j)(v))
        hist = search_1d(problem, cand.spec, make, n_refine=3, around=prev.values["offset"])
        f = fit_from_history(cand.name, cand.spec, hist, problem, make, cand.name, {"joint": j})
        f.parts[0]["parameters"] = {"joint": j, "offset": f.values["offset"]}
        f.parts[0]["ci"] = {"joint": [j, j], "offset": f.parts[0]["ci"]["offset"]}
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
    if isinstance(cand, JointOffsetCandidate):
        j = int(fit.values["joint"])
        return [effect("joint_offset", joint=j, offset=float(v if not isinstance(v, dict)
                                                              else v["offset"]))]
    assert isinstance(cand, EffectCandidate)
    return [effect(cand.name, **{cand.spec.name: float(v)}, **cand.fixed)]


# --------------------------------------------------------------------------------------------
# The library
# --------------------------------------------------------------------------------------------
EXPLANATIONS = {
    "servo_speed_limit": "the servos cannot reach the datasheet speed under load (speed "
                         "saturation: the wave flattens and loses amplitude, more at high "
                         "frequency)",
    "command_latency": "the commands act late (transport and servo processing delay: a phase "
                       "lag proportional to frequency, equal on every joint)",
    "backlash": "the gear trains have backlash (a dead band at every reversal: smaller, "
                "flat-topped joint swings)",
    "joint_offset": "one servo's neutral is off (a constant bend: the robot turns)",
    "tether_drag": "a constant pull on the tail towards -x (the wire bundle drags)",
    "friction_scale": "the body-particle friction differs from the preset's C_F (changes the "
                      "slip and so the wave efficiency)",
    "camera_scale": "the camera calibration is off by a scale factor (every tracked distance "
                    "and speed scaled: a measurement error, not physics)",
    "torque_limit": "the servos stall where the medium needs more torque than they give "
                    "(bites at the mid-body joints where the load is largest)",
}


def default_library(recordings: Sequence[Recording], exclude: Sequence[str] = ()) -> list:
    """The candidate library (CONTRACT §8 effects + torque_limit), bounds from the robot."""
    cfg = recordings[0].config
    v_max = float(cfg.servo.max_speed)
    n = cfg.wave.motors
    lib = [
        EffectCandidate("servo_speed_limit",
                        ParamSpec("max_speed", "rad/s", 0.5, v_max, (1.2, 2.2, 3.6, 5.2, 6.5),
                                  neutral=v_max, log=True, prior_mean=v_max, prior_sd=3.0),
                        EXPLANATIONS["servo_speed_limit"]),
        EffectCandidate("command_latency",
                        ParamSpec("delay", "s", 0.0, 0.4, tuple(np.round(np.arange(0.01, 0.41, 0.01), 3)),
                                  neutral=0.0, prior_mean=0.0, prior_sd=1.0),
                        EXPLANATIONS["command_latency"], n_refine=8),
        EffectCandidate("backlash",
                        ParamSpec("width", "rad", 0.0, 0.5, (0.02, 0.05, 0.13, 0.27, 0.45),
                                  neutral=0.0, prior_mean=0.0, prior_sd=2.0),
                        EXPLANATIONS["backlash"]),
        JointOffsetCandidate(n, ParamSpec("offset", "rad", -0.5, 0.5, (-0.12, 0.12),
                                          neutral=0.0, prior_mean=0.0, prior_sd=2.0),
                             EXPLANATIONS["joint_offset"]),
        EffectCandidate("tether_drag",
                        ParamSpec("force", "N", 0.0, 10.0, (0.4, 1.2, 2.6, 5.0),
                                  neutral=0.0, prior_mean=0.0, prior_sd=20.0),
                        EXPLANATIONS["tether_drag"]),
        EffectCandidate("friction_scale",
                        ParamSpec("scale", "", 0.25, 4.0, (0.4, 0.7, 1.4, 2.5),
                                  neutral=1.0, log=True, prior_mean=1.0, prior_sd=2.0),
                        EXPLANATIONS["friction_scale"]),
        EffectCandidate("camera_scale",
                        ParamSpec("scale", "", 0.8, 1.25,
                                  tuple(np.round(np.linspace(0.8, 1.25, 46), 4)),
                                  neutral=1.0, prior_mean=1.0, prior_sd=1.0),
                        EXPLANATIONS["camera_scale"], n_refine=8),
        # Screening grid only, not refined and not composed (docs/diagnosis.md, Limits): with
        # the sim_node of commit d708004 the torque limit did not hold (0.6 N m simulated under
        # a 0.3 N m limit) and limits well below the robot's torque demand (about 0.6 N m peak
        # for the default robot) stalled the body at 10-50x the cost of a nominal replay. The
        # rework in sim_node (458080d..934146a) holds the limit and is much cheaper, but its
        # refinement still took two thirds of a diagnosis' simulation time (it walks down to
        # 0.12-0.15 N m) while sim_node was still changing: set refine=True once it settles.
        EffectCandidate("torque_limit",
                        ParamSpec("max_torque", "N m", 0.05, 3.0, (0.25, 0.4, 0.6),
                                  neutral=None, log=True, prior_mean=3.0, prior_sd=3.0),
                        EXPLANATIONS["torque_limit"], refine=False),
    ]
    for c in lib:
        c.spec = _within_simulator_bounds(c.name, c.spec)
        c.params = tuple(c.params[:-1]) + (c.spec,)
    return [c for c in lib if c.name not in set(exclude)]


def _within_simulator_bounds(name: str, spec: ParamSpec) -> ParamSpec:
    """``spec`` with its bounds and grid clipped to the simulator's accepted range."""
    from sim_node.effects import EFFECTS  # noqa: PLC0415

    p = EFFECTS[name].params[spec.name]
    lo, hi = max(spec.lo, p.lo), min(spec.hi, p.hi)
    if spec.log:
        lo = max(lo, 1e-3)
    grid = tuple(v for v in spec.grid if lo <= v <= hi)
    return ParamSpec(spec.name, spec.unit, lo, hi, grid, spec.neutral, spec.log,
                     spec.prior_mean, spec.prior_sd)
