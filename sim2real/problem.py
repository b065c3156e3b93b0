"""The diagnosis problem: the recordings to explain, their noise and a cached evaluation.

:class:`Problem` holds the recordings, their tracking noise and a cached replayer;
``evaluate(effects)`` gives per-run chi-square (residual / tracking noise) and mean squared error
after alignment (:class:`Eval`), each distinct effect list simulated once.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from sim_node.effects import Effect

from .observables import noise_sigma, recording_sigma
from .recording import Recording
from .replay import Replayer, effect_key, residual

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
