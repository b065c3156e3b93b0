"""Numba kernels of the DEM engine (no Python objects; called by :mod:`sim_node.dem.engine`).

Layout: particle arrays are C-contiguous ``(N, 3)`` float64 in *cell order* (re-sorted at each
neighbour-list rebuild, so that neighbours sit close in memory). The neighbour list is a *half*
list in compressed rows: the partners ``j > i`` within ``r_i + r_j + skin`` of particle ``i`` are
entries ``e = nstart[i] .. nstart[i+1]-1`` with ``pi[e] = i``, ``pj[e] = j``; ``hist[e]`` is the
tangential spring of that pair (the contact history).

Race-free parallel force loop: the particles are split into ``nchunks`` contiguous chunks
(several per thread: fixed shares in the thread team of :mod:`.team`, handed out as threads come
free on the ``prange`` path of :func:`advance`); chunk ``c`` =
particles ``cb[c] .. cb[c+1]-1`` = list entries ``eb[c] .. eb[c+1]-1`` adds both sides of its
pairs into the shared force arrays ``f``/``t`` for partners inside its own range and into its
private *halo* ``hf``/``ht`` (rows ``hoff[c] .. hoff[c+1]-1`` for particles ``cb[c+1] ..``) for
partners beyond it (in cell order the partners of a half list follow within about one slab of
cells). The integrator adds the halos into the particles they belong to (and clears them) in the
same pass that moves the particles.

Why the force loop is batched: the contact law (three square roots, two divisions, ~150 flops)
vectorises (4 pairs per AVX2 instruction) only as a flat loop over contiguous arrays with no
branches, so each chunk gathers ``BATCH`` list entries into a small structure-of-arrays scratch
(in L1), evaluates the law for all of them at once (pairs that do not touch are masked, not
skipped) and scatters the forces and springs back. A flat loop over the entries also avoids the
mispredicted exits of the short per-particle loops and the touch/no-touch branch.

Sign conventions: for a pair, ``n = (x_i - x_j)/|x_i - x_j|`` points from j to i; ``v_n =
(v_i - v_j).n`` is the separation rate (negative while approaching), so the contract's law
``F_n = k*delta^1.5 - G_n*v_n*delta^0.5`` pushes i along +n.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

# Body shapes (moving rigid bodies that touch particles: robot segments, impact ball, drag block)
SHAPE_BOX = 0
SHAPE_SPHERE = 1
SHAPE_CYLINDER = 2  # axis along the body's local z; half = (radius, radius, half height)


@njit(cache=True, fastmath=True, inline="always")
def _tangential(hx, hy, hz, vtx, vty, vtz, nx, ny, nz, sd, fn, kt, gt, mu, dt):
    """Update one tangential spring and return (ftx, fty, ftz, hx, hy, hz).

    The spring ``h`` is rotated into the current tangent plane, advanced by ``v_t*dt`` and, when
    the force would exceed Coulomb's ``mu*F_n``, shortened so that it gives exactly the limit
    (sliding). Branch-free, so that it vectorises inside :func:`_contact_batch`.
    """
    hn = hx * nx + hy * ny + hz * nz
    hx = hx - hn * nx + vtx * dt
    hy = hy - hn * ny + vty * dt
    hz = hz - hn * nz + vtz * dt
    ktd = kt * sd
    gtd = gt * sd
    ftx = -ktd * hx - gtd * vtx
    fty = -ktd * hy - gtd * vty
    ftz = -ktd * hz - gtd * vtz
    ft2 = ftx * ftx + fty * fty + ftz * ftz
    fmax = mu * fn
    scale = fmax / math.sqrt(max(ft2, 1e-300)) if ft2 > fmax * fmax else 1.0
    # sliding: the spring that gives exactly the limit, -(F_t + G_t sqrt(d) v_t) /
    # (k_t sqrt(d)) = scale h + (scale - 1) (G_t / k_t) v_t (sqrt(delta) cancels)
    c1 = (scale - 1.0) * (gt / kt if kt > 0.0 else 0.0)
    return (scale * ftx, scale * fty, scale * ftz,
            scale * hx + c1 * vtx, scale * hy + c1 * vty, scale * hz + c1 * vtz)


#: List entries per batch of the force loop: inputs (NIN rows) and outputs (NOUT rows) of one
#: batch take 15 KB, which stays in L1 (64 and 32 are equally fast here, 128 is slower).
BATCH = 64
#: Scratch rows per batch: inputs dx, dy, dz, v_r (3), w_i (3), w_j (3), r_i, r_j, spring (3);
#: outputs spring (3), F (3), a_i (n x F_t) (3), a_j (n x F_t) (3).
NIN = 17
NOUT = 12


@njit(cache=True, fastmath=True, error_model="numpy")
def _contact_batch(m, inp, out, k, gn, kt, gt, mu, dt):
    """Contact law for ``m`` gathered list entries (rows of ``BATCH`` in ``inp`` and ``out``).

    One flat, branch-free loop so that it vectorises: entries that do not touch are computed
    with the overlap clamped at 0 and masked (no force, spring forgotten). The rows are offsets
    of one 1-D array by the compile-time ``BATCH`` (separate arrays, or a 2-D array with a
    runtime stride, need more aliasing checks than the vectoriser makes and stay scalar). Kept
    out of line (not inlined) for the same reason: inside the parallel loop it stays scalar.
    """
    for e in range(m):
        dx = inp[0 * BATCH + e]
        dy = inp[1 * BATCH + e]
        dz = inp[2 * BATCH + e]
        ri = inp[12 * BATCH + e]
        rj = inp[13 * BATCH + e]
        r2 = dx * dx + dy * dy + dz * dz
        rs = ri + rj
        keep = 1.0 if r2 < rs * rs else 0.0
        r = math.sqrt(r2)
        invr = 1.0 / r
        nx = dx * invr
        ny = dy * invr
        nz = dz * invr
        delta = max(rs - r, 0.0)
        sd = math.sqrt(delta)
        vx = inp[3 * BATCH + e]
        vy = inp[4 * BATCH + e]
        vz = inp[5 * BATCH + e]
        vn = vx * nx + vy * ny + vz * nz
        fn = max(sd * (k * delta - gn * vn), 0.0) * keep
        # contact point in the middle of the overlap: lever arms a_i = r_i - delta/2,
        # a_j = r_j - delta/2 (a_i + a_j = |x_i - x_j|: angular momentum is conserved);
        # contact-point velocity v_c = v_r - (a_i w_i + a_j w_j) x n
        ai = ri - 0.5 * delta
        aj = rj - 0.5 * delta
        wsx = ai * inp[6 * BATCH + e] + aj * inp[9 * BATCH + e]
        wsy = ai * inp[7 * BATCH + e] + aj * inp[10 * BATCH + e]
        wsz = ai * inp[8 * BATCH + e] + aj * inp[11 * BATCH + e]
        vtx = vx - (wsy * nz - wsz * ny) - vn * nx
        vty = vy - (wsz * nx - wsx * nz) - vn * ny
        vtz = vz - (wsx * ny - wsy * nx) - vn * nz
        ftx, fty, ftz, hx, hy, hz = _tangential(
            inp[14 * BATCH + e], inp[15 * BATCH + e], inp[16 * BATCH + e], vtx, vty, vtz,
            nx, ny, nz, sd, fn, kt, gt, mu, dt)
        out[0 * BATCH + e] = hx * keep  # apart: the spring is forgotten
        out[1 * BATCH + e] = hy * keep
        out[2 * BATCH + e] = hz * keep
        out[3 * BATCH + e] = fn * nx + ftx
        out[4 * BATCH + e] = fn * ny + fty
        out[5 * BATCH + e] = fn * nz + ftz
        # torques: contact point at -a_i n from i and +a_j n from j
        cx = ny * ftz - nz * fty
        cy = nz * ftx - nx * ftz
        cz = nx * fty - ny * ftx
        out[6 * BATCH + e] = ai * cx
        out[7 * BATCH + e] = ai * cy
        out[8 * BATCH + e] = ai * cz
        out[9 * BATCH + e] = aj * cx
        out[10 * BATCH + e] = aj * cy
        out[11 * BATCH + e] = aj * cz


# --------------------------------------------------------------------------------------------
# Contact-law variants (CONTRACT §9; params.py's docstring): only ``law != 0`` runs them. The
# default law keeps its own kernels above untouched, so its numbers are bit for bit those of
# the engine before the variants existed, and the variants cost it one branch per batch.
# --------------------------------------------------------------------------------------------
#: ``law`` codes: tangential index + 2 * rolling index (DemParams.law_code)
TANG_SLIDING = 1
ROLL_CDT = 1
ROLL_EPSD = 2
#: rows of the variants' batch scratch: the NIN / NOUT above, plus the rolling spring (3) in,
#: the rolling torque on i (3) and the rolling spring (3) out
NIN_LAW = NIN + 3
NOUT_LAW = NOUT + 6
#: 4 pi / 3 (sphere volume per r^3)
_VOL = 4.0 * math.pi / 3.0


@njit(cache=True, fastmath=True, inline="always")
def _sliding(vtx, vty, vtz, fn, mu, v0, inv_mt, dt):
    """The seed group's ``F_t = -mu F_n tanh(|v_t|/v_s) v_t/|v_t|`` (N).

    ``v_s = max(v0, mu F_n dt inv_mt)``: below ``v_s`` the law is a viscous one of slope
    ``mu F_n / v_s``, which never removes more than the whole slip in one step (``inv_mt``:
    inverse tangential mass of the contact, 1/kg)."""
    s = math.sqrt(vtx * vtx + vty * vty + vtz * vtz)
    fmax = mu * fn
    vs = max(v0, fmax * dt * inv_mt)
    c = fmax * math.tanh(s / vs) / max(s, 1e-300)
    return -c * vtx, -c * vty, -c * vtz


@njit(cache=True, fastmath=True, inline="always")
def _rolling(roll, mx, my, mz, wrx, wry, wrz, nx, ny, nz, sd, fn, k, mu_r, reff, w0, inv_ir, dt):
    """Rolling-resistance torque (N m) on i and its new spring (epsd): returns
    (Mx, My, Mz, mx, my, mz). ``w_r`` relative rotation rate (rad/s), normal part removed here;
    ``inv_ir`` inverse rotational inertia of the relative rolling (1/(kg m^2))."""
    wn = wrx * nx + wry * ny + wrz * nz
    wrx -= wn * nx
    wry -= wn * ny
    wrz -= wn * nz
    mmax = mu_r * reff * fn
    if roll == ROLL_CDT:
        s = math.sqrt(wrx * wrx + wry * wry + wrz * wrz)
        ws = max(w0, mmax * dt * inv_ir)
        c = mmax * math.tanh(s / ws) / max(s, 1e-300)
        return -c * wrx, -c * wry, -c * wrz, 0.0, 0.0, 0.0
    # epsd: the spring rotated into the tangent plane, loaded by the rolling, plastic at mmax
    mn = mx * nx + my * ny + mz * nz
    kr = 2.25 * 1.5 * k * sd * mu_r * mu_r * reff * reff
    mx = mx - mn * nx - kr * wrx * dt
    my = my - mn * ny - kr * wry * dt
    mz = mz - mn * nz - kr * wrz * dt
    m2 = mx * mx + my * my + mz * mz
    scale = mmax / math.sqrt(max(m2, 1e-300)) if m2 > mmax * mmax else 1.0
    mx *= scale
    my *= scale
    mz *= scale
    return mx, my, mz, mx, my, mz


@njit(cache=True, fastmath=True, error_model="numpy")
def _contact_batch_law(m, inp, out, k, gn, kt, gt, mu, dt, law, lawp):
    """:func:`_contact_batch` with a contact-law variant (``law`` != 0; ``lawp`` =
    [slip_v0, roll_w0, mu_r, density]). Rows as there, plus input 17-19 the rolling spring,
    output 12-14 the rolling torque on i (j gets minus it) and 15-17 the rolling spring."""
    tang = law % 2
    roll = law // 2
    v0 = lawp[0]
    w0 = lawp[1]
    mu_r = lawp[2]
    rho = lawp[3]
    for e in range(m):
        dx = inp[0 * BATCH + e]
        dy = inp[1 * BATCH + e]
        dz = inp[2 * BATCH + e]
        ri = inp[12 * BATCH + e]
        rj = inp[13 * BATCH + e]
        r2 = dx * dx + dy * dy + dz * dz
        rs = ri + rj
        keep = 1.0 if r2 < rs * rs else 0.0
        r = math.sqrt(r2)
        invr = 1.0 / r
        nx = dx * invr
        ny = dy * invr
        nz = dz * invr
        delta = max(rs - r, 0.0)
        sd = math.sqrt(delta)
        vx = inp[3 * BATCH + e]
        vy = inp[4 * BATCH + e]
        vz = inp[5 * BATCH + e]
        vn = vx * nx + vy * ny + vz * nz
        fn = max(sd * (k * delta - gn * vn), 0.0) * keep
        ai = ri - 0.5 * delta
        aj = rj - 0.5 * delta
        wix = inp[6 * BATCH + e]
        wiy = inp[7 * BATCH + e]
        wiz = inp[8 * BATCH + e]
        wjx = inp[9 * BATCH + e]
        wjy = inp[10 * BATCH + e]
        wjz = inp[11 * BATCH + e]
        wsx = ai * wix + aj * wjx
        wsy = ai * wiy + aj * wjy
        wsz = ai * wiz + aj * wjz
        vtx = vx - (wsy * nz - wsz * ny) - vn * nx
        vty = vy - (wsz * nx - wsx * nz) - vn * ny
        vtz = vz - (wsx * ny - wsy * nx) - vn * nz
        inv_mi = 1.0 / (rho * _VOL * ri * ri * ri)
        inv_mj = 1.0 / (rho * _VOL * rj * rj * rj)
        if tang == TANG_SLIDING:
            # a tangential impulse changes the slip through both masses and both spins
            # (a^2 / I = 2.5 / m for a solid sphere)
            ftx, fty, ftz = _sliding(vtx, vty, vtz, fn, mu, v0, 3.5 * (inv_mi + inv_mj), dt)
            hx = 0.0
            hy = 0.0
            hz = 0.0
        else:
            ftx, fty, ftz, hx, hy, hz = _tangential(
                inp[14 * BATCH + e], inp[15 * BATCH + e], inp[16 * BATCH + e], vtx, vty, vtz,
                nx, ny, nz, sd, fn, kt, gt, mu, dt)
        if roll != 0:
            reff = ri * rj / rs
            inv_ir = 2.5 * (inv_mi / (ri * ri) + inv_mj / (rj * rj))
            mrx, mry, mrz, sx, sy, sz = _rolling(
                roll, inp[17 * BATCH + e], inp[18 * BATCH + e], inp[19 * BATCH + e],
                wix - wjx, wiy - wjy, wiz - wjz, nx, ny, nz, sd, fn, k, mu_r, reff, w0, inv_ir, dt)
        else:
            mrx = 0.0
            mry = 0.0
            mrz = 0.0
            sx = 0.0
            sy = 0.0
            sz = 0.0
        out[0 * BATCH + e] = hx * keep
        out[1 * BATCH + e] = hy * keep
        out[2 * BATCH + e] = hz * keep
        out[3 * BATCH + e] = fn * nx + ftx
        out[4 * BATCH + e] = fn * ny + fty
        out[5 * BATCH + e] = fn * nz + ftz
        cx = ny * ftz - nz * fty
        cy = nz * ftx - nx * ftz
        cz = nx * fty - ny * ftx
        out[6 * BATCH + e] = ai * cx
        out[7 * BATCH + e] = ai * cy
        out[8 * BATCH + e] = ai * cz
        out[9 * BATCH + e] = aj * cx
        out[10 * BATCH + e] = aj * cy
        out[11 * BATCH + e] = aj * cz
        out[12 * BATCH + e] = mrx * keep
        out[13 * BATCH + e] = mry * keep
        out[14 * BATCH + e] = mrz * keep
        out[15 * BATCH + e] = sx * keep
        out[16 * BATCH + e] = sy * keep
        out[17 * BATCH + e] = sz * keep


@njit(cache=True, fastmath=True, error_model="numpy", inline="always")
def _pair_chunk_law(c, x, v, w, rad, pi, pj, hist, f, t, hf, ht, cb, eb, hoff, k, gn, kt, gt, mu,
                    dt, scratch_in, scratch_out, law, lawp):
    """:func:`_pair_chunk` with a contact-law variant (``law`` != 0). ``hist`` has 6 columns
    for epsd (tangential spring, rolling spring), else 3."""
    hi = cb[c + 1]
    ho = hoff[c] - hi
    inp = scratch_in[c]
    out = scratch_out[c]
    epsd = hist.shape[1] > 3
    for e0 in range(eb[c], eb[c + 1], BATCH):
        m = min(BATCH, eb[c + 1] - e0)
        for q in range(m):
            e = e0 + q
            i = pi[e]
            j = pj[e]
            inp[0 * BATCH + q] = x[i, 0] - x[j, 0]
            inp[1 * BATCH + q] = x[i, 1] - x[j, 1]
            inp[2 * BATCH + q] = x[i, 2] - x[j, 2]
            inp[3 * BATCH + q] = v[i, 0] - v[j, 0]
            inp[4 * BATCH + q] = v[i, 1] - v[j, 1]
            inp[5 * BATCH + q] = v[i, 2] - v[j, 2]
            inp[6 * BATCH + q] = w[i, 0]
            inp[7 * BATCH + q] = w[i, 1]
            inp[8 * BATCH + q] = w[i, 2]
            inp[9 * BATCH + q] = w[j, 0]
            inp[10 * BATCH + q] = w[j, 1]
            inp[11 * BATCH + q] = w[j, 2]
            inp[12 * BATCH + q] = rad[i]
            inp[13 * BATCH + q] = rad[j]
            inp[14 * BATCH + q] = hist[e, 0]
            inp[15 * BATCH + q] = hist[e, 1]
            inp[16 * BATCH + q] = hist[e, 2]
            if epsd:
                inp[17 * BATCH + q] = hist[e, 3]
                inp[18 * BATCH + q] = hist[e, 4]
                inp[19 * BATCH + q] = hist[e, 5]
            else:
                inp[17 * BATCH + q] = 0.0
                inp[18 * BATCH + q] = 0.0
                inp[19 * BATCH + q] = 0.0
        _contact_batch_law(m, inp, out, k, gn, kt, gt, mu, dt, law, lawp)
        for q in range(m):
            e = e0 + q
            i = pi[e]
            j = pj[e]
            hist[e, 0] = out[0 * BATCH + q]
            hist[e, 1] = out[1 * BATCH + q]
            hist[e, 2] = out[2 * BATCH + q]
            if epsd:
                hist[e, 3] = out[15 * BATCH + q]
                hist[e, 4] = out[16 * BATCH + q]
                hist[e, 5] = out[17 * BATCH + q]
            fx = out[3 * BATCH + q]
            fy = out[4 * BATCH + q]
            fz = out[5 * BATCH + q]
            mrx = out[12 * BATCH + q]
            mry = out[13 * BATCH + q]
            mrz = out[14 * BATCH + q]
            f[i, 0] += fx
            f[i, 1] += fy
            f[i, 2] += fz
            t[i, 0] += mrx - out[6 * BATCH + q]
            t[i, 1] += mry - out[7 * BATCH + q]
            t[i, 2] += mrz - out[8 * BATCH + q]
            tjx = out[9 * BATCH + q] + mrx
            tjy = out[10 * BATCH + q] + mry
            tjz = out[11 * BATCH + q] + mrz
            if j < hi:
                _take_reaction(f, t, j, fx, fy, fz, tjx, tjy, tjz)
            else:
                _take_reaction(hf, ht, ho + j, fx, fy, fz, tjx, tjy, tjz)


@njit(cache=True, fastmath=True, inline="always")
def _surface_contact_law(i, slot, hist, vrx, vry, vrz, nx, ny, nz, delta, w, rad, k, gn, kt, gt,
                         mu, dt, law, lawp, obx, oby, obz):
    """:func:`_surface_contact` with a contact-law variant (``law`` != 0); ``ob`` is the
    surface's rotation rate (rad/s). Returns (F (3), torque on i (3), rolling torque (3)):
    the surface's reaction torque is minus the rolling torque plus the force's moment."""
    tang = law % 2
    roll = law // 2
    ri = rad[i]
    arm = ri - delta
    sd = math.sqrt(delta)
    vn = vrx * nx + vry * ny + vrz * nz
    fn = sd * (k * delta - gn * vn)
    if fn < 0.0:
        fn = 0.0
    wsx = arm * w[i, 0]
    wsy = arm * w[i, 1]
    wsz = arm * w[i, 2]
    vtx = vrx - (wsy * nz - wsz * ny) - vn * nx
    vty = vry - (wsz * nx - wsx * nz) - vn * ny
    vtz = vrz - (wsx * ny - wsy * nx) - vn * nz
    inv_mi = 1.0 / (lawp[3] * _VOL * ri * ri * ri)
    if tang == TANG_SLIDING:
        ftx, fty, ftz = _sliding(vtx, vty, vtz, fn, mu, lawp[0], 3.5 * inv_mi, dt)
    else:
        ftx, fty, ftz, hx, hy, hz = _tangential(
            hist[i, slot, 0], hist[i, slot, 1], hist[i, slot, 2], vtx, vty, vtz,
            nx, ny, nz, sd, fn, kt, gt, mu, dt)
        hist[i, slot, 0] = hx
        hist[i, slot, 1] = hy
        hist[i, slot, 2] = hz
    mrx = 0.0
    mry = 0.0
    mrz = 0.0
    if roll != 0:
        s0 = 0.0
        s1 = 0.0
        s2 = 0.0
        if roll == ROLL_EPSD:
            s0 = hist[i, slot, 3]
            s1 = hist[i, slot, 4]
            s2 = hist[i, slot, 5]
        mrx, mry, mrz, s0, s1, s2 = _rolling(
            roll, s0, s1, s2, w[i, 0] - obx, w[i, 1] - oby, w[i, 2] - obz, nx, ny, nz, sd, fn,
            k, lawp[2], ri, lawp[1], 2.5 * inv_mi / (ri * ri), dt)
        if roll == ROLL_EPSD:
            hist[i, slot, 3] = s0
            hist[i, slot, 4] = s1
            hist[i, slot, 5] = s2
    cx = ny * ftz - nz * fty
    cy = nz * ftx - nx * ftz
    cz = nx * fty - ny * ftx
    return (fn * nx + ftx, fn * ny + fty, fn * nz + ftz, mrx - arm * cx, mry - arm * cy,
            mrz - arm * cz, mrx, mry, mrz)


@njit(cache=True, fastmath=True, inline="always")
def _take_reaction(f, t, row, fx, fy, fz, tx, ty, tz):
    """Partner j's side of a pair: minus the force, minus its torque, into row ``row``."""
    f[row, 0] -= fx
    f[row, 1] -= fy
    f[row, 2] -= fz
    t[row, 0] -= tx
    t[row, 1] -= ty
    t[row, 2] -= tz


