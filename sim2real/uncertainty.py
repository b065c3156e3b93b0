"""Calibrated 95 % intervals for fitted effect parameters (and a final Gauss-Newton polish).

The profile intervals of :mod:`sim2real.candidates` assume white tracking noise and an exact
simulator; both are wrong in ways that made them far too narrow (the truth inside the interval
in 4 of 26 confusion cases). This module linearises the fit at its best values and accounts for:

* **Non-white noise** (tracker smoothing, the 20 ms command staircase, filtering, and any model
  misfit that is correlated in time): the parameter covariance is the heteroscedasticity- and
  autocorrelation-consistent *sandwich* ``A^-1 B A^-1`` (Newey-West, Bartlett kernel over
  :data:`HAC_LAG` samples), with ``A = J^T W J`` and ``B`` the long-run covariance of the
  per-sample scores ``J_t r_t / sigma^2`` of every track (run, marker, coordinate) -- computed
  from the fit's own residuals, so it is as wide as the residuals are correlated.
* **The simulator's resolution and shortcuts**: the fits run at 2 ms with ``command_latency``
  as a time shift and ``camera_scale`` as a post-scaling (``fast`` replays). The best fit is
  replayed once more with every effect simulated at the simulator's default 1 ms step; the
  difference, projected on the parameters (``A^-1 J^T W dm``), is the resolution bias ``b``.
  The estimate is moved by a Gauss-Newton step computed against the 1 ms replay (so it targets
  the reference simulator, not the 2 ms one, and is polished past the search's parabolic
  interpolation), and ``RESOLUTION_FACTOR * |b|`` is added to the half-width (1 ms is itself
  one step from the continuum: first-order convergence gives an error of about ``|b|`` left).
* **Command timing**: the simulator applies a command at its next integration step, so a
  parameter that moves command times (``joint_lag``) is resolved only to the fit's step (one
  step is added to the half-width), and the latency (a continuous time shift in the fits) only
  to half a step of the 1 ms reference.
* **The estimated command delay** (when ``command_latency`` is not among the fitted effects):
  each run's delay is a nuisance known to its standard error (:mod:`sim2real.locate`); its
  effect on the parameters, ``A^-1 J^T W (dm/dt) se_d``, is added in quadrature.

Half-width = ``1.96 * sqrt(var_sandwich + var_delay) + RESOLUTION_FACTOR * |b|``, never
narrower than the white-noise profile interval. Parameters in a log search coordinate are
linearised in that coordinate (the interval is asymmetric in the parameter's unit).

Units: as the parameters (rad, s, N, rad/s, dimensionless); residuals m.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from sim_node.effects import Effect, effect

from .replay import Replayer, residual

Z95 = 1.959964
#: Bartlett-kernel bandwidth of the long-run covariance (samples; 0.2 s at 100 fps: covers the
#: tracker's smoothing, the 20 ms staircase and the servo's time constant).
HAC_LAG = 20
#: Multiple of the 2 ms -> 1 ms replay difference added to the half-width (see module doc).
RESOLUTION_FACTOR = 1.0
#: Integration step (s) of the reference replay.
REFERENCE_DT = 0.001
#: Parameters that move when commands take effect: the simulator applies a command at its
#: next integration step, so the fit cannot resolve them below its step (a staircase in the
#: parameter, flat within a step); their half-width gets one fit step added.
STEP_RESOLVED = {("joint_lag", "delay")}
#: The command latency is fitted as a continuous time shift, but the 1 ms reference replay
#: applies it at its next step: the resolution bias it gives is uncertain by half a step.
HALF_REFERENCE_STEP = {("command_latency", "delay")}


@dataclass
class FreeParam:
    """One free parameter of a fit: the effect it belongs to (index into the effect list), its
    name, search coordinate (log or linear) and bounds in the parameter's unit."""

    index: int
    name: str
    log: bool
    lo: float
    hi: float
    neutral: float | None = None
    #: resolution of the fit in the parameter's unit (added to the half-width)
    resolution: float = 0.0

    def to_u(self, v: float) -> float:
        return math.log(v) if self.log else float(v)

    def from_u(self, u: float) -> float:
        return math.exp(u) if self.log else float(u)


@dataclass
class Calibrated:
    """Calibrated result for one fit: polished values and 95 % intervals per free parameter
    (keyed ``(effect index, parameter name)``), and their parts (for details.json)."""

    values: dict
    intervals: dict
    sd_noise: dict
    sd_delay: dict
    bias: dict
    effects: list


def _with_value(effects: Sequence[Effect], fp: FreeParam, value: float) -> list[Effect]:
    out = list(effects)
    e = out[fp.index]
    params = dict(e.params)
    params[fp.name] = float(min(max(value, fp.lo), fp.hi))
    out[fp.index] = effect(e.name, **params)
    return out


