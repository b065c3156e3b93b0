"""One-dimensional search of a candidate's parameter and the fit it gives.

:func:`search_1d` evaluates a coarse grid in the parameter's search coordinate, then refines the
minimum of the total cost (chi-square plus the prior's penalty) by safeguarded parabolic steps;
:func:`fit_from_history` turns the evaluated points into a :class:`Fit`: best value, profile
confidence interval (:func:`profile_ci`; a chi-square rise of 3.84, inflated by the reduced
chi-square when the fit is not at the noise level; a parameter whose interval reaches its bounds
or spans most of them is flagged as not determined by the data) and leave-one-run-out held-out
errors (fold k: the parameter fitted on the other runs, by parabolic interpolation of each run's
error curve through the evaluated points, so held-out scoring needs no extra simulations).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from .coords import ParamSpec
from .problem import Eval, Problem

#: chi-square rise that bounds a 95 % profile interval for one parameter.
CHI2_95 = 3.84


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
        us, cost = hist_arrays(hist, spec)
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


def hist_arrays(hist, spec: ParamSpec, runs: np.ndarray | None = None):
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



def search_1d_continue(problem, spec, make, hist, n_refine):
    """More parabolic refinement steps on an existing 1-D history."""
    d = dict(hist)
    spec2 = ParamSpec(spec.name, spec.unit, spec.lo, spec.hi, tuple(spec.from_u(u) for u in d),
                      spec.neutral, spec.log, spec.prior_mean, spec.prior_sd)
    return search_1d(problem, spec2, make, n_refine=n_refine)
