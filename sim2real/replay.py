"""Replay a recording's commands through the simulator, with or without candidate effects.

The physics and the effects are the simulator's (:func:`sim_node.simulate.simulate`,
:mod:`sim_node.effects`); this module only runs it on a recording's commands, samples the head
and tail markers at the recording's tracking times, caches runs (fits call it many times with the
same effects) and aligns the prediction to the measurement:

* Effects with a shortcut (``shortcut = True`` in :mod:`sim_node.effects`: today
  ``command_latency``, a pure time shift of the whole motion, and ``camera_scale``, a scaling of
  the markers about the camera's ground point) are applied to a cached run instead of
  re-simulating (``fast=True``, used inside fits), by the effect's own
  :func:`sim_node.effects.after_simulation`. ``fast=False`` passes every effect to the simulator
  (final replays; the tests check that both agree).
* :func:`rigid_align`: the real robot is placed by hand, so each run's prediction is moved by
  the rigid motion (rotation + translation in the plane) that best fits the measured markers
  before residuals are taken. The physics is invariant under it (no walls are modelled).
* Simulations are deterministic functions of (run configuration, commands, effects, physics,
  step, end time), so finished RFT runs are also kept in a process-wide cache keyed by that
  content (:data:`SHARED_CACHE_SIZE` runs, least recently used dropped first): diagnoses of runs
  with the same commands (the same robot and wave at the same frequencies, diagnosed again with
  other measurements: repeated diagnoses, tests, ``bench/confusion.py``) reuse the nominal
  replays and the screening grid instead of simulating them again. The measured tracks are not
  part of the key (a replay does not depend on them). ``SANDSWIM_DIAGNOSE_CACHE=0`` turns it off.

Times s, lengths m.
"""
from __future__ import annotations

import hashlib
import math
import os
import time
from collections import OrderedDict
from dataclasses import dataclass
from typing import Iterable, Sequence

import numpy as np

from sandswim_core.constants import FRAME_PERIOD_S
from sim_node.effects import Effect, after_simulation, split_shortcuts
from sim_node.simulate import simulate

from .recording import Recording

#: Integration step (s) for fitting: half the simulator's default (``sim_node.simulate.
#: DEFAULT_DT``, 4 ms), which synthetic recordings are made with; a replay of a recording's own
#: commands at this step matches it to < 0.1 mm rms (tests/sim2real/test_sim2real_core.py), far
#: below tracking noise.
FIT_DT = 0.002
#: Output spacing (s) of replays; markers are interpolated from it to the tracking times.
OUTPUT_DT = 0.005
#: Finished runs kept process-wide (about 30 kB each for a 3.5 s run at OUTPUT_DT).
SHARED_CACHE_SIZE = 4096
_SHARED: "OrderedDict[tuple, _Raw]" = OrderedDict()


def shared_cache_enabled() -> bool:
    """The process-wide replay cache is on unless ``SANDSWIM_DIAGNOSE_CACHE=0``."""
    return os.environ.get("SANDSWIM_DIAGNOSE_CACHE", "1").strip() not in ("0", "no", "off")


def clear_shared_cache() -> None:
    """Forget every run in the process-wide replay cache."""
    _SHARED.clear()


def _shared_get(key: tuple):
    hit = _SHARED.get(key)
    if hit is not None:
        _SHARED.move_to_end(key)
    return hit


def _shared_put(key: tuple, raw) -> None:
    _SHARED[key] = raw
    _SHARED.move_to_end(key)
    while len(_SHARED) > SHARED_CACHE_SIZE:
        _SHARED.popitem(last=False)


def effect_key(effects: Iterable[Effect]) -> tuple:
    """A hashable, order-independent key of a list of effects."""
    return tuple(sorted((e.name, tuple(sorted(e.params.items()))) for e in effects))


@dataclass
class Prediction:
    """Model markers at a recording's tracking times: head (H, 2), tail (H', 2) m."""

    head: np.ndarray
    tail: np.ndarray


@dataclass
class _Raw:
    t: np.ndarray
    head: np.ndarray
    tail: np.ndarray

    def __post_init__(self):
        for a in (self.t, self.head, self.tail):   # shared between replayers: never mutated
            a.flags.writeable = False


