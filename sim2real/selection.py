"""Calibrated intervals and parsimony for a selected fit (used by :mod:`sim2real.diagnose`).

* :func:`calibrate_fit` replaces a fit's profile intervals by the calibrated ones of
  :mod:`sim2real.uncertainty` (and its values by the polished ones).
* :func:`prune` keeps an effect only when its interval excludes its no-effect value, and a
  member of a composition only when it earns its place held out: the composition without it
  (the other members at the composition's values) must be at least ``1 / EARN_RATIO`` worse in
  held-out rms error than the composition (``EARN_RATIO`` 0.9: a 10 % cut).
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from .problem import Problem
from .search import Fit
from .uncertainty import calibrate, contains_null, free_params_for

#: A composition member must cut the held-out rms error to this fraction of the composition
#: without it.
EARN_RATIO = 0.9


def _has_shortcut(effects) -> bool:
    """Does a list of effects hold one applied to a finished run (latency, camera scale)? The
    1 ms reference replays simulate every effect, so they are not prefetched (the prefetch
    simulates the others only)."""
    from sim_node.effects import model_of  # noqa: PLC0415

    return any(model_of(e.name).shortcut for e in effects)


def spec_lookup(cands: dict):
    """``spec_of(effect, param)`` over a candidate library (``{name: Candidate}``)."""
    def spec_of(name: str, param: str):
        c = cands.get(name)
        if c is None:
            return None
        for s in getattr(c, "params", ()):
            if getattr(s, "name", None) == param and param != "joint":
                return s
        return None
    return spec_of


def calibrate_fit(problem: Problem, fit: Fit, cands: dict, delay_se: Sequence[float],
                  reference=None) -> dict:
    """Calibrate ``fit`` in place (values, intervals, effects). Returns the calibration
    details for details.json (empty when the linearisation failed: the profile intervals stay)."""
    spec_of = spec_lookup(cands)
    free = free_params_for(fit.parts, fit.effects, spec_of, step_dt=problem.replayer.dt)
    if not free:
        return {}
    prof = {}
    for fp in free:
        part = next(p for p in fit.parts if p["effect"] == fit.effects[fp.index].name
                    and fp.name in p["parameters"])
        lo, hi = part["ci"][fp.name]
        if fp.log and (lo <= 0 or hi <= 0):
            continue
        prof[(fp.index, fp.name)] = 0.5 * (fp.to_u(hi) - fp.to_u(lo))
    cal = calibrate(problem, fit.effects, free, delay_se=delay_se, reference=reference,
                    profile_half=prof)
    if cal is None:
        return {}
    fit.effects = cal.effects
    info = {}
    for fp in free:
        key = (fp.index, fp.name)
        name = fit.effects[fp.index].name
        part = next(p for p in fit.parts if p["effect"] == name and fp.name in p["parameters"])
        part["parameters"][fp.name] = float(cal.values[key])
        part["ci"][fp.name] = [float(x) for x in cal.intervals[key]]
        info[f"{name}.{fp.name}"] = {
            "value": cal.values[key], "interval": cal.intervals[key],
            "profile_half_u": prof.get(key), "sd_noise_u": cal.sd_noise[key],
            "sd_delay_u": cal.sd_delay[key], "resolution_bias_u": cal.bias[key],
            "log_coordinate": fp.log}
    fit.calibration = info
    return info


def null_members(fit: Fit, cands: dict) -> list[str]:
    """Effects of ``fit`` whose every free parameter's interval contains its no-effect value."""
    spec_of = spec_lookup(cands)
    out = []
    for p in fit.parts:
        specs = [(k, spec_of(p["effect"], k)) for k in p["parameters"] if k != "joint"]
        specs = [(k, s) for k, s in specs if s is not None and s.neutral is not None]
        if specs and all(contains_null(p["ci"][k], s.neutral) for k, s in specs):
            out.append(p["effect"])
    return out


def without(problem: Problem, fit: Fit, name: str) -> float:
    """Held-out-like rms error (m) of ``fit`` with effect ``name`` removed (the others at the
    fit's values; their values came from all runs, so this flatters the reduced model)."""
    fx = [e for e in fit.effects if e.name != name]
    ev = problem.evaluate(fx)
    return float(math.sqrt(np.mean(ev.ms))) if ev.ok else math.inf


def prune(problem: Problem, fit: Fit, cands: dict, notes: list) -> list[str]:
    """Members of a composition ``fit`` that do not earn their place (held out, or whose
    interval contains the null value), worst first; [] for a single effect or a sound pair."""
    names = [p["effect"] for p in fit.parts]
    if len(names) < 2:
        return []
    drop = []
    for name in null_members(fit, cands):
        notes.append(f"{name} dropped from {fit.name}: its 95 % interval contains the "
                     f"no-effect value")
        drop.append(name)
    for name in names:
        if name in drop:
            continue
        err = without(problem, fit, name)
        if fit.heldout_error_after > EARN_RATIO * err:
            notes.append(f"{name} dropped from {fit.name}: without it the rms error is "
                         f"{err * 1000:.2f} mm against {fit.heldout_error_after * 1000:.2f} mm "
                         f"held out with it (does not earn its place)")
            drop.append(name)
    return drop


