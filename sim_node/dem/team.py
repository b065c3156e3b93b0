"""A team of persistent threads for the DEM step loop.

Numba's ``prange`` hands every parallel loop to its thread pool afresh: two launches per step
(pair forces, then integration), and the chunks land on whichever thread is free, so a chunk's
particles move between the cores' caches from one phase to the next. Here ``nthreads`` threads
(the caller's and ``nthreads - 1`` Python threads, all running nogil machine code) stay inside
one call for many steps. They meet at a spin barrier between the phases, and thread ``t`` always
works on the same chunks, so its particles stay in its core's cache.

Bodies (the robot's segments, an impact ball) take one body-contact chunk per thread beside the
pair chunks, and thread 0 moves them between the phases. The chunk code is the ``prange``
path's (:func:`.kernels._pair_chunk`, ``_body_chunk``, ``_integrate_chunk``, ``move_bodies``),
and so are the results, bit for bit.

Spin barriers need every thread on its own core: :func:`usable` says when that holds.
"""
from __future__ import annotations

import os
import platform
import threading
import warnings

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.core import cgutils
from numba.core.errors import NumbaPerformanceWarning
from numba.extending import intrinsic

from . import kernels as K

# advance() has no prange; it is compiled with parallel=True all the same because numba's
# parallel pipeline makes the inlined chunk loops 1.6x faster (measured: 2.0 vs 3.3 ms for the
# pair forces of the standard bed on one thread), and numba warns about the missing prange.
warnings.filterwarnings("ignore", category=NumbaPerformanceWarning,
                        message=r"(?s).*'parallel=True' was specified but no transformation")

#: ``sync`` slots, one cache line (8 int64) apart so that spinning on one slot does not
#: slow the writers of another.
_COUNT, _SENSE = 0, 8
SYNC_SIZE = 16
#: ``pause`` exists on x86 only (the LLVM intrinsic would not compile on, e.g., aarch64).
_X86 = platform.machine().lower() in ("x86_64", "amd64", "i386", "i686")


def _is_int64_array(arr) -> bool:
    return isinstance(arr, types.Array) and arr.dtype == types.int64


def _call_external(builder, name: str, ret=ir.VoidType()) -> None:
    """Call the argument-less external (or LLVM intrinsic) function ``name``."""
    fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(ret, []), name)
    builder.call(fn, [])


def _item_pointer(context, builder, arr_type, arr, idx):
    ary = context.make_array(arr_type)(context, builder, arr)
    return cgutils.get_item_pointer(context, builder, arr_type, ary, [idx])


@intrinsic
def _atomic_add(typingctx, arr, idx, val):
    """``arr[idx] += val`` as one atomic (sequentially consistent) operation; returns the old value."""
    if not _is_int64_array(arr):
        return None

    def codegen(context, builder, sig, args):
        ptr = _item_pointer(context, builder, sig.args[0], args[0], args[1])
        return builder.atomic_rmw("add", ptr, args[2], "seq_cst")

    return types.int64(arr, types.intp, types.int64), codegen


@intrinsic
def _atomic_load(typingctx, arr, idx):
    """``arr[idx]`` read with acquire ordering (the compiler may not hoist it out of a loop)."""
    if not _is_int64_array(arr):
        return None

    def codegen(context, builder, sig, args):
        ptr = _item_pointer(context, builder, sig.args[0], args[0], args[1])
        return builder.load_atomic(ptr, "acquire", 8)

    return types.int64(arr, types.intp), codegen


@intrinsic
def _atomic_store(typingctx, arr, idx, val):
    """``arr[idx] = val`` with release ordering (everything written before it is seen first)."""
    if not _is_int64_array(arr):
        return None

    def codegen(context, builder, sig, args):
        ptr = _item_pointer(context, builder, sig.args[0], args[0], args[1])
        builder.store_atomic(args[2], ptr, "release", 8)
        return context.get_dummy_value()

    return types.void(arr, types.intp, types.int64), codegen


@intrinsic
def _cpu_relax(typingctx):
    """The x86 ``pause`` hint inside a spin loop (kinder to the sibling hyperthread)."""

    def codegen(context, builder, sig, args):
        if _X86:  # elsewhere the spin simply re-reads
            _call_external(builder, "llvm.x86.sse2.pause")
        return context.get_dummy_value()

    return types.void(), codegen


@intrinsic
def _sched_yield(typingctx):
    """libc ``sched_yield()``: give the core to another runnable thread."""

    def codegen(context, builder, sig, args):
        _call_external(builder, "sched_yield", ir.IntType(32))
        return context.get_dummy_value()

    return types.void(), codegen


#: ``pause`` rounds a thread spins at a barrier before it starts yielding its core (~0.1-0.3 ms:
#: far longer than a step's imbalance, far shorter than a scheduler time slice).
SPIN_ROUNDS = 4000


@njit(nogil=True, cache=True)
def barrier(sync, nthreads, sense):
    """Wait until all ``nthreads`` threads arrived (sense-reversing spin barrier).

    Each thread passes its own ``sense`` (0 at the start) and keeps the returned one. A thread
    that has waited ``SPIN_ROUNDS`` spins yields its core on every further check, so that a team
    on an oversubscribed host lets the late thread run instead of spinning against it.
    """
    sense = 1 - sense
    if _atomic_add(sync, _COUNT, 1) == nthreads - 1:
        _atomic_store(sync, _COUNT, 0)
        _atomic_store(sync, _SENSE, sense)
    else:
        spins = 0
        while _atomic_load(sync, _SENSE) != sense:
            if spins < SPIN_ROUNDS:
                _cpu_relax()
                spins += 1
            else:
                _sched_yield()
    return sense