@njit(cache=True, fastmath=True, error_model="numpy", inline="always")
def _pair_chunk(c, x, v, w, rad, pi, pj, hist, f, t, hf, ht, cb, eb, hoff, k, gn, kt, gt, mu, dt,
                scratch_in, scratch_out, law, lawp):
    """Chunk ``c`` of :func:`pair_forces` (shared by the thread team of :mod:`.team`)."""
    if law != 0:
        _pair_chunk_law(c, x, v, w, rad, pi, pj, hist, f, t, hf, ht, cb, eb, hoff, k, gn, kt, gt,
                        mu, dt, scratch_in, scratch_out, law, lawp)
        return
    hi = cb[c + 1]
    ho = hoff[c] - hi  # halo row of partner j >= hi: ho + j
    inp = scratch_in[c]
    out = scratch_out[c]
    for e0 in range(eb[c], eb[c + 1], BATCH):
        m = min(BATCH, eb[c + 1] - e0)
        for q in range(m):
            e = e0 + q
            i = pi[e]
            j = pj[e]
            inp[0 * BATCH + q] = x[i, 0] - x[j, 0]
            inp[1 * BATCH + q] = x[i, 1] - x[j, 1]
            inp[2 * BATCH + q] = x[i, 2] - x[j, 2]
            inp[3 * BATCH + q] = v[i, 0] - v[j, 0]
            inp[4 * BATCH + q] = v[i, 1] - v[j, 1]
            inp[5 * BATCH + q] = v[i, 2] - v[j, 2]
            inp[6 * BATCH + q] = w[i, 0]
            inp[7 * BATCH + q] = w[i, 1]
            inp[8 * BATCH + q] = w[i, 2]
            inp[9 * BATCH + q] = w[j, 0]
            inp[10 * BATCH + q] = w[j, 1]
            inp[11 * BATCH + q] = w[j, 2]
            inp[12 * BATCH + q] = rad[i]
            inp[13 * BATCH + q] = rad[j]
            inp[14 * BATCH + q] = hist[e, 0]
            inp[15 * BATCH + q] = hist[e, 1]
            inp[16 * BATCH + q] = hist[e, 2]
        _contact_batch(m, inp, out, k, gn, kt, gt, mu, dt)
        for q in range(m):
            e = e0 + q
            i = pi[e]
            j = pj[e]
            hist[e, 0] = out[0 * BATCH + q]
            hist[e, 1] = out[1 * BATCH + q]
            hist[e, 2] = out[2 * BATCH + q]
            fx = out[3 * BATCH + q]
            fy = out[4 * BATCH + q]
            fz = out[5 * BATCH + q]
            f[i, 0] += fx
            f[i, 1] += fy
            f[i, 2] += fz
            t[i, 0] -= out[6 * BATCH + q]
            t[i, 1] -= out[7 * BATCH + q]
            t[i, 2] -= out[8 * BATCH + q]
            tjx = out[9 * BATCH + q]
            tjy = out[10 * BATCH + q]
            tjz = out[11 * BATCH + q]
            if j < hi:
                _take_reaction(f, t, j, fx, fy, fz, tjx, tjy, tjz)
            else:
                _take_reaction(hf, ht, ho + j, fx, fy, fz, tjx, tjy, tjz)