def _run_job(job: tuple) -> tuple:
    """Simulate one run (module-level so worker processes can run it): returns sample times,
    head and tail marker tracks and the wall time (s)."""
    cfg, ct, cm, effects, physics, t_end, opts = job
    w0 = time.perf_counter()
    res = simulate(cfg, ct, cm, effects=effects, physics=physics, output_dt=OUTPUT_DT,
                   t_end=t_end, **opts)
    return (np.asarray(res.t), np.asarray(res.head_xy), np.asarray(res.tail_xy),
            time.perf_counter() - w0)


class Replayer:
    """Simulates recordings' commands under effects, with a cache.

    ``recordings``: the runs; ``dt`` integration step (s); ``physics`` "rft" or "dem";
    ``sim_options``: extra keyword arguments for ``simulate``; ``shared``: use the
    process-wide cache of finished runs (default: on for RFT unless
    ``SANDSWIM_DIAGNOSE_CACHE=0``). ``n_sims`` / ``sim_wall_s`` count the simulator calls and
    their wall time, ``n_shared`` the runs taken from the process-wide cache instead.
    """

    def __init__(self, recordings: Sequence[Recording], dt: float = FIT_DT,
                 physics: str = "rft", shared: bool | None = None, **sim_options):
        self.recordings = list(recordings)
        self.dt = dt
        self.physics = physics
        self.sim_options = sim_options
        self._cache: dict[tuple, _Raw] = {}
        self.n_sims = 0
        self.n_shared = 0
        self.sim_wall_s = 0.0
        self._pool = None
        self.shared = (physics == "rft" and shared_cache_enabled()) if shared is None \
            else bool(shared)
        self._content = [self._content_key(i) for i in range(len(self.recordings))] \
            if self.shared else []

    def _content_key(self, i: int) -> str:
        """Digest of everything a replay of recording ``i`` depends on besides the effects."""
        cfg, ct, cm, _fx, physics, t_end, opts = self._job(i, [])
        h = hashlib.sha1()
        for part in (cfg.to_yaml(), physics, repr(float(t_end)), repr(sorted(opts.items())),
                     repr(OUTPUT_DT)):
            h.update(part.encode())
            h.update(b"\0")
        for a in (ct, cm):
            a = np.ascontiguousarray(a, dtype=float)
            h.update(repr(a.shape).encode())
            h.update(a.tobytes())
        return h.hexdigest()

    def _lookup(self, key: tuple):
        """Cached run for (recording index, effect key): this replayer's, else the shared one."""
        hit = self._cache.get(key)
        if hit is None and self.shared:
            hit = _shared_get((self._content[key[0]], key[1]))
            if hit is not None:
                self._cache[key] = hit
                self.n_shared += 1
        return hit

    def _store(self, key: tuple, raw: _Raw) -> None:
        self._cache[key] = raw
        if self.shared:
            _shared_put((self._content[key[0]], key[1]), raw)

    def _job(self, i: int, effects: Sequence[Effect]) -> tuple:
        rec = self.recordings[i]
        t_end = max(rec.head_t[-1], rec.tail_t[-1], rec.commands_t[-1]) + FRAME_PERIOD_S
        opts = dict(self.sim_options)
        if self.physics == "rft":
            opts["dt"] = self.dt
        return (rec.config, rec.commands_t, rec.commands, list(effects), self.physics,
                float(t_end), opts)

    def raw(self, i: int, effects: Sequence[Effect] = ()) -> _Raw:
        """The simulated run of recording ``i`` under ``effects`` (all passed to the simulator)."""
        key = (i, effect_key(effects))
        hit = self._lookup(key)
        if hit is not None:
            return hit
        t, head, tail, wall = _run_job(self._job(i, effects))
        self.sim_wall_s += wall
        self.n_sims += 1
        raw = _Raw(t, head, tail)
        self._store(key, raw)
        return raw

    def prefetch(self, jobs: Iterable[tuple[int, Sequence[Effect]]]) -> None:
        """Simulate the (recording index, simulated effects) pairs not cached yet, in parallel
        on ``workers`` processes when there are several (set by :meth:`set_workers`)."""
        todo, seen = [], set()
        for i, fx in jobs:
            fx = split_shortcuts(fx)[0]
            key = (i, effect_key(fx))
            if key in seen or self._lookup(key) is not None:
                continue
            seen.add(key)
            todo.append((key, self._job(i, fx)))
        if not todo:
            return
        if self._pool is None or len(todo) < 2:
            for key, job in todo:
                self.raw(key[0], job[3])
            return
        # longest runs first for load balance
        todo.sort(key=lambda kj: -float(kj[1][5]))
        w0 = time.perf_counter()
        for (key, _), (t, head, tail, _wall) in zip(
                todo, self._pool.map(_run_job, [j for _, j in todo], chunksize=1)):
            self._store(key, _Raw(t, head, tail))
            self.n_sims += 1
        self.sim_wall_s += time.perf_counter() - w0

    def set_workers(self, workers: int) -> None:
        """Use ``workers`` processes for :meth:`prefetch` (1 = in this process)."""
        self.close()
        if workers > 1:
            import concurrent.futures as cf  # noqa: PLC0415
            import multiprocessing as mp  # noqa: PLC0415

            ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else None
            self._pool = cf.ProcessPoolExecutor(workers, mp_context=ctx)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None

    def predict(self, i: int, effects: Sequence[Effect] = (), fast: bool = True) -> Prediction:
        """Markers of recording ``i`` under ``effects`` at its tracking times (unaligned)."""
        effects = list(effects)
        if not fast:
            raw = self.raw(i, effects)
            return Prediction(_sample(raw, self.recordings[i].head_t, raw.head),
                              _sample(raw, self.recordings[i].tail_t, raw.tail))
        sim_fx, shortcuts = split_shortcuts(effects)
        raw = self.raw(i, sim_fx)
        rec = self.recordings[i]
        head, tail = after_simulation(shortcuts,
                                      lambda t, which: _sample(raw, t, getattr(raw, which)),
                                      rec.head_t, rec.tail_t)
        return Prediction(head, tail)