def _single(problem: Problem, fits: dict, cands: dict, pair: Fit, name: str) -> Fit | None:
    """The single-effect fit of ``name``, refitted around its value in ``pair``."""
    cand = cands.get(name)
    if cand is None:
        return fits.get(name)
    part = next(p for p in pair.parts if p["effect"] == name)
    try:
        if hasattr(cand, "spec") and not hasattr(cand, "n_joints"):
            f = cand.fit(problem, around=float(part["parameters"][cand.spec.name]))
        else:
            f = cand.fit(problem)
    except (ValueError, FloatingPointError, np.linalg.LinAlgError):
        return fits.get(name)
    f = cand.score(problem, f)
    old = fits.get(name)
    return f if old is None or f.heldout_error_after <= old.heldout_error_after else old


def finalize_selection(problem: Problem, selected: Fit | None, fits: dict, cands: dict,
                       before: Sequence, notes: list, passes, workers: int = 1) -> Fit | None:
    """Prune a composition to the members that earn their place, calibrate the intervals of
    the selection, and drop a single effect whose interval contains its no-effect value.
    ``passes(fit)``: the diagnosis' selection test; ``before``: the nominal comparisons (their
    ``delay_se``)."""
    if selected is None:
        return None
    from .replay import Replayer  # noqa: PLC0415
    from .uncertainty import REFERENCE_DT  # noqa: PLC0415

    reference = Replayer(problem.recordings, dt=REFERENCE_DT, physics=problem.replayer.physics)
    delay_se = [float(getattr(c, "delay_se", 0.0)) for c in before]
    try:
        reference.set_workers(min(workers, problem.n_runs))
        reference.prefetch((i, selected.effects) for i in range(problem.n_runs)
                           if not _has_shortcut(selected.effects))
        for _ in range(2):
            if len(selected.parts) < 2:
                break
            calibrate_fit(problem, selected, cands, delay_se, reference)
            drop = prune(problem, selected, cands, notes)
            if not drop:
                return selected
            keep = [p["effect"] for p in selected.parts if p["effect"] not in drop]
            if len(keep) != 1:
                return None
            single = _single(problem, fits, cands, selected, keep[0])
            if single is None or not passes(single):
                notes.append(f"{keep[0]} alone does not explain the mismatch")
                return None
            fits[single.name] = single
            selected = single
        calibrate_fit(problem, selected, cands, delay_se, reference)
        nulls = null_members(selected, cands)
        if nulls:
            notes.append(f"{', '.join(nulls)} not selected: its 95 % interval contains the "
                         f"no-effect value")
            return None
        return selected
    finally:
        reference.close()


class _Specs:
    """A stand-in candidate holding parameter specs (for :func:`spec_lookup`)."""

    def __init__(self, params):
        self.params = tuple(params)


def term_specs(terms) -> dict:
    """``{simulator effect: _Specs}`` for discovery terms (body_force's fx and fy together)."""
    out: dict = {}
    for t in terms:
        name = getattr(t, "name")
        prev = out.get(name)
        specs = [s for s in t.params if s.name != "joint"]
        out[name] = _Specs((prev.params if prev else ()) + tuple(specs))
    return out


def _residual_left(fit_ms: np.ndarray, sigma: np.ndarray) -> bool:
    from .locate import excess, mismatch_threshold  # noqa: PLC0415

    return any(excess(float(ms), float(s)) > mismatch_threshold(float(s))
               for ms, s in zip(fit_ms, sigma))


def _model(problem: Problem, kept: list, lib_parts: list, nom_held: float) -> Fit:
    """The library effects + discovered terms as one fit (effects of the last term's fit)."""
    last = kept[-1].fit
    return Fit("+".join([p["effect"] for p in lib_parts] + [d.term for d in kept]),
               list(last.effects), lib_parts + [d.fit.parts[0] for d in kept], [],
               last.chi2, last.ms_runs, last.heldout_ms_runs,
               heldout_error_before=nom_held, heldout_error_after=last.heldout_error_after)