def _track_vectors(rec, res) -> list[np.ndarray]:
    """The residual as time-ordered series (head x, head y, tail x, tail y)."""
    return [res.head[:, 0], res.head[:, 1], res.tail[:, 0], res.tail[:, 1]]


def long_run_cov(scores: np.ndarray, lag: int = HAC_LAG) -> np.ndarray:
    """Newey-West long-run covariance (k, k) of a time-ordered score series (T, k)."""
    g = np.asarray(scores, float)
    b = g.T @ g
    for ell in range(1, min(lag, g.shape[0] - 1) + 1):
        w = 1.0 - ell / (lag + 1.0)
        c = g[ell:].T @ g[:-ell]
        b += w * (c + c.T)
    return b


def calibrate(problem, effects: Sequence[Effect], free: Sequence[FreeParam],
              delay_se: Sequence[float] | None = None,
              reference: Replayer | None = None,
              profile_half: dict | None = None) -> Calibrated | None:
    """Calibrated intervals for ``free`` parameters of ``effects`` fitted to ``problem``
    (:class:`sim2real.candidates.Problem`). ``delay_se``: per-run standard error (s) of the
    estimated command delay (ignored when ``command_latency`` is fitted); ``reference``: a
    1 ms replayer (made when None); ``profile_half``: the profile interval's half-width in the
    search coordinate per free parameter (the lower limit of the result, and the scale of the
    finite-difference step). None when the linearisation fails (a failed replay)."""
    effects = list(effects)
    k = len(free)
    if k == 0:
        return None
    n_runs = problem.n_runs
    sig = problem.sigma
    u0 = np.array([fp.to_u(float(effects[fp.index].params[fp.name])) for fp in free])
    steps = []
    for j, fp in enumerate(free):
        span = fp.to_u(fp.hi) - fp.to_u(fp.lo) if not (fp.log and fp.lo <= 0) else 1.0
        h = (profile_half or {}).get((fp.index, fp.name))
        du = 0.5 * h if h and math.isfinite(h) and h > 0 else 0.01 * span
        du = float(min(max(du, 1e-4 * span), 0.05 * span))
        if fp.resolution > 0 and not fp.log:   # across several steps of the staircase
            du = max(du, 2.0 * fp.resolution)
        steps.append(du)

    def series(fx, i, fast=True, replayer=None) -> list[np.ndarray]:
        rp = replayer or problem.replayer
        pred = rp.predict(i, fx, fast=fast)
        res = residual(problem.recordings[i], pred)
        return _track_vectors(problem.recordings[i], res)

    # perturbed effect lists, simulated together
    plus, minus = [], []
    for j, fp in enumerate(free):
        plus.append(_with_value(effects, fp, fp.from_u(u0[j] + steps[j])))
        minus.append(_with_value(effects, fp, fp.from_u(u0[j] - steps[j])))
    problem.evaluate_many([effects] + plus + minus)
    if reference is None:
        reference = Replayer(problem.recordings, dt=REFERENCE_DT, physics=problem.replayer.physics)
    has_latency = any(e.name == "command_latency" for e in effects)
    a = np.zeros((k, k))
    b_noise = np.zeros((k, k))
    jr_ref = np.zeros(k)      # J^T W r against the reference replay
    jdm = np.zeros(k)         # J^T W (m_ref - m_fast)
    var_delay = np.zeros(k)
    try:
        for i in range(n_runs):
            w = 1.0 / sig[i] ** 2
            r0 = series(effects, i)
            rp = [series(fx, i) for fx in plus]
            rm = [series(fx, i) for fx in minus]
            r_ref = series(effects, i, fast=False, replayer=reference)
            jac_rows = []
            for c in range(4):
                # model m = measured - r, so dm/du = -(r+ - r-) / 2du
                jc = np.stack([-(rp[j][c] - rm[j][c]) / (2 * steps[j]) for j in range(k)], axis=1)
                jac_rows.append(jc)
                a += w * jc.T @ jc
                scores = jc * (r0[c] * w)[:, None]
                b_noise += long_run_cov(scores)
                jr_ref += w * jc.T @ r_ref[c]
                jdm += w * jc.T @ (r0[c] - r_ref[c])
            if not has_latency and delay_se is not None and delay_se[i] > 0:
                # a delay d shifts the model in time: dm/dd = -dm/dt (rates from the model)
                rec = problem.recordings[i]
                proj = np.zeros(k)
                for c, (t, meas) in enumerate(((rec.head_t, rec.head[:, 0]),
                                               (rec.head_t, rec.head[:, 1]),
                                               (rec.tail_t, rec.tail[:, 0]),
                                               (rec.tail_t, rec.tail[:, 1]))):
                    model = meas - r0[c]
                    dmdd = -np.gradient(model, t)
                    proj += w * jac_rows[c].T @ dmdd
                var_delay += (proj * float(delay_se[i])) ** 2   # before A^-1, see below
    except (FloatingPointError, ValueError, np.linalg.LinAlgError):
        return None
    if not (np.all(np.isfinite(a)) and np.linalg.cond(a) < 1e12):
        return None
    ainv = np.linalg.inv(a)
    cov = ainv @ b_noise @ ainv
    # delay: per run the shift enters like one more column; its effect A^-1 (J^T W dm/dd) se_d
    # (var_delay holds the squared projections summed over runs, component-wise; for k > 1 the
    # cross terms are dropped: a small underestimate against a large overestimate elsewhere)
    sd_delay = np.sqrt(np.abs(np.diag(ainv) ** 2 * var_delay)) if k == 1 else \
        np.sqrt(np.abs(np.diag(ainv @ np.diag(var_delay) @ ainv)))
    step = ainv @ jr_ref
    bias = ainv @ jdm
    sd_noise = np.sqrt(np.maximum(np.diag(cov), 0.0))
    # the polishing step: the full Gauss-Newton step when it really lowers the misfit (the
    # search's parabolic interpolation can stop short of the minimum), else only within the
    # profile interval (+ the bias)
    def bounded(u, fp):
        lo = fp.to_u(fp.lo) if not (fp.log and fp.lo <= 0) else -math.inf
        return min(max(u, lo), fp.to_u(fp.hi))

    lims = [max((profile_half or {}).get((fp.index, fp.name)) or 0.0, 2 * abs(bias[j]),
                steps[j]) for j, fp in enumerate(free)]
    u_step = np.array([bounded(u0[j] + float(np.clip(step[j], -lims[j], lims[j])), fp)
                       for j, fp in enumerate(free)])
    if np.any(np.abs(step) > np.array(lims)):
        u_full = np.array([bounded(u0[j] + float(step[j]), fp) for j, fp in enumerate(free)])
        fx_full = list(effects)
        for j, fp in enumerate(free):
            fx_full = _with_value(fx_full, fp, fp.from_u(u_full[j]))
        ev0, ev1 = problem.evaluate(effects), problem.evaluate(fx_full)
        # targeting the 1 ms reference may raise the 2 ms misfit by about b^T A b
        tol = float(bias @ a @ bias) + 3.84
        if ev1.ok and float(np.sum(ev1.chi2)) <= float(np.sum(ev0.chi2)) + tol:
            u_step = u_full
    out_fx = list(effects)
    values, intervals = {}, {}
    for j, fp in enumerate(free):
        key = (fp.index, fp.name)
        ph = (profile_half or {}).get(key) or 0.0
        u_new = float(u_step[j])
        half = Z95 * math.sqrt(sd_noise[j] ** 2 + sd_delay[j] ** 2) \
            + RESOLUTION_FACTOR * abs(bias[j])
        half = max(half, ph) + fp.resolution
        u_lo = max(u_new - half, fp.to_u(fp.lo) if not (fp.log and fp.lo <= 0) else -math.inf)
        u_hi = min(u_new + half, fp.to_u(fp.hi))
        v = fp.from_u(u_new)
        values[key] = v
        intervals[key] = [fp.from_u(u_lo), fp.from_u(u_hi)]
        out_fx = _with_value(out_fx, fp, v)
    return Calibrated(values, intervals,
                      {(fp.index, fp.name): float(sd_noise[j]) for j, fp in enumerate(free)},
                      {(fp.index, fp.name): float(sd_delay[j]) for j, fp in enumerate(free)},
                      {(fp.index, fp.name): float(bias[j]) for j, fp in enumerate(free)},
                      out_fx)


