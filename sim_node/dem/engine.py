"""The DEM system: particle state, rigid bodies, neighbour-list management, time stepping.

Usage::

    sys = DemSystem(positions, radii, params)          # container walls from params.container
    sys.run(30_000)                                   # steps (progress bar with progress=True)
    sys.save("bed.npz"); sys = DemSystem.load("bed.npz")

Particles are kept in cell order; ``ids`` maps the current order to the ids given at creation
(``positions_by_id()`` returns them in the original order).
"""
from __future__ import annotations

import logging
import math
import time
from dataclasses import asdict
from pathlib import Path

import numba
import numpy as np

from sandswim_core.errors import UserError

from . import kernels as K
from . import team
from .params import DemParams

log = logging.getLogger(__name__)

#: Partners per particle the list build reserves at first; grown automatically if exceeded.
INITIAL_MAX_NEIGHBOURS = 8
#: Saved-bed formats: 2 stores the list in compressed rows; 1 (padded rows) is still read.
BED_FORMAT = "sandswim-dem-2"
_BED_FORMATS = ("sandswim-dem-1", BED_FORMAT)
#: Below this many particles the default is one thread.
SERIAL_BELOW = 4000
#: Force-loop chunks per thread. The thread team (team.py) gives each thread a fixed share;
#: numba's pool (``persistent_threads = False``) hands them out dynamically.
CHUNKS_PER_THREAD = 2


class BedFileError(UserError):
    """A saved bed (.npz) is missing, damaged or of another format."""


class Body:
    """A rigid body touching the particles: a cuboid (robot segment, drag block), a sphere
    (impact ball) or a cylinder (robot joint; axis along the body's local z).

    Pose and velocities are in the container frame: ``centre`` (m), ``rot`` (3x3, columns =
    body axes), ``velocity`` (m/s), ``omega`` (rad/s). A ``free`` body moves under the contact
    force and gravity (translation only, e.g. the impact ball); otherwise it follows the
    velocities set by the caller (prescribed motion, e.g. the robot chain or a drag test).
    """

    def __init__(self, shape: str, size, centre, rot=None, velocity=(0, 0, 0), omega=(0, 0, 0),
                 free: bool = False, mass: float = 0.0, name: str = ""):
        if shape not in SHAPES:
            raise ValueError(f"body shape {shape!r}: must be 'box', 'sphere' or 'cylinder'")
        self.shape = shape
        size = np.atleast_1d(np.asarray(size, float))
        #: box (size = x, y, z lengths): half extents (3,) m; sphere (size = radius): (radius, 0, 0);
        #: cylinder (size = radius, length): (radius, radius, length / 2)
        if shape == "box":
            self.half = 0.5 * size
        elif shape == "sphere":
            self.half = np.array([size[0], 0.0, 0.0])
        else:
            self.half = np.array([size[0], size[0], 0.5 * size[1]])
        self.centre = np.asarray(centre, float).copy()
        self.rot = np.eye(3) if rot is None else np.asarray(rot, float).copy()
        self.velocity = np.asarray(velocity, float).copy()
        self.omega = np.asarray(omega, float).copy()
        self.free = bool(free)
        self.mass = float(mass)
        self.name = name
        if self.free and self.mass <= 0:
            raise ValueError("a free body needs a positive mass")

    @property
    def reach(self) -> float:
        """Bounding-sphere radius (m) about the centre."""
        if self.shape == "sphere":
            return float(self.half[0])
        if self.shape == "cylinder":
            return float(math.hypot(self.half[0], self.half[2]))
        return float(np.linalg.norm(self.half))


#: body shape name -> kernel code
SHAPES = {"box": K.SHAPE_BOX, "sphere": K.SHAPE_SPHERE, "cylinder": K.SHAPE_CYLINDER}
_SHAPE_NAMES = {v: k for k, v in SHAPES.items()}


def _body_size(shape: str, half) -> list[float]:
    if shape == "box":
        return list(2 * np.asarray(half))
    if shape == "sphere":
        return [float(half[0])]
    return [float(half[0]), float(2 * half[2])]