@njit(cache=True, fastmath=True, error_model="numpy", parallel=True)
def pair_forces(x, v, w, rad, pi, pj, hist, f, t, hf, ht, cb, eb, hoff, k, gn, kt, gt, mu, dt,
                scratch_in, scratch_out, law, lawp):
    """Particle-particle contact forces and torques into ``f``/``t`` and the chunks' halos.

    ``scratch_in`` (nchunks, NIN*BATCH) and ``scratch_out`` (nchunks, NOUT*BATCH): per-chunk
    batch buffers (contents do not matter); ``law``, ``lawp``: contact-law variant
    (DemParams.law_code, law_params; 0 = CONTRACT §9's law).
    """
    for c in prange(cb.shape[0] - 1):
        _pair_chunk(c, x, v, w, rad, pi, pj, hist, f, t, hf, ht, cb, eb, hoff, k, gn, kt, gt, mu,
                    dt, scratch_in, scratch_out, law, lawp)


@njit(cache=True)
def chunk_layout(nstart, pj, nchunks):
    """Chunk bounds: particles ``cb`` (nchunks+1), list entries ``eb`` (nchunks+1) and halo
    offsets ``hoff`` (nchunks+1) for a half list in compressed rows.

    Chunk c's halo covers particles ``cb[c+1] .. cb[c+1] + hoff[c+1]-hoff[c]-1``: those beyond
    the chunk that its pairs touch.
    """
    n = nstart.shape[0] - 1
    cb = np.empty(nchunks + 1, np.int64)
    eb = np.empty(nchunks + 1, np.int64)
    hoff = np.zeros(nchunks + 1, np.int64)
    for c in range(nchunks + 1):
        cb[c] = c * n // nchunks
        eb[c] = nstart[cb[c]]
    for c in range(nchunks):
        top = cb[c + 1] - 1
        for e in range(eb[c], eb[c + 1]):
            if pj[e] > top:
                top = pj[e]
        hoff[c + 1] = hoff[c] + (top + 1 - cb[c + 1])
    return cb, eb, hoff