def _sample(raw: _Raw, t: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Linear interpolation of a run's markers at times ``t`` (before t = 0: the start pose)."""
    tq = np.clip(t, raw.t[0], raw.t[-1])
    return np.stack([np.interp(tq, raw.t, xy[:, 0]), np.interp(tq, raw.t, xy[:, 1])], axis=1)


@dataclass
class Alignment:
    """Rigid motion applied to a prediction: rotation ``angle`` (rad) about the origin, then
    translation ``shift`` (m)."""

    angle: float
    shift: np.ndarray

    def apply(self, xy: np.ndarray) -> np.ndarray:
        c, s = math.cos(self.angle), math.sin(self.angle)
        return xy @ np.array([[c, s], [-s, c]]) + self.shift


def rigid_align(pred: Prediction, head: np.ndarray, tail: np.ndarray) -> Alignment:
    """The rotation + translation of ``pred`` that best fits the measured ``head``/``tail``
    (least squares over all marker samples; closed form, Kabsch in the plane)."""
    p = np.concatenate([pred.head, pred.tail])
    q = np.concatenate([head, tail])
    pc, qc = p.mean(axis=0), q.mean(axis=0)
    a, b = p - pc, q - qc
    angle = math.atan2(float(np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])),
                       float(np.sum(a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1])))
    c, s = math.cos(angle), math.sin(angle)
    rot_pc = pc @ np.array([[c, s], [-s, c]])
    return Alignment(angle, qc - rot_pc)


@dataclass
class Residual:
    """Aligned residuals of one run: head (H, 2), tail (H', 2) m (measured - model)."""

    head: np.ndarray
    tail: np.ndarray
    alignment: Alignment
    aligned: Prediction

    @property
    def count(self) -> int:
        """Number of scalar residuals (2 per marker sample)."""
        return int(self.head.size + self.tail.size)

    @property
    def sum_sq(self) -> float:
        return float(np.sum(self.head ** 2) + np.sum(self.tail ** 2))

    @property
    def mean_sq(self) -> float:
        """Mean squared residual per coordinate (m^2)."""
        return self.sum_sq / self.count


def residual(rec: Recording, pred: Prediction, align: bool = True) -> Residual:
    """Measured minus predicted markers after rigid alignment of the prediction."""
    al = rigid_align(pred, rec.head, rec.tail) if align else Alignment(0.0, np.zeros(2))
    ph, pt = al.apply(pred.head), al.apply(pred.tail)
    return Residual(rec.head - ph, rec.tail - pt, al, Prediction(ph, pt))