def run_discovery(problem: Problem, selected: Fit | None, cands: dict, before: Sequence,
                  notes: list, workers: int = 1, tell=lambda s: None):
    """Discovery (:mod:`sim2real.discovery`) for a significant mismatch. Returns (selected
    library fit or None, discovered entries for the report, all effects of the final model).

    Two models are built: (A) the selected library effects, plus correction terms on top when
    they leave a significant residual; (B) correction terms alone, from the nominal model.
    B replaces A only when its held-out error is below ``DISCOVER_RATIO`` x A's (so a known
    effect that explains the data is never displaced: a generic term can at best match it,
    e.g. ``body_force`` with fx = -F is a tether drag), and in A every library effect must
    still earn its place next to the terms."""
    from .discovery import DISCOVER_RATIO, default_terms, describe, discover  # noqa: PLC0415
    from .replay import Replayer  # noqa: PLC0415
    from .uncertainty import REFERENCE_DT  # noqa: PLC0415

    nom = problem.nominal()
    nom_held = float(math.sqrt(np.mean(nom.ms)))
    terms = default_terms(problem.recordings)
    lib_parts = [dict(p, parameters=dict(p["parameters"]), ci=dict(p["ci"]))
                 for p in (selected.parts if selected else [])]
    kept_a: list = []
    if selected is not None:
        if not _residual_left(np.asarray(selected.ms_runs), problem.sigma):
            # the library model is at the noise level: nothing left to discover
            return selected, [], list(selected.effects)
        kept_a = discover(problem, list(selected.effects), selected.heldout_error_after,
                          selected.chi2, terms, tell)
    held_a = kept_a[-1].heldout_after if kept_a else \
        (selected.heldout_error_after if selected is not None else nom_held)
    kept_b = discover(problem, [], nom_held, float(np.sum(nom.chi2)), terms, tell)
    use_b = bool(kept_b) and (selected is None or
                              kept_b[-1].heldout_after <= DISCOVER_RATIO * held_a)
    if use_b:
        if selected is not None:
            notes.append(f"{selected.name} not selected: correction terms beyond the library "
                         f"explain the runs better held out "
                         f"({kept_b[-1].heldout_after * 1000:.2f} mm against "
                         f"{held_a * 1000:.2f} mm)")
        selected, kept, lib_parts = None, kept_b, []
    else:
        kept = kept_a
    if not kept:
        return selected, [], list(selected.effects) if selected else []
    full = _model(problem, kept, lib_parts, nom_held)
    if selected is not None:
        # a library effect must still earn its place next to the discovered terms
        dropped = [n for n in (p["effect"] for p in lib_parts)
                   if full.heldout_error_after > EARN_RATIO * without(problem, full, n)]
        if dropped:
            notes.append(f"{', '.join(dropped)} dropped: the discovered terms explain the "
                         f"data without it")
            keep_fx = [e for e in selected.effects if e.name not in dropped]
            ev = problem.evaluate(keep_fx)
            kept = discover(problem, keep_fx, float(math.sqrt(np.mean(ev.ms))),
                            float(np.sum(ev.chi2)), terms, tell)
            lib_parts = [p for p in lib_parts if p["effect"] not in dropped]
            if lib_parts:
                selected.parts = [p for p in selected.parts if p["effect"] not in dropped]
                selected.effects = keep_fx
                selected.name = "+".join(p["effect"] for p in selected.parts)
            else:
                selected = None
            if not kept:
                return selected, [], keep_fx
            full = _model(problem, kept, lib_parts, nom_held)
    specs = dict(cands)
    specs.update(term_specs(terms))
    reference = Replayer(problem.recordings, dt=REFERENCE_DT, physics=problem.replayer.physics)
    delay_se = [float(getattr(c, "delay_se", 0.0)) for c in before]
    try:
        reference.set_workers(min(workers, problem.n_runs))
        if not _has_shortcut(full.effects):
            reference.prefetch((i, full.effects) for i in range(problem.n_runs))
        calibrate_fit(problem, full, specs, delay_se, reference)
    finally:
        reference.close()
    n_lib = len(lib_parts)
    if selected is not None:   # the library effects jointly calibrated with the terms
        for p, q in zip(selected.parts, full.parts[:n_lib]):
            p["parameters"], p["ci"] = q["parameters"], q["ci"]
        selected.effects = [e for e in full.effects if e.name in {p["effect"] for p in
                                                                    selected.parts}]
    t_max = max(r.duration for r in problem.recordings)
    entries = []
    left_out: list = []
    for d, part in zip(kept, full.parts[n_lib:]):
        eff = next(e for e in full.effects if e.name == part["effect"] and
                   all(e.params.get(k) == v for k, v in part["parameters"].items()
                       if k == "joint"))
        params = {k: eff.params[k] for k in part["parameters"]} if eff.name == "body_force" \
            else dict(eff.params)
        ci = {k: v for k, v in part["ci"].items() if k != "joint"}
        spec = specs[part["effect"]]
        nulls = [k for k, v in ci.items()
                 for sp in spec.params if sp.name == k and contains_null(v, sp.neutral)]
        if nulls:
            notes.append(f"discovered {d.term} left out: its 95 % interval contains the "
                         f"no-effect value")
            left_out.append(eff)
            continue
        term = "body_force" if d.term.startswith("body_force") else d.term
        entry = d.to_dict(ci)
        entry["term"] = term
        entry["parameters"] = {k: (int(v) if k == "joint" else float(round(float(v), 6)))
                               for k, v in params.items()}
        entry["description"] = describe(term, params, ci, t_max)
        entries.append(entry)
    # body_force fx and fy found as two terms: one entry
    merged: list = []
    for e in entries:
        prev = next((m for m in merged if m["term"] == e["term"] == "body_force"), None)
        if prev is None:
            merged.append(e)
            continue
        prev["parameters"].update(e["parameters"])
        prev["ci"].update(e["ci"])
        prev["heldout_error_after"] = e["heldout_error_after"]
        prev["description"] = describe("body_force", prev["parameters"], prev["ci"], t_max)
    kept_fx = [e for e in full.effects if e not in left_out or
               any(m["term"] == e.name for m in merged)]
    return selected, merged, kept_fx