@njit(cache=True, parallel=True)
def compress_list(nbr, nn):
    """Padded rows (``nbr[i, :nn[i]]``) -> compressed rows (nstart, pi, pj)."""
    n = nn.shape[0]
    nstart = np.zeros(n + 1, np.int64)
    for i in range(n):
        nstart[i + 1] = nstart[i] + nn[i]
    pi = np.empty(nstart[n], np.int32)
    pj = np.empty(nstart[n], np.int32)
    for i in prange(n):
        e0 = nstart[i]
        for s in range(nn[i]):
            pi[e0 + s] = i
            pj[e0 + s] = nbr[i, s]
    return nstart, pi, pj


@njit(cache=True, fastmath=True, inline="always")
def _surface_contact(i, slot, hist, vrx, vry, vrz, nx, ny, nz, delta, w, rad, k, gn, kt, gt, mu,
                     dt):
    """Force and torque (N, N m) on particle i from a surface it overlaps by ``delta`` (m): a
    wall or a body. ``n`` is the surface normal towards the particle, ``vr`` the particle's
    velocity relative to the surface at the contact point (m/s), ``hist[i, slot]`` the contact's
    tangential spring (updated). The contact point is on the surface: lever arm r_i - delta."""
    arm = rad[i] - delta
    sd = math.sqrt(delta)
    vn = vrx * nx + vry * ny + vrz * nz
    fn = sd * (k * delta - gn * vn)
    if fn < 0.0:
        fn = 0.0
    wsx = arm * w[i, 0]
    wsy = arm * w[i, 1]
    wsz = arm * w[i, 2]
    vtx = vrx - (wsy * nz - wsz * ny) - vn * nx
    vty = vry - (wsz * nx - wsx * nz) - vn * ny
    vtz = vrz - (wsx * ny - wsy * nx) - vn * nz
    ftx, fty, ftz, hx, hy, hz = _tangential(
        hist[i, slot, 0], hist[i, slot, 1], hist[i, slot, 2], vtx, vty, vtz,
        nx, ny, nz, sd, fn, kt, gt, mu, dt)
    hist[i, slot, 0] = hx
    hist[i, slot, 1] = hy
    hist[i, slot, 2] = hz
    cx = ny * ftz - nz * fty
    cy = nz * ftx - nx * ftz
    cz = nx * fty - ny * ftx
    return (fn * nx + ftx, fn * ny + fty, fn * nz + ftz, -arm * cx, -arm * cy, -arm * cz)