def contains_null(interval: Sequence[float], neutral: float | None) -> bool:
    """Does a 95 % interval contain the parameter's no-effect value?"""
    return neutral is not None and interval[0] <= neutral <= interval[1]


def free_params_for(parts: Sequence[dict], effects: Sequence[Effect],
                    spec_of: Callable[[str, str], object],
                    step_dt: float = 0.002) -> list[FreeParam]:
    """The free parameters of a fit's ``parts`` (discrete ``joint`` indices are fixed), with
    their search coordinate and bounds from ``spec_of(effect, param)`` (a ParamSpec or None);
    ``step_dt``: the fit's integration step (s), the resolution of :data:`STEP_RESOLVED`."""
    out = []
    for p in parts:
        idx = next((k for k, e in enumerate(effects) if e.name == p["effect"] and
                    all(e.params.get(q) == v for q, v in p["parameters"].items() if q == "joint")),
                   None)
        if idx is None:
            continue
        for name in p["parameters"]:
            if name == "joint":
                continue
            spec = spec_of(p["effect"], name)
            if spec is None:
                continue
            res = step_dt if (p["effect"], name) in STEP_RESOLVED else \
                0.5 * REFERENCE_DT if (p["effect"], name) in HALF_REFERENCE_STEP else 0.0
            out.append(FreeParam(idx, name, bool(spec.log), float(spec.lo), float(spec.hi),
                                 spec.neutral, res))
    return out