@njit(nogil=True, cache=True, fastmath=True, error_model="numpy", parallel=True)
def advance(tid, nthreads, nsteps, sync, x, v, w, rad, inv_m, inv_i, x_ref, pi, pj, hist, f, t,
            hf, ht, cb, eb, hoff, scratch_in, scratch_out, whist, wall_lo, wall_hi, wall_on,
            wall_force, wall_force_sum, bshape, bhalf, brot, bcen, bvel, bomega, bfree, bmass,
            breach, bdisp, cand, cand_body, ncand, cand_f, bhist, bforce_chunks, bforce,
            bforce_sum, btrace, g, k, gn, kt, gt, mu_pp, mu_pb, mu_pw, dt, skin, max_disp2, law,
            lawp):
    """Thread ``tid``'s part of up to ``nsteps`` steps; every thread of the team calls it with
    the same arguments, which are those of :func:`.kernels.advance`, and so are the result
    (steps_done, reason) and the numbers.

    Chunk c of the particles belongs to thread ``c * nthreads // nchunks`` in both phases;
    thread t also takes body-contact chunk t (``bforce_chunks`` has ``nthreads`` rows), which
    only reads what the pair phase leaves alone. Thread 0 adds the body contacts to the
    particles and moves the bodies between the two phases.
    """
    nchunks = cb.shape[0] - 1
    nbody = bshape.shape[0]
    c0 = (tid * nchunks + nthreads - 1) // nthreads
    c1 = ((tid + 1) * nchunks + nthreads - 1) // nthreads
    sense = 0
    for step in range(nsteps):
        for c in range(c0, c1):
            K._pair_chunk(c, x, v, w, rad, pi, pj, hist, f, t, hf, ht, cb, eb, hoff, k, gn, kt,
                          gt, mu_pp, dt, scratch_in, scratch_out, law, lawp)
        if nbody > 0:
            K._body_chunk(tid, nthreads, x, v, w, rad, cand_f, bshape, bhalf, brot, bcen, bvel,
                          bomega, cand, cand_body, ncand, bhist, bforce_chunks, k, gn, kt, gt,
                          mu_pb, dt, law, lawp)
        sense = barrier(sync, nthreads, sense)  # every force and halo is in
        if nbody > 0:
            if tid == 0:
                K.add_body_forces(f, t, cand, cand_f, ncand)
                K.move_bodies(step, bforce_chunks, bforce, bforce_sum, btrace, bfree, bmass,
                              bvel, bcen, brot, bomega, breach, bdisp, g, dt)
            sense = barrier(sync, nthreads, sense)
        for c in range(c0, c1):
            K._integrate_chunk(c, x, v, w, rad, inv_m, inv_i, x_ref, f, t, hf, ht, cb, hoff,
                               whist, wall_lo, wall_hi, wall_on, wall_force, g, k, gn, kt, gt,
                               mu_pw, dt, skin, max_disp2, law, lawp)
        sense = barrier(sync, nthreads, sense)  # every particle has moved
        # wall_force, max_disp2 and bdisp stay put until every thread has passed the next
        # barrier, and every thread reads the same values: they all stop at the same step
        if tid == 0:
            K.add_wall_forces(wall_force, wall_force_sum)
        reason = K.stop_reason(max_disp2, bdisp, skin)
        if reason:
            return step + 1, reason
    return nsteps, 0


def usable(nthreads: int) -> bool:
    """Whether a team of ``nthreads`` spinning threads gets a core each (else they would spin
    through each other's time slices)."""
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        cores = os.cpu_count() or 1
    return 1 <= nthreads <= cores


class Team:
    """``nthreads - 1`` helper threads that join the caller in :func:`advance` calls.

    One team serves one caller at a time (a lock); get the process's team with :func:`shared`.
    """

    def __init__(self, nthreads: int):
        self.nthreads = int(nthreads)
        self.pid = os.getpid()
        self.sync = np.zeros(SYNC_SIZE, np.int64)
        self._lock = threading.Lock()
        self._go = [threading.Event() for _ in range(self.nthreads - 1)]
        self._done = [threading.Event() for _ in range(self.nthreads - 1)]
        self._errors: list[BaseException] = []
        self._args: tuple = ()
        self._threads = [threading.Thread(target=self._serve, args=(i + 1,), daemon=True,
                                          name=f"dem-team-{i + 1}")
                         for i in range(self.nthreads - 1)]
        for th in self._threads:
            th.start()

    def _serve(self, tid: int) -> None:
        go, done = self._go[tid - 1], self._done[tid - 1]
        while True:
            go.wait()
            go.clear()
            try:
                advance(tid, self.nthreads, *self._args)
            except BaseException as exc:  # handed to the caller; the thread stays
                self._errors.append(exc)
            done.set()

    def advance(self, nsteps: int, *args) -> tuple[int, int]:
        """Run :func:`advance` (arguments after ``tid, nthreads, nsteps, sync``) on every thread
        of the team; returns its (steps_done, reason)."""
        with self._lock:
            self.sync[:] = 0
            self._errors.clear()
            self._args = (nsteps, self.sync) + args
            for go in self._go:
                go.set()
            try:
                result = advance(0, self.nthreads, *self._args)
            finally:
                for done in self._done:
                    done.wait()
                    done.clear()
            if self._errors:
                raise self._errors[0]
            return result


_teams: dict[int, Team] = {}
_teams_lock = threading.Lock()


def shared(nthreads: int) -> Team:
    """This process's team of ``nthreads`` threads (made on first use; a forked child gets its
    own, since the parent's helper threads do not exist in it)."""
    with _teams_lock:
        team = _teams.get(nthreads)
        if team is None or team.pid != os.getpid():
            team = _teams[nthreads] = Team(nthreads)
        return team