@njit(cache=True, fastmath=True)
def _wall_forces_law(lo, hi, x, v, w, rad, f, t, whist, wall_lo, wall_hi, wall_on, k, gn, kt, gt,
                     mu_w, dt, skin, law, lawp):
    """Wall contacts of particles ``lo .. hi-1`` under a contact-law variant, added into
    ``f``/``t``; returns the normal force on each of the 6 walls (N). As in
    :func:`_integrate_chunk`: only particles within a skin of a wall are checked, and the
    history of walls they left is cleared."""
    wfs = np.zeros(6)
    for i in range(lo, hi):
        ri = rad[i]
        band = ri + skin
        if not (x[i, 0] - wall_lo[0] < band or wall_hi[0] - x[i, 0] < band
                or x[i, 1] - wall_lo[1] < band or wall_hi[1] - x[i, 1] < band
                or x[i, 2] - wall_lo[2] < band or wall_hi[2] - x[i, 2] < band):
            continue
        for ax in range(3):
            for side in range(2):
                wl = 2 * ax + side
                if side == 0:
                    delta = ri - (x[i, ax] - wall_lo[ax])
                else:
                    delta = ri - (wall_hi[ax] - x[i, ax])
                if wall_on[wl] and delta > 0.0:
                    sgn = 1.0 if side == 0 else -1.0
                    nx = sgn if ax == 0 else 0.0
                    ny = sgn if ax == 1 else 0.0
                    nz = sgn if ax == 2 else 0.0
                    wfx, wfy, wfz, wtx, wty, wtz, _mx, _my, _mz = _surface_contact_law(
                        i, wl, whist, v[i, 0], v[i, 1], v[i, 2], nx, ny, nz, delta, w, rad, k,
                        gn, kt, gt, mu_w, dt, law, lawp, 0.0, 0.0, 0.0)
                    f[i, 0] += wfx
                    f[i, 1] += wfy
                    f[i, 2] += wfz
                    t[i, 0] += wtx
                    t[i, 1] += wty
                    t[i, 2] += wtz
                    wfs[wl] += wfx * nx + wfy * ny + wfz * nz
                else:
                    for q in range(whist.shape[2]):
                        whist[i, wl, q] = 0.0
    return wfs[0], wfs[1], wfs[2], wfs[3], wfs[4], wfs[5]


@njit(cache=True, fastmath=True, inline="always")
def _integrate_chunk(c, x, v, w, rad, inv_m, inv_i, x_ref, f, t, hf, ht, cb, hoff, whist, wall_lo,
                     wall_hi, wall_on, wall_force, g, k, gn, kt, gt, mu_w, dt, skin, max_disp2, law,
                     lawp):
    """Chunk ``c`` of :func:`integrate` (shared by the thread team of :mod:`.team`)."""
    lo = cb[c]
    hi = cb[c + 1]
    # halos of earlier chunks that reach into this one
    for c2 in range(c):
        h0 = cb[c2 + 1]
        a = max(lo, h0)
        b = min(hi, h0 + hoff[c2 + 1] - hoff[c2])
        base = hoff[c2] - h0
        for i in range(a, b):
            q = base + i
            f[i, 0] += hf[q, 0]
            f[i, 1] += hf[q, 1]
            f[i, 2] += hf[q, 2]
            t[i, 0] += ht[q, 0]
            t[i, 1] += ht[q, 1]
            t[i, 2] += ht[q, 2]
            hf[q, 0] = 0.0
            hf[q, 1] = 0.0
            hf[q, 2] = 0.0
            ht[q, 0] = 0.0
            ht[q, 1] = 0.0
            ht[q, 2] = 0.0
    dmax = 0.0
    wf0 = 0.0
    wf1 = 0.0
    wf2 = 0.0
    wf3 = 0.0
    wf4 = 0.0
    wf5 = 0.0
    if law != 0:
        # the variants' wall contacts in a pass of their own (in the loop below, even a
        # branch that is never taken changes how LLVM compiles the default law's walls, and
        # its numbers in the last bits)
        wf0, wf1, wf2, wf3, wf4, wf5 = _wall_forces_law(lo, hi, x, v, w, rad, f, t, whist,
                                                        wall_lo, wall_hi, wall_on, k, gn, kt,
                                                        gt, mu_w, dt, skin, law, lawp)
    for i in range(lo, hi):
        fx = f[i, 0]
        fy = f[i, 1]
        fz = f[i, 2]
        tx = t[i, 0]
        ty = t[i, 1]
        tz = t[i, 2]
        f[i, 0] = 0.0
        f[i, 1] = 0.0
        f[i, 2] = 0.0
        t[i, 0] = 0.0
        t[i, 1] = 0.0
        t[i, 2] = 0.0
        ri = rad[i]
        # walls: only particles within a skin of a wall do the full check (which also
        # clears the history of walls they left; they cannot cross the band in one step)
        band = ri + skin
        if law == 0 and (x[i, 0] - wall_lo[0] < band or wall_hi[0] - x[i, 0] < band
                or x[i, 1] - wall_lo[1] < band or wall_hi[1] - x[i, 1] < band
                or x[i, 2] - wall_lo[2] < band or wall_hi[2] - x[i, 2] < band):
            for ax in range(3):
                for side in range(2):
                    wl = 2 * ax + side
                    if side == 0:
                        delta = ri - (x[i, ax] - wall_lo[ax])
                    else:
                        delta = ri - (wall_hi[ax] - x[i, ax])
                    if wall_on[wl] and delta > 0.0:
                        nx = 0.0
                        ny = 0.0
                        nz = 0.0
                        sgn = 1.0 if side == 0 else -1.0
                        if ax == 0:
                            nx = sgn
                        elif ax == 1:
                            ny = sgn
                        else:
                            nz = sgn
                        wfx, wfy, wfz, wtx, wty, wtz = _surface_contact(
                            i, wl, whist, v[i, 0], v[i, 1], v[i, 2], nx, ny, nz, delta, w, rad,
                            k, gn, kt, gt, mu_w, dt)
                        fx += wfx
                        fy += wfy
                        fz += wfz
                        tx += wtx
                        ty += wty
                        tz += wtz
                        fnw = wfx * nx + wfy * ny + wfz * nz
                        if wl == 0:
                            wf0 += fnw
                        elif wl == 1:
                            wf1 += fnw
                        elif wl == 2:
                            wf2 += fnw
                        elif wl == 3:
                            wf3 += fnw
                        elif wl == 4:
                            wf4 += fnw
                        else:
                            wf5 += fnw
                    else:
                        whist[i, wl, 0] = 0.0
                        whist[i, wl, 1] = 0.0
                        whist[i, wl, 2] = 0.0
        im = inv_m[i]
        ii = inv_i[i]
        v[i, 0] += fx * im * dt
        v[i, 1] += fy * im * dt
        v[i, 2] += (fz * im - g) * dt
        w[i, 0] += tx * ii * dt
        w[i, 1] += ty * ii * dt
        w[i, 2] += tz * ii * dt
        x[i, 0] += v[i, 0] * dt
        x[i, 1] += v[i, 1] * dt
        x[i, 2] += v[i, 2] * dt
        ddx = x[i, 0] - x_ref[i, 0]
        ddy = x[i, 1] - x_ref[i, 1]
        ddz = x[i, 2] - x_ref[i, 2]
        d2 = ddx * ddx + ddy * ddy + ddz * ddz
        if d2 > dmax:
            dmax = d2
    # one write per chunk (rows of neighbouring chunks share cache lines)
    wall_force[c, 0] = wf0
    wall_force[c, 1] = wf1
    wall_force[c, 2] = wf2
    wall_force[c, 3] = wf3
    wall_force[c, 4] = wf4
    wall_force[c, 5] = wf5
    max_disp2[c] = dmax


