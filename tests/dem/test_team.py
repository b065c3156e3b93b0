"""The spin barrier of the DEM thread team (sim_node/dem/team.py), on its own."""
from __future__ import annotations

import os
import threading
import time

import numpy as np
import pytest
from numba import njit

from sim_node.dem import team


@njit(nogil=True)
def _rounds(tid, nthreads, sync, arrived, seen):
    """Each round: announce arrival, wait at the barrier, then look how many arrived."""
    sense = 0
    for r in range(arrived.shape[0]):
        team._atomic_add(arrived, r, 1)
        sense = team.barrier(sync, nthreads, sense)
        seen[tid, r] = arrived[r]
    return sense


def _run_team(nthreads: int, rounds: int) -> np.ndarray:
    sync = np.zeros(team.SYNC_SIZE, np.int64)
    arrived = np.zeros(rounds, np.int64)
    seen = np.zeros((nthreads, rounds), np.int64)
    _rounds(0, 1, np.zeros(team.SYNC_SIZE, np.int64), np.zeros(1, np.int64),
            np.zeros((1, 1), np.int64))  # compile before the clock starts
    threads = [threading.Thread(target=_rounds, args=(t, nthreads, sync, arrived, seen))
               for t in range(nthreads)]
    for th in threads:
        th.start()
    for th in threads:
        th.join(120)
    assert not any(th.is_alive() for th in threads), "the barrier deadlocked"
    return seen


@pytest.mark.parametrize("nthreads", [2, 2 * (os.cpu_count() or 1)], ids=["2", "oversubscribed"])
def test_nobody_passes_the_barrier_before_everyone_arrived(nthreads):
    """With more threads than cores the waiting threads must yield (else each round would cost
    a scheduler time slice); 2,000 rounds must still finish in seconds."""
    t0 = time.perf_counter()
    seen = _run_team(nthreads, 2000)
    assert time.perf_counter() - t0 < 60
    assert (seen == nthreads).all(), np.argwhere(seen != nthreads)[:5]
