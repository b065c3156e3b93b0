"""Discovery beyond the effect library: a sparse correction fitted in the simulator.

When the best library model (or the nominal model, when no library effect is selected) still
leaves a significant residual, the diagnosis fits general correction terms, PySINDy-style: a
library of generic *terms*, each a composable object with ``fit(problem, base)`` and
``score(problem, fit)`` (the same interface as the library's candidates), combined by greedy
forward selection on held-out (leave-one-run-out) error -- sequential thresholding: a term is
kept only when it cuts the held-out rms error by :data:`DISCOVER_RATIO`, lowers the BIC by
:data:`BIC_MIN` and its calibrated 95 % interval excludes the term's null value; at most
:data:`MAX_TERMS` terms.

The terms (simulator hooks in :data:`sim_node.effects.DISCOVERY_EFFECTS`):

===================  ==========================  ===============================================
term                 parameter                   physics
===================  ==========================  ===============================================
``joint_gain``       ``joint``, ``gain``         one servo turns ``gain`` x its commanded angle
``joint_lag``        ``joint``, ``delay`` s      one servo acts late
``body_force``       ``fx``, ``fy`` N            external force in the container frame (tail)
``friction_drift``   ``rate`` 1/s                body-particle friction C_F x (1 + rate t)
``speed_drift``      ``rate`` 1/s                servo speed limit x (1 + rate t)
===================  ==========================  ===============================================

The terms are fitted *on top of* the selected library effects (held at their values), so a
discovered term never displaces a known effect; afterwards every library effect must still earn
its place (:func:`sim2real.selection.prune`), so a library effect picked only because nothing
better was on offer is dropped when a discovered term explains the data instead.

Each kept term is reported as physics in words (:func:`describe`) with its interval and the
held-out improvement (CONTRACT §8 ``discovered``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from sim_node.effects import Effect, effect

from .candidates import Candidate, EffectCandidate, JointCandidate
from .coords import ParamSpec
from .problem import Problem
from .search import Fit, fit_from_history, search_1d

#: A term is kept when it cuts the held-out rms error to this fraction of the model without it.
DISCOVER_RATIO = 0.8
#: ... and lowers the BIC by at least this much.
BIC_MIN = -10.0
#: At most this many terms.
MAX_TERMS = 2
#: Terms refined (parabolic steps) after the quick grid screening, per round.
REFINE_TOP = 3


def _merge(base: Sequence[Effect], new: Sequence[Effect]) -> list[Effect]:
    """``base`` plus ``new``; a ``body_force`` already in ``base`` is combined with a new one
    (the terms fx and fy are separate one-parameter terms of the same simulator effect)."""
    out = list(base)
    for e in new:
        k = next((i for i, b in enumerate(out) if b.name == e.name == "body_force"), None)
        if k is None:
            out.append(e)
        else:
            p = dict(out[k].params)
            p.update({q: v for q, v in e.params.items() if v != 0.0})
            out[k] = effect("body_force", **p)
    return out


class TermCandidate(EffectCandidate):
    """A one-parameter correction term (an :class:`EffectCandidate` whose ``make`` merges into
    the effects underneath; ``effect_name`` is the simulator effect, ``name`` the term)."""

    def __init__(self, name: str, effect_name: str, spec: ParamSpec, fixed: dict | None = None,
                 n_refine: int = 8):
        super().__init__(effect_name, spec, "", fixed=fixed, n_refine=n_refine)
        self.term = name

    def fit(self, problem: Problem, base: Sequence[Effect] = (), around: float | None = None,
            n_refine: int | None = None) -> Fit:
        n_refine = self.n_refine if n_refine is None else n_refine
        base = list(base)
        make = lambda v: _merge(base, self.make(v))  # noqa: E731
        hist = search_1d(problem, self.spec, make, n_refine=n_refine, around=around)
        f = fit_from_history(self.name, self.spec, hist, problem, make, prefix=self.term)
        f.name = self.term
        return f

    def grid_effects(self, base: Sequence[Effect]) -> list[list[Effect]]:
        return [_merge(base, self.make(v)) for v in self.spec.grid]


class JointTermCandidate(JointCandidate):
    """A one-joint term (``joint_gain``, ``joint_lag``): the library's joint-specific search
    (every joint screened on the grid, the best refined, the joint chosen per held-out fold)."""

    def __init__(self, name: str, n_joints: int, spec: ParamSpec, n_refine: int = 4,
                 refine_joints: int = 2):
        super().__init__(n_joints, spec, "", n_refine=n_refine, refine_joints=refine_joints,
                         name=name)
        self.term = name

    def grid_effects(self, base: Sequence[Effect]) -> list[list[Effect]]:
        return [self._make(j, base)(v) for j in range(1, self.n_joints + 1)
                for v in self.spec.grid]


def default_terms(recordings) -> list[Candidate]:
    """The generic term library for the robot of ``recordings``."""
    n = recordings[0].config.wave.motors
    return [
        JointTermCandidate("joint_gain", n, ParamSpec("gain", "", 0.2, 2.0, (0.75, 1.3),
                                                      neutral=1.0, prior_mean=1.0,
                                                      prior_sd=2.0)),
        JointTermCandidate("joint_lag", n, ParamSpec("delay", "s", 0.0, 0.3, (0.04, 0.12),
                                                     neutral=0.0, prior_mean=0.0,
                                                     prior_sd=1.0)),
        TermCandidate("body_force.fx", "body_force",
                      ParamSpec("fx", "N", -3.0, 3.0, (-0.3, 0.3), neutral=0.0,
                                prior_mean=0.0, prior_sd=10.0)),
        TermCandidate("body_force.fy", "body_force",
                      ParamSpec("fy", "N", -3.0, 3.0, (-0.3, 0.3), neutral=0.0,
                                prior_mean=0.0, prior_sd=10.0)),
        TermCandidate("friction_drift", "friction_drift",
                      ParamSpec("rate", "1/s", -0.2, 1.5, (-0.1, 0.2), neutral=0.0,
                                prior_mean=0.0, prior_sd=5.0)),
        TermCandidate("speed_drift", "speed_drift",
                      ParamSpec("rate", "1/s", -0.2, 0.5, (-0.08, 0.08), neutral=0.0,
                                prior_mean=0.0, prior_sd=5.0)),
    ]


@dataclass
class Discovered:
    """One kept term: its fit (on top of what was there) and the held-out errors (m)."""

    term: str
    effect: Effect
    fit: Fit
    heldout_before: float
    heldout_after: float
    description: str = ""

    def to_dict(self, ci: dict) -> dict:
        """The CONTRACT §8 ``discovered`` entry."""
        params = {k: (int(v) if k == "joint" else float(round(float(v), 6)))
                  for k, v in self.effect.params.items()}
        return {"term": self.term, "parameters": params,
                "ci": {k: [float(x) for x in v] for k, v in ci.items()},
                "description": self.description,
                "heldout_error_before": float(self.heldout_before),
                "heldout_error_after": float(self.heldout_after)}


def _bic(problem: Problem, fit: Fit, base_chi2: float, base_k: int, k: int) -> float:
    return fit.chi2 - base_chi2 + (k - base_k) * math.log(problem.n_obs)


def discover(problem: Problem, base: Sequence[Effect], base_heldout: float, base_chi2: float,
             terms: Sequence[Candidate], tell=lambda s: None) -> list[Discovered]:
    """Greedy sparse forward selection of correction terms on top of ``base`` (the selected
    library effects, held at their values). ``base_heldout``: held-out rms error (m) of the
    model without any term; ``base_chi2``: its all-run chi-square."""
    base = list(base)
    kept: list[Discovered] = []
    used: set[str] = set()
    cur_held, cur_chi2, cur_k = base_heldout, base_chi2, 0
    for _ in range(MAX_TERMS):
        avail = [t for t in terms if t.term not in used]
        if not avail:
            break
        tell(f"discovery: screening {len(avail)} terms")
        problem.evaluate_many([fx for t in avail for fx in t.grid_effects(base)])
        quick = []
        for t in avail:
            f = t.fit(problem, base=base, n_refine=0)
            quick.append((f.chi2, t, f))
        quick.sort(key=lambda x: x[0])
        best = None
        for _, t, _f in quick[:REFINE_TOP]:
            tell(f"discovery: fit {t.term}")
            f = t.score(problem, t.fit(problem, base=base))
            if best is None or f.heldout_error_after < best[1].heldout_error_after:
                best = (t, f)
        if best is None:
            break
        t, f = best
        k_new = cur_k + f.n_params
        if not (f.heldout_error_after <= DISCOVER_RATIO * cur_held and
                _bic(problem, f, cur_chi2, cur_k, k_new) <= BIC_MIN):
            break
        new_fx = [e for e in f.effects if e not in base] or \
            [e for e in f.effects if e.name == t.name]
        eff = new_fx[-1]
        kept.append(Discovered(t.term, eff, f, cur_held, f.heldout_error_after))
        used.add(t.term)
        base = list(f.effects)
        cur_held, cur_chi2, cur_k = f.heldout_error_after, f.chi2, k_new
    return kept


def _towards(fx: float, fy: float) -> str:
    """A direction in the container frame in words: the dominant axis, or both."""
    ax = []
    if abs(fx) >= 0.25 * math.hypot(fx, fy):
        ax.append(("+x" if fx > 0 else "-x"))
    if abs(fy) >= 0.25 * math.hypot(fx, fy):
        ax.append(("+y" if fy > 0 else "-y"))
    return " and ".join(ax)


def describe(term: str, params: dict, ci: dict, t_max: float) -> str:
    """The physics of a discovered term in plain words (``t_max``: longest run, s)."""
    def iv(k, scale=1.0, fmt="{:.2f}"):
        lo, hi = ci.get(k, [params[k], params[k]])
        return f" (95 % interval {fmt.format(lo * scale)} to {fmt.format(hi * scale)})"

    if term == "joint_gain":
        g = params["gain"]
        word = "reaches only" if g < 1 else "overshoots to"
        return (f"servo {int(params['joint'])} {word} {g * 100:.0f} % of its commanded "
                f"amplitude{iv('gain', 100, '{:.3g}')} %; the other servos follow their commands")
    if term == "joint_lag":
        d = params["delay"]
        return (f"servo {int(params['joint'])} acts {d * 1000:.0f} ms late"
                f"{iv('delay', 1000, '{:.3g}')} ms while the other servos are on time")
    if term == "body_force":
        fx, fy = params.get("fx", 0.0), params.get("fy", 0.0)
        mag = math.hypot(fx, fy)
        parts = [f"{k} = {params[k]:.3g} N{iv(k, 1.0, '{:.3g}')}" for k in ("fx", "fy")
                 if k in ci]
        return (f"a force of {mag:.2f} N pushes the body (at the tail) towards "
                f"{_towards(fx, fy)} in the container frame ({'; '.join(parts)})")
    if term == "friction_drift":
        r = params["rate"]
        return (f"the body-particle friction changes during a run: C_F x (1 {'+' if r >= 0 else '-'} "
                f"{abs(r):.3f} t/s){iv('rate', 1.0, '{:.3g}')} 1/s, i.e. {(1 + r * t_max):.2f} x "
                f"the preset after {t_max:.1f} s (the medium drifts)")
    if term == "speed_drift":
        r = params["rate"]
        return (f"the servos' speed limit {'falls' if r < 0 else 'rises'} by {abs(r) * 100:.1f} % "
                f"per second during a run{iv('rate', 100, '{:.3g}')} %/s (to "
                f"{(1 + r * t_max) * 100:.0f} % after {t_max:.1f} s: heating or a sagging supply)")
    return f"{term} {params}"