@njit(cache=True, fastmath=True, parallel=True)
def integrate(x, v, w, rad, inv_m, inv_i, x_ref, f, t, hf, ht, cb, hoff, whist, wall_lo, wall_hi,
              wall_on, wall_force, g, k, gn, kt, gt, mu_w, dt, skin, max_disp2, law, lawp):
    """Add the halos, walls and gravity to the forces, advance one step (symplectic Euler) and
    clear the force arrays for the next step.

    ``max_disp2[c]`` gets chunk c's largest squared displacement since the last rebuild;
    ``wall_force[c, wall]`` the normal force (N) chunk c's particles put on each wall.
    Walls: 0 x-, 1 x+, 2 y-, 3 y+, 4 z- (floor), 5 z+ (lid); ``wall_on`` switches them.
    """
    for c in prange(cb.shape[0] - 1):
        _integrate_chunk(c, x, v, w, rad, inv_m, inv_i, x_ref, f, t, hf, ht, cb, hoff, whist,
                         wall_lo, wall_hi, wall_on, wall_force, g, k, gn, kt, gt, mu_w, dt, skin,
                         max_disp2, law, lawp)


# --------------------------------------------------------------------------------------------
# Rigid bodies (cuboids and spheres) against particles
# --------------------------------------------------------------------------------------------
@njit(cache=True, fastmath=True, inline="always")
def _to_world(rot, cen, qx, qy, qz, mx, my, mz, d):
    """Body-frame closest point q and outward normal m -> world point, world normal, distance d."""
    nx = rot[0, 0] * mx + rot[0, 1] * my + rot[0, 2] * mz
    ny = rot[1, 0] * mx + rot[1, 1] * my + rot[1, 2] * mz
    nz = rot[2, 0] * mx + rot[2, 1] * my + rot[2, 2] * mz
    wx = cen[0] + rot[0, 0] * qx + rot[0, 1] * qy + rot[0, 2] * qz
    wy = cen[1] + rot[1, 0] * qx + rot[1, 1] * qy + rot[1, 2] * qz
    wz = cen[2] + rot[2, 0] * qx + rot[2, 1] * qy + rot[2, 2] * qz
    return wx, wy, wz, nx, ny, nz, d


@njit(cache=True, fastmath=True, inline="always")
def _body_closest(shape, half, rot, cen, px, py, pz):
    """Closest surface point of body to point p, outward normal and signed distance.

    Returns (qx, qy, qz, nx, ny, nz, dist): ``dist`` < 0 when p is inside the body.
    """
    dx = px - cen[0]
    dy = py - cen[1]
    dz = pz - cen[2]
    if shape == SHAPE_SPHERE:
        d = math.sqrt(dx * dx + dy * dy + dz * dz)
        if d > 0.0:
            nx = dx / d
            ny = dy / d
            nz = dz / d
        else:
            nx = 0.0
            ny = 0.0
            nz = 1.0
        rb = half[0]
        return cen[0] + rb * nx, cen[1] + rb * ny, cen[2] + rb * nz, nx, ny, nz, d - rb
    # local coordinates l = R^T d (columns of rot are the body axes)
    lx = rot[0, 0] * dx + rot[1, 0] * dy + rot[2, 0] * dz
    ly = rot[0, 1] * dx + rot[1, 1] * dy + rot[2, 1] * dz
    lz = rot[0, 2] * dx + rot[1, 2] * dy + rot[2, 2] * dz
    if shape == SHAPE_CYLINDER:
        rc = half[0]
        hz = half[2]
        rho = math.sqrt(lx * lx + ly * ly)
        if rho > 0.0:
            ux = lx / rho
            uy = ly / rho
        else:
            ux = 1.0
            uy = 0.0
        if rho > rc or abs(lz) > hz:
            # outside: closest point on the (clamped) side or cap
            rq = min(rho, rc)
            qx = ux * rq
            qy = uy * rq
            qz = min(max(lz, -hz), hz)
            ex = lx - qx
            ey = ly - qy
            ez = lz - qz
            d = math.sqrt(ex * ex + ey * ey + ez * ez)
            mx = ex / d
            my = ey / d
            mz = ez / d
        elif rc - rho <= hz - abs(lz):
            # inside, nearer the side
            mx = ux
            my = uy
            mz = 0.0
            qx = ux * rc
            qy = uy * rc
            qz = lz
            d = rho - rc
        else:
            # inside, nearer a cap
            mx = 0.0
            my = 0.0
            mz = 1.0 if lz >= 0 else -1.0
            qx = lx
            qy = ly
            qz = mz * hz
            d = abs(lz) - hz
        return _to_world(rot, cen, qx, qy, qz, mx, my, mz, d)
    # box
    qx = min(max(lx, -half[0]), half[0])
    qy = min(max(ly, -half[1]), half[1])
    qz = min(max(lz, -half[2]), half[2])
    ex = lx - qx
    ey = ly - qy
    ez = lz - qz
    d2 = ex * ex + ey * ey + ez * ez
    if d2 > 0.0:
        d = math.sqrt(d2)
        mx = ex / d
        my = ey / d
        mz = ez / d
    else:
        # inside: push out through the nearest face
        px_ = half[0] - abs(lx)
        py_ = half[1] - abs(ly)
        pz_ = half[2] - abs(lz)
        mx = 0.0
        my = 0.0
        mz = 0.0
        if px_ <= py_ and px_ <= pz_:
            mx = 1.0 if lx >= 0 else -1.0
            qx = mx * half[0]
            d = -px_
        elif py_ <= pz_:
            my = 1.0 if ly >= 0 else -1.0
            qy = my * half[1]
            d = -py_
        else:
            mz = 1.0 if lz >= 0 else -1.0
            qz = mz * half[2]
            d = -pz_
    return _to_world(rot, cen, qx, qy, qz, mx, my, mz, d)


@njit(cache=True, fastmath=True, inline="always")
def _body_chunk(c, nchunks, x, v, w, rad, cand_f, bshape, bhalf, brot, bcen, bvel, bomega,
                cand, cand_body, ncand, bhist, bforce_chunks, k, gn, kt, gt, mu, dt, law, lawp):
    """Chunk ``c`` of ``nchunks`` of :func:`body_forces` (shared by the thread team)."""
    for b in range(bshape.shape[0]):
        for q in range(6):
            bforce_chunks[c, b, q] = 0.0
    m = ncand
    lo = c * m // nchunks
    hi = (c + 1) * m // nchunks
    for a in range(lo, hi):
        i = cand[a]
        b = cand_body[a]
        ri = rad[i]
        qx, qy, qz, nx, ny, nz, d = _body_closest(
            bshape[b], bhalf[b], brot[b], bcen[b], x[i, 0], x[i, 1], x[i, 2])
        delta = ri - d
        if delta <= 0.0:
            for q in range(6):
                cand_f[a, q] = 0.0
            if bhist[i, b, 0] != 0.0 or bhist[i, b, 1] != 0.0 or bhist[i, b, 2] != 0.0:
                bhist[i, b, 0] = 0.0
                bhist[i, b, 1] = 0.0
                bhist[i, b, 2] = 0.0
            for q in range(3, bhist.shape[2]):
                bhist[i, b, q] = 0.0
            continue
        # body surface velocity at the contact point
        arx = qx - bcen[b, 0]
        ary = qy - bcen[b, 1]
        arz = qz - bcen[b, 2]
        ubx = bvel[b, 0] + bomega[b, 1] * arz - bomega[b, 2] * ary
        uby = bvel[b, 1] + bomega[b, 2] * arx - bomega[b, 0] * arz
        ubz = bvel[b, 2] + bomega[b, 0] * ary - bomega[b, 1] * arx
        vrx = v[i, 0] - ubx
        vry = v[i, 1] - uby
        vrz = v[i, 2] - ubz
        mrx = 0.0
        mry = 0.0
        mrz = 0.0
        if law == 0:
            fx, fy, fz, tx, ty, tz = _surface_contact(i, b, bhist, vrx, vry, vrz, nx, ny, nz,
                                                      delta, w, rad, k, gn, kt, gt, mu, dt)
        else:
            fx, fy, fz, tx, ty, tz, mrx, mry, mrz = _surface_contact_law(
                i, b, bhist, vrx, vry, vrz, nx, ny, nz, delta, w, rad, k, gn, kt, gt, mu, dt,
                law, lawp, bomega[b, 0], bomega[b, 1], bomega[b, 2])
        cand_f[a, 0] = fx
        cand_f[a, 1] = fy
        cand_f[a, 2] = fz
        cand_f[a, 3] = tx
        cand_f[a, 4] = ty
        cand_f[a, 5] = tz
        # reaction on the body at the contact point q
        bforce_chunks[c, b, 0] -= fx
        bforce_chunks[c, b, 1] -= fy
        bforce_chunks[c, b, 2] -= fz
        bforce_chunks[c, b, 3] -= ary * fz - arz * fy + mrx
        bforce_chunks[c, b, 4] -= arz * fx - arx * fz + mry
        bforce_chunks[c, b, 5] -= arx * fy - ary * fx + mrz