class DemSystem:
    """Soft-sphere DEM of spheres in a box (floor + 4 side walls, open top) plus rigid bodies."""

    def __init__(self, positions, radii, params: DemParams | None = None, velocities=None,
                 bodies: list[Body] | None = None, walls: bool = True, threads: int | None = None,
                 check_dt: bool = True, chunks: int | None = None):
        self.params = params or DemParams()
        if check_dt:
            self.params.check_time_step()
        x = np.ascontiguousarray(positions, float)
        if x.ndim != 2 or x.shape[1] != 3:
            raise ValueError("positions must be an (N, 3) array")
        n = len(x)
        # small systems run on one thread: the per-step cost of waking threads would dominate
        self.threads = int(threads or (numba.config.NUMBA_NUM_THREADS if n >= SERIAL_BELOW else 1))
        numba.set_num_threads(self.threads)
        #: force-loop chunks (at most; fewer for tiny systems): ``chunks`` or CHUNKS_PER_THREAD
        #: per thread (one for a single thread)
        self.nchunks = int(chunks or (1 if self.threads == 1 else CHUNKS_PER_THREAD * self.threads))
        #: step with a persistent thread team (team.py) rather than numba's thread pool; both
        #: give the same numbers, the team is faster (False: compare them)
        self.persistent_threads = True
        self.x = x.copy()
        self.v = np.zeros((n, 3)) if velocities is None else np.ascontiguousarray(velocities, float).copy()
        self.w = np.zeros((n, 3))
        self.rad = np.ascontiguousarray(radii, float).copy()
        p = self.params
        mass = p.density * 4.0 / 3.0 * math.pi * self.rad ** 3
        self.inv_m = 1.0 / mass
        self.inv_i = 1.0 / (0.4 * mass * self.rad ** 2)
        self.ids = np.arange(n, dtype=np.int64)
        self.whist = np.zeros((n, 6, 3))
        self.x_ref = self.x.copy()
        self._clear_lists()
        self._resize_particle_buffers()
        lx, ly = p.container
        self.wall_lo = np.array([0.0, 0.0, 0.0])
        self.wall_hi = np.array([lx, ly, 1e9])
        self.wall_on = np.array([walls, walls, walls, walls, walls, False])
        self.wall_force_sum = np.zeros(6)
        self.time = 0.0
        self.steps = 0
        self.rebuilds = 0
        self.bodies: list[Body] = []
        self.set_bodies(bodies or [])
        self.rebuild()

    # ------------------------------------------------------------------ bodies
    def set_bodies(self, bodies: list[Body]) -> None:
        """(Re)create the body arrays the kernels use from the Body objects."""
        self.bodies = list(bodies)
        nb = len(self.bodies)
        n = len(self.x)
        self.bshape = np.array([SHAPES[b.shape] for b in self.bodies], np.int64)
        self.bhalf = np.array([b.half for b in self.bodies], float).reshape(nb, 3)
        self.brot = np.array([b.rot for b in self.bodies], float).reshape(nb, 3, 3)
        self.bcen = np.array([b.centre for b in self.bodies], float).reshape(nb, 3)
        self.bvel = np.array([b.velocity for b in self.bodies], float).reshape(nb, 3)
        self.bomega = np.array([b.omega for b in self.bodies], float).reshape(nb, 3)
        self.bfree = np.array([b.free for b in self.bodies], np.bool_)
        self.bmass = np.array([max(b.mass, 1e-30) for b in self.bodies], float)
        self.breach = np.array([b.reach for b in self.bodies], float)
        self.bdisp = np.zeros(nb)
        self.bhist = np.zeros((n, max(nb, 1), 3))
        self.bforce = np.zeros((nb, 6))
        self.bforce_sum = np.zeros((nb, 6))
        self.bforce_chunks = np.zeros((self.threads, max(nb, 1), 6))
        self.cand = np.zeros(1024, np.int64)
        self.cand_body = np.zeros(1024, np.int64)
        self.cand_f = np.zeros((1024, 6))
        self.ncand = 0
        self._build_candidates()

    def _build_candidates(self) -> None:
        if len(self.bodies) == 0:
            return
        margin = 2.0 * self.params.skin  # see kernels.advance: valid while a body moves < 1 skin
        while True:
            m = K.body_candidates(self.x, self.rad, self.bcen, self.breach, margin,
                                  self.cand, self.cand_body)
            if m >= 0:
                break
            size = 2 * len(self.cand)
            self.cand = np.zeros(size, np.int64)
            self.cand_body = np.zeros(size, np.int64)
            self.cand_f = np.zeros((size, 6))
        self.ncand = int(m)
        self.bdisp[:] = 0.0

    # ------------------------------------------------------------------ neighbour list
    def _clear_lists(self) -> None:
        """An empty neighbour list (no contact history) for the current particles."""
        n = len(self.x)
        #: half list in compressed rows: entries nstart[i]..nstart[i+1]-1 are i's partners
        #: pj[e] > i (pi[e] = i); hist[e] is the pair's tangential spring (m)
        self.nstart = np.zeros(n + 1, np.int64)
        self.pi = np.zeros(0, np.int32)
        self.pj = np.zeros(0, np.int32)
        self.hist = np.zeros((0, self.params.history_width))
        self._list_width = INITIAL_MAX_NEIGHBOURS

    def rebuild(self) -> None:
        """Re-sort the particles in cell order and rebuild the half neighbour list (keeps history)."""
        p = self.params
        if len(self.x):
            lo, hi, rmax = K.bounds(self.x, self.rad)
            lo, hi = lo - 1e-9, hi + 1e-9
        else:
            lo, hi, rmax = np.zeros(3), np.ones(3), p.diameter / 2
        cell = 2.0 * rmax + p.skin
        dims = np.maximum(1, np.floor((hi - lo) / cell).astype(np.int64))
        # cap the grid so that a few escaped particles cannot make it huge
        while dims.prod() > 8 * max(len(self.x), 1) + 64:
            cell *= 1.25
            dims = np.maximum(1, np.floor((hi - lo) / cell).astype(np.int64))
        # cell order with the longest axis slowest: a particle's half-list partners then lie
        # within one thin slab of cells after it (short force-loop halos, good locality)
        fast, mid, slow = np.argsort(dims, kind="stable")
        cstride = np.zeros(3, np.int64)
        cstride[fast], cstride[mid], cstride[slow] = 1, dims[fast], dims[fast] * dims[mid]
        order, cell_start = K.cell_sort(self.x, lo, cell, dims, cstride)
        inv_order = np.empty_like(order)
        inv_order[order] = np.arange(len(order))
        old_nstart, old_pj, old_hist = self.nstart, self.pj, self.hist
        n = len(self.x)
        for name in ("x", "v", "w", "rad", "inv_m", "inv_i", "ids", "whist", "bhist"):
            a = np.ascontiguousarray(getattr(self, name))
            if n and a.size:
                setattr(self, name, K.take_rows(a.reshape(n, -1), order).reshape(a.shape))
        width = self._list_width
        while True:  # the cell search fills padded rows, then they are compressed
            nbr = np.zeros((len(self.x), width), np.int32)
            nn = np.zeros(len(self.x), np.int32)
            most = K.build_half_list(self.x, self.rad, lo, cell, dims, cstride, cell_start, p.skin,
                                     nbr, nn)
            if most <= width:
                break
            width = int(most + 4)
        self._list_width = width
        nstart, pi, pj = K.compress_list(nbr, nn)
        hist = np.zeros((len(pj), self.params.history_width))
        K.transfer_history(order, inv_order, nstart, pj, hist, old_nstart, old_pj, old_hist)
        self.nstart, self.pi, self.pj, self.hist = nstart, pi, pj, hist
        self._chunk_layout()
        self.x_ref = self.x.copy()
        self.rebuilds += 1
        self._build_candidates()

    def _resize_particle_buffers(self) -> None:
        """(Re)allocate the per-particle force arrays after the particle count changed."""
        n = len(self.x)
        self.f = np.zeros((n, 3))
        self.t = np.zeros((n, 3))
        self.cb = np.array([0, n], np.int64)
        self.eb = np.zeros(2, np.int64)
        self.hoff = np.zeros(2, np.int64)
        self.hf = np.zeros((0, 3))
        self.ht = np.zeros((0, 3))
        self._per_chunk_buffers(self.nchunks)

    def _per_chunk_buffers(self, nchunks: int) -> None:
        """(Re)allocate what each force-loop chunk owns: its largest displacement, its wall
        forces and its batch scratch (see :func:`.kernels.pair_forces`)."""
        self.max_disp2 = np.zeros(nchunks)
        self.wall_force = np.zeros((nchunks, 6))
        # rows for the contact-law variants too (the default law uses the first NIN / NOUT)
        self.scratch_in = np.zeros((nchunks, K.NIN_LAW * K.BATCH))
        self.scratch_out = np.zeros((nchunks, K.NOUT_LAW * K.BATCH))

    def _chunk_layout(self) -> None:
        """Force-loop chunks of the new list and their halos (see :mod:`.kernels`)."""
        n = len(self.x)
        nchunks = max(1, min(self.nchunks, n // 64))
        if self.f.shape[0] != n:
            self._resize_particle_buffers()
        self.cb, self.eb, self.hoff = K.chunk_layout(self.nstart, self.pj, nchunks)
        size = int(self.hoff[-1])
        if self.hf.shape[0] < size:  # halos are all zero between steps
            self.hf = np.zeros((size, 3))
            self.ht = np.zeros((size, 3))
        if self.max_disp2.shape[0] != nchunks:
            self._per_chunk_buffers(nchunks)

    # ------------------------------------------------------------------ stepping
    def run(self, steps: int, progress: bool = False, trace: np.ndarray | None = None,
            desc: str = "DEM") -> None:
        """Advance ``steps`` time steps of ``params.dt``.

        ``trace``: optional array (steps, n_bodies, 6) that receives each step's body forces
        and torques (N, N m). ``progress``: show a tqdm bar.
        """
        p = self.params
        bar = None
        if progress:
            from tqdm import tqdm
            bar = tqdm(total=steps, desc=desc, unit="step", smoothing=0.1)
        done = 0
        empty_trace = np.zeros((0, max(len(self.bodies), 1), 6))
        numba.set_num_threads(self.threads)
        self._run_loop(steps, bar, trace, empty_trace)
        if bar is not None:
            bar.close()
        if not np.isfinite(self.x).all():
            raise FloatingPointError("DEM state became non-finite (time step too long?)")

    def _run_loop(self, steps, bar, trace, empty_trace) -> None:
        p = self.params
        done = 0
        while done < steps:
            chunk = steps - done
            if bar is not None:
                chunk = min(chunk, 500)
            tr = empty_trace if trace is None else trace[done:]
            # hand the force-loop chunks to the threads one at a time (dynamic load balance;
            # only here: the rebuild's loops over particles want the default static split)
            old_chunksize = numba.set_parallel_chunksize(1)
            try:
                n_done, reason = self._advance(chunk, tr)
            finally:
                numba.set_parallel_chunksize(old_chunksize)
            done += n_done
            self.steps += n_done
            self.time += n_done * p.dt
            if bar is not None:
                bar.update(n_done)
            if reason == 1:
                self.rebuild()
            elif reason == 2:
                self._build_candidates()
            if not np.isfinite(self.x[:8]).all():
                raise FloatingPointError("DEM state became non-finite (time step too long?)")

    def _fit_history(self) -> None:
        """Give every contact the history the law needs (``params.history_width`` floats:
        the rolling spring of epsd added or dropped), keeping what is there. The parameters
        may change between runs (``system.params = ...``), so this runs before each advance."""
        width = self.params.history_width
        for name in ("hist", "whist", "bhist"):
            a = getattr(self, name)
            if a.shape[-1] != width:
                b = np.zeros(a.shape[:-1] + (width,))
                q = min(width, a.shape[-1])
                b[..., :q] = a[..., :q]
                setattr(self, name, b)

    def _advance(self, chunk: int, tr: np.ndarray):
        p = self.params
        self._fit_history()
        args = (
            self.x, self.v, self.w, self.rad, self.inv_m, self.inv_i, self.x_ref,
            self.pi, self.pj, self.hist, self.f, self.t, self.hf, self.ht, self.cb,
            self.eb, self.hoff, self.scratch_in, self.scratch_out, self.whist,
            self.wall_lo, self.wall_hi, self.wall_on, self.wall_force, self.wall_force_sum,
            self.bshape, self.bhalf, self.brot, self.bcen, self.bvel, self.bomega,
            self.bfree, self.bmass, self.breach, self.bdisp,
            self.cand, self.cand_body, self.ncand, self.cand_f, self.bhist,
            self.bforce_chunks, self.bforce, self.bforce_sum, tr, p.gravity, p.k, p.G_n, p.kt,
            p.G_t, p.mu_pp, p.mu_pb, p.mu_pw, p.dt, p.skin, self.max_disp2, p.law_code,
            p.law_params)
        if (self.persistent_threads and team.usable(self.threads)
                and self.bforce_chunks.shape[0] == self.threads):
            # a persistent thread team: no thread-pool launch per phase (team.py)
            return team.shared(self.threads).advance(chunk, *args)
        return K.advance(chunk, *args)

    # ------------------------------------------------------------------ diagnostics
    @property
    def n(self) -> int:
        return len(self.x)

    @property
    def mass(self) -> np.ndarray:
        return 1.0 / self.inv_m

    def kinetic_energy(self) -> float:
        """Translational + rotational kinetic energy (J)."""
        return float(0.5 * (self.mass * (self.v ** 2).sum(1)).sum()
                     + 0.5 * ((1.0 / self.inv_i) * (self.w ** 2).sum(1)).sum())

    def positions_by_id(self) -> np.ndarray:
        """Positions (N, 3) in the order the particles were given at creation."""
        out = np.empty_like(self.x)
        out[self.ids] = self.x
        return out

    def surface_height(self, quantile: float = 0.99) -> float:
        """Height (m) of the bed surface: top of the ``quantile`` highest sphere."""
        return float(np.quantile(self.x[:, 2] + self.rad, quantile))

    # ------------------------------------------------------------------ persistence
    def save(self, path: str | Path, **extra) -> None:
        """Save the full state (particles, history, bodies, parameters) to a .npz file."""
        b = self.bodies
        np.savez_compressed(
            path, format=BED_FORMAT, x=self.x, v=self.v, w=self.w, rad=self.rad,
            ids=self.ids, whist=self.whist, time=self.time, steps=self.steps,
            nstart=self.nstart, pj=self.pj, hist=self.hist, bhist=self.bhist,
            params=np.array(repr(asdict(self.params))), wall_on=self.wall_on,
            n_bodies=len(b), bshape=self.bshape, bhalf=self.bhalf, brot=self.brot,
            bcen=self.bcen, bvel=self.bvel, bomega=self.bomega, bfree=self.bfree,
            bmass=self.bmass, bnames=np.array([bb.name for bb in b] or [""]),
            **{f"extra_{k}": np.asarray(v) for k, v in extra.items()})

    @classmethod
    def load(cls, path: str | Path, params: DemParams | None = None, bodies=None,
             threads: int | None = None, chunks: int | None = None) -> "DemSystem":
        """Reload a state saved with :meth:`save`, contact history included."""
        path = Path(path)
        if not path.is_file():
            raise BedFileError(f"bed file {path} does not exist")
        try:
            d = np.load(path, allow_pickle=False)
            fmt = str(d["format"])
            if fmt not in _BED_FORMATS:
                raise BedFileError(f"{path}: not a sandswim DEM bed (format {d['format']})")
            if params is None:
                import ast
                raw = ast.literal_eval(str(d["params"]))
                raw["size_ratios"] = tuple(raw["size_ratios"])
                raw["container"] = tuple(raw["container"])
                params = DemParams(**raw)
            x, v, w, rad, ids = d["x"], d["v"], d["w"], d["rad"], d["ids"]
            wall_on = d["wall_on"]
            nb = int(d["n_bodies"])
            saved_bodies = []
            names = d["bnames"]
            for i in range(nb):
                shape = _SHAPE_NAMES[int(d["bshape"][i])]
                size = _body_size(shape, d["bhalf"][i])
                saved_bodies.append(Body(shape, size, d["bcen"][i], d["brot"][i], d["bvel"][i],
                                         d["bomega"][i], bool(d["bfree"][i]),
                                         float(d["bmass"][i]) if d["bfree"][i] else 0.0,
                                         str(names[i])))
            whist = d["whist"]
            saved_lists = None
            if fmt == BED_FORMAT:
                saved_lists = (d["nstart"], d["pj"], d["hist"], d["bhist"])
            elif "nbr" in d.files:  # format 1: padded rows
                s_nstart, _, s_pj = K.compress_list(d["nbr"].astype(np.int32),
                                                     d["nn"].astype(np.int32))
                s_hist = d["hist"][np.arange(d["nbr"].shape[1])[None, :] < d["nn"][:, None]]
                saved_lists = (s_nstart, s_pj, s_hist, d["bhist"])
            t, steps = float(d["time"]), int(d["steps"])
            extra = {k[6:]: d[k] for k in d.files if k.startswith("extra_")}
        except BedFileError:
            raise
        except Exception as exc:  # zipfile/KeyError/ValueError: a damaged or foreign file
            raise BedFileError(f"{path}: cannot read DEM bed ({type(exc).__name__}: {exc})") from None
        sys_ = cls(x, rad, params, velocities=v, bodies=saved_bodies if bodies is None else bodies,
                   threads=threads, chunks=chunks)
        sys_.wall_on[:] = wall_on
        # restore per-particle state in the new (re-sorted) order
        order_ids = sys_.ids  # after the constructor's rebuild: ids index the given arrays
        sys_.w = np.ascontiguousarray(w[order_ids])
        sys_.whist = np.ascontiguousarray(whist[order_ids])
        if saved_lists is not None:  # contact history: exact resume
            s_nstart, s_pj, s_hist, s_bhist = saved_lists
            inv = np.empty_like(order_ids)
            inv[order_ids] = np.arange(len(order_ids))
            K.transfer_history(order_ids, inv, sys_.nstart, sys_.pj, sys_.hist,
                               s_nstart.astype(np.int64), s_pj.astype(np.int32),
                               np.ascontiguousarray(s_hist, float))
            if s_bhist.shape[1] == sys_.bhist.shape[1]:
                sys_.bhist = np.ascontiguousarray(s_bhist[order_ids])
        sys_.ids = np.ascontiguousarray(ids[order_ids])
        sys_.time, sys_.steps = t, steps
        sys_.extra = extra
        return sys_