@njit(cache=True, fastmath=True, parallel=True)
def body_forces(x, v, w, rad, cand_f, bshape, bhalf, brot, bcen, bvel, bomega,
                cand, cand_body, ncand, bhist, bforce_chunks, k, gn, kt, gt, mu, dt, nchunks, law,
                lawp):
    """Contacts between particles and rigid bodies, in one parallel pass.

    ``cand[:ncand]`` / ``cand_body[:ncand]`` list the (particle, body) pairs that may touch
    (a particle near two bodies appears twice); ``bhist[i, b]`` is the tangential spring of
    particle i on body b. The force and torque on the particle of pair a go to ``cand_f[a]``
    = (F_x, F_y, F_z, T_x, T_y, T_z) (race-free; :func:`add_body_forces` adds them to the
    particles), the reactions into ``bforce_chunks[c, b]`` (same layout, on body b, torque about
    its centre) of chunk c.
    """
    for c in prange(nchunks):
        _body_chunk(c, nchunks, x, v, w, rad, cand_f, bshape, bhalf, brot, bcen, bvel, bomega,
                    cand, cand_body, ncand, bhist, bforce_chunks, k, gn, kt, gt, mu, dt, law, lawp)


@njit(cache=True)
def add_body_forces(f, t, cand, cand_f, ncand):
    """Add the particle side of the body contacts (``cand_f``) to the particles' forces."""
    for a in range(ncand):
        i = cand[a]
        f[i, 0] += cand_f[a, 0]
        f[i, 1] += cand_f[a, 1]
        f[i, 2] += cand_f[a, 2]
        t[i, 0] += cand_f[a, 3]
        t[i, 1] += cand_f[a, 4]
        t[i, 2] += cand_f[a, 5]


@njit(cache=True)
def body_candidates(x, rad, bcen, breach, margin, cand, cand_body):
    """List the (particle, body) pairs within ``breach[b] + r_i + margin`` of each body centre.

    Returns the number of pairs, or -1 if ``cand`` overflowed (the caller grows it and retries).
    """
    n = x.shape[0]
    m = 0
    for b in range(bcen.shape[0]):
        for i in range(n):
            dx = x[i, 0] - bcen[b, 0]
            dy = x[i, 1] - bcen[b, 1]
            dz = x[i, 2] - bcen[b, 2]
            reach = breach[b] + rad[i] + margin
            if dx * dx + dy * dy + dz * dz < reach * reach:
                if m >= cand.shape[0]:
                    return -1
                cand[m] = i
                cand_body[m] = b
                m += 1
    return m


# --------------------------------------------------------------------------------------------
# Neighbour list: cell grid, re-sort in cell order, half list, history transfer
# --------------------------------------------------------------------------------------------
@njit(cache=True)
def cell_sort(x, origin, cell, dims, cstride):
    """Counting sort of the particles by cell index ``sum_a c_a * cstride[a]``.

    ``cstride`` puts the axes in order (the engine makes the longest axis the slowest: a half
    list's partners then follow within one thin slab of cells). Returns (order, cell_start):
    ``order[new] = old`` and particles of cell c (in the new order) are ``cell_start[c] ..
    cell_start[c+1]-1``.
    """
    n = x.shape[0]
    ncell = dims[0] * dims[1] * dims[2]
    key = np.empty(n, np.int64)
    count = np.zeros(ncell + 1, np.int64)
    for i in range(n):
        cx = min(max(int((x[i, 0] - origin[0]) / cell), 0), dims[0] - 1)
        cy = min(max(int((x[i, 1] - origin[1]) / cell), 0), dims[1] - 1)
        cz = min(max(int((x[i, 2] - origin[2]) / cell), 0), dims[2] - 1)
        c = cx * cstride[0] + cy * cstride[1] + cz * cstride[2]
        key[i] = c
        count[c + 1] += 1
    for c in range(ncell):
        count[c + 1] += count[c]
    cell_start = count.copy()
    fill = count[:-1].copy()
    order = np.empty(n, np.int64)
    for i in range(n):
        c = key[i]
        order[fill[c]] = i
        fill[c] += 1
    return order, cell_start


@njit(cache=True, parallel=True)
def build_half_list(x, rad, origin, cell, dims, cstride, cell_start, skin, nbr, nn):
    """Half neighbour list of sorted particles: partners j > i with |x_i - x_j| < r_i + r_j + skin.

    Returns the largest partner count seen (the caller grows ``nbr`` if it exceeds the stride).
    """
    n = x.shape[0]
    maxn = nbr.shape[1]
    counts = np.zeros(n, np.int64)
    for i in prange(n):
        xi = x[i, 0]
        yi = x[i, 1]
        zi = x[i, 2]
        rsk = rad[i] + skin
        cx = min(max(int((xi - origin[0]) / cell), 0), dims[0] - 1)
        cy = min(max(int((yi - origin[1]) / cell), 0), dims[1] - 1)
        cz = min(max(int((zi - origin[2]) / cell), 0), dims[2] - 1)
        m = 0
        for ddz in range(-1, 2):
            zz = cz + ddz
            if zz < 0 or zz >= dims[2]:
                continue
            for ddy in range(-1, 2):
                yy = cy + ddy
                if yy < 0 or yy >= dims[1]:
                    continue
                for ddx in range(-1, 2):
                    xx = cx + ddx
                    if xx < 0 or xx >= dims[0]:
                        continue
                    c = xx * cstride[0] + yy * cstride[1] + zz * cstride[2]
                    for j in range(max(cell_start[c], i + 1), cell_start[c + 1]):
                        dx = xi - x[j, 0]
                        dy = yi - x[j, 1]
                        dz = zi - x[j, 2]
                        cut = rsk + rad[j]
                        if dx * dx + dy * dy + dz * dz < cut * cut:
                            if m < maxn:
                                nbr[i, m] = j
                            m += 1
        counts[i] = m
        nn[i] = min(m, maxn)
    return counts.max() if n > 0 else 0


@njit(cache=True)
def bounds(x, rad):
    """Bounding box (lo, hi) of the centres and the largest radius, in one pass."""
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    rmax = 0.0
    for i in range(x.shape[0]):
        for a in range(3):
            lo[a] = min(lo[a], x[i, a])
            hi[a] = max(hi[a], x[i, a])
        rmax = max(rmax, rad[i])
    return lo, hi, rmax


@njit(cache=True, parallel=True)
def take_rows(a, order):
    """``a[order]`` for a C-contiguous 2-D array (parallel gather)."""
    out = np.empty_like(a)
    m = a.shape[1]
    for i in prange(order.shape[0]):
        o = order[i]
        for q in range(m):
            out[i, q] = a[o, q]
    return out


@njit(cache=True, parallel=True)
def transfer_history(order, inv_order, nstart, pj, hist, old_nstart, old_pj, old_hist):
    """Carry each pair's tangential spring from the old list to the new one.

    ``order[new] = old`` and ``inv_order[old] = new``. A pair (i, j) owned by i in the new list
    was owned by i or by j in the old one; in the second case the spring changes sign (so does
    epsd's rolling spring, columns 3-5: it is the torque on the owner).
    """
    n = nstart.shape[0] - 1
    nq = min(hist.shape[1], old_hist.shape[1])
    for i in prange(n):
        oi = order[i]
        for e in range(nstart[i], nstart[i + 1]):
            oj = order[pj[e]]
            for q in range(nq):
                hist[e, q] = 0.0
            found = False
            for eo in range(old_nstart[oi], old_nstart[oi + 1]):
                if old_pj[eo] == oj:
                    for q in range(nq):
                        hist[e, q] = old_hist[eo, q]
                    found = True
                    break
            if not found:
                for eo in range(old_nstart[oj], old_nstart[oj + 1]):
                    if old_pj[eo] == oi:
                        for q in range(nq):
                            hist[e, q] = -old_hist[eo, q]
                        break


# --------------------------------------------------------------------------------------------
# The time loop
# --------------------------------------------------------------------------------------------
@njit(cache=True, fastmath=True, inline="always")
def _rotate_body(rot, wx, wy, wz, dt):
    """rot <- exp([w] dt) rot (Rodrigues), for a body turning at w (rad/s)."""
    ang = math.sqrt(wx * wx + wy * wy + wz * wz) * dt
    if ang <= 0.0:
        return
    ux = wx * dt / ang
    uy = wy * dt / ang
    uz = wz * dt / ang
    s = math.sin(ang)
    c1 = 1.0 - math.cos(ang)
    r00 = 1.0 - c1 * (uy * uy + uz * uz)
    r01 = -s * uz + c1 * ux * uy
    r02 = s * uy + c1 * ux * uz
    r10 = s * uz + c1 * ux * uy
    r11 = 1.0 - c1 * (ux * ux + uz * uz)
    r12 = -s * ux + c1 * uy * uz
    r20 = -s * uy + c1 * ux * uz
    r21 = s * ux + c1 * uy * uz
    r22 = 1.0 - c1 * (ux * ux + uy * uy)
    for col in range(3):
        a = rot[0, col]
        b = rot[1, col]
        cc = rot[2, col]
        rot[0, col] = r00 * a + r01 * b + r02 * cc
        rot[1, col] = r10 * a + r11 * b + r12 * cc
        rot[2, col] = r20 * a + r21 * b + r22 * cc


@njit(cache=True, fastmath=True, inline="always")
def move_bodies(step, bforce_chunks, bforce, bforce_sum, btrace, bfree, bmass, bvel, bcen, brot,
                bomega, breach, bdisp, g, dt):
    """Sum the chunks' body forces (into ``bforce``, ``bforce_sum`` and ``btrace[step]`` if
    that long) and move the bodies one step: free bodies under force and gravity, the others
    at their set velocities; ``bdisp`` grows by how far each body's surface may have moved."""
    nbc = bforce_chunks.shape[0]
    for b in range(bforce.shape[0]):
        for q in range(6):
            s = 0.0
            for c in range(nbc):
                s += bforce_chunks[c, b, q]
            bforce[b, q] = s
            bforce_sum[b, q] += s
            if step < btrace.shape[0]:
                btrace[step, b, q] = s
        if bfree[b]:
            # free body (impact ball): translation under contact force and gravity
            bvel[b, 0] += bforce[b, 0] / bmass[b] * dt
            bvel[b, 1] += bforce[b, 1] / bmass[b] * dt
            bvel[b, 2] += (bforce[b, 2] / bmass[b] - g) * dt
        for ax in range(3):
            bcen[b, ax] += bvel[b, ax] * dt
        _rotate_body(brot[b], bomega[b, 0], bomega[b, 1], bomega[b, 2], dt)
        sp = math.sqrt(bvel[b, 0] ** 2 + bvel[b, 1] ** 2 + bvel[b, 2] ** 2)
        om = math.sqrt(bomega[b, 0] ** 2 + bomega[b, 1] ** 2 + bomega[b, 2] ** 2)
        bdisp[b] += (sp + om * breach[b]) * dt


@njit(cache=True, fastmath=True, inline="always")
def add_wall_forces(wall_force, wall_force_sum):
    """Add this step's wall forces of all chunks (``wall_force`` (nchunks, 6)) to the sums."""
    for wl in range(6):
        s = 0.0
        for c in range(wall_force.shape[0]):
            s += wall_force[c, wl]
        wall_force_sum[wl] += s


@njit(cache=True, fastmath=True, inline="always")
def stop_reason(max_disp2, bdisp, skin):
    """Why stepping must stop after this step: 0 it need not, 1 a particle moved more than
    skin/2 since the neighbour list was built (rebuild it), 2 a body moved more than one skin
    since its candidate list was built (rebuild those)."""
    dmax = 0.0
    for c in range(max_disp2.shape[0]):
        if max_disp2[c] > dmax:
            dmax = max_disp2[c]
    if dmax > 0.25 * skin * skin:
        return 1
    # body lists are built with a margin of 2 skins: a particle moves at most one skin
    # between two particle rebuilds (skin/2 before and after a body-list build), so a
    # list stays valid while its body has moved less than one skin
    for b in range(bdisp.shape[0]):
        if bdisp[b] > skin:
            return 2
    return 0


@njit(cache=True, fastmath=True)
def advance(nsteps, x, v, w, rad, inv_m, inv_i, x_ref, pi, pj, hist, f, t, hf, ht, cb, eb, hoff,
            scratch_in, scratch_out, whist, wall_lo, wall_hi, wall_on, wall_force, wall_force_sum,
            bshape, bhalf, brot, bcen, bvel, bomega, bfree, bmass, breach, bdisp,
            cand, cand_body, ncand, cand_f, bhist, bforce_chunks, bforce, bforce_sum, btrace,
            g, k, gn, kt, gt, mu_pp, mu_pb, mu_pw, dt, skin, max_disp2, law, lawp):
    """Run up to ``nsteps`` steps; stop early when a list must be rebuilt.

    Returns (steps_done, reason): reason 0 = all steps done, 1 = a particle moved more than
    skin/2 since the neighbour list was built (rebuild everything), 2 = a body moved more than
    one skin since its candidate list (margin 2 skins) was built (rebuild the body lists).
    ``bforce_sum``/``wall_force_sum`` accumulate the per-step forces (divide by the steps for
    the mean); ``btrace[s]`` (if long enough) receives body forces of step s.
    """
    nbody = bshape.shape[0]
    nbc = bforce_chunks.shape[0]
    for step in range(nsteps):
        pair_forces(x, v, w, rad, pi, pj, hist, f, t, hf, ht, cb, eb, hoff, k, gn, kt, gt, mu_pp, dt,
                    scratch_in, scratch_out, law, lawp)
        if nbody > 0:
            body_forces(x, v, w, rad, cand_f, bshape, bhalf, brot, bcen, bvel, bomega,
                        cand, cand_body, ncand, bhist, bforce_chunks, k, gn, kt, gt, mu_pb, dt,
                        nbc, law, lawp)
            add_body_forces(f, t, cand, cand_f, ncand)
            move_bodies(step, bforce_chunks, bforce, bforce_sum, btrace, bfree, bmass, bvel, bcen,
                        brot, bomega, breach, bdisp, g, dt)
        integrate(x, v, w, rad, inv_m, inv_i, x_ref, f, t, hf, ht, cb, hoff, whist, wall_lo,
                  wall_hi, wall_on, wall_force, g, k, gn, kt, gt, mu_pw, dt, skin, max_disp2, law,
                  lawp)
        add_wall_forces(wall_force, wall_force_sum)
        reason = stop_reason(max_disp2, bdisp, skin)
        if reason:
            return step + 1, reason
    return nsteps, 0
