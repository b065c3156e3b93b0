"""Numba kernels: RFT forces on the chain, the quasi-static force/torque balance, time stepping.

Frames: the *head frame* has its origin at the head tip and its x axis along the head segment;
the chain extends towards -x (CONTRACT §2 sign conventions: joint j turns the distal segment
counter-clockwise for positive angles). The unknown body motion at each instant is the head
frame's twist ``(u, w, om)``: velocity of the head tip (m/s, head-frame axes) and yaw rate
(rad/s). The medium is rate independent, so only directions of velocities matter; a small
regularising speed ``eps`` makes the law viscous below ``eps`` so a body at rest is well posed.

All functions are ``@njit(cache=True)``: the first call compiles (a few seconds), later runs
load the cache.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from .robot import servo_step

#: Regularising speed relative to the shape's speed scale: the law turns viscous below
#: EPS_REL * (body length * fastest joint rate), far below the speeds that matter (1e-4:
#: eta and torques as with 1e-5 to 5 digits, and Newton crosses the kink of an element near
#: the body's pivot in fewer steps).
EPS_REL = 1e-4
_NEWTON_MAX_IT = 40
_NEWTON_TOL = 1e-10
#: Newton gives up when the residual has not fallen by _STALL_FACTOR over _STALL_IT iterations.
_STALL_IT = 4
_STALL_FACTOR = 0.3


@njit(cache=True)
def chain_geometry(phi, seg_len):
    """Segment headings h (M,) and proximal joint points px, py (M+1,) in the head frame.

    ``phi`` (M-1,) fine joint angles (rad). Point k is segment k's proximal (head-side) end;
    point M is the tail tip.
    """
    m = seg_len.size
    h = np.zeros(m)
    px = np.zeros(m + 1)
    py = np.zeros(m + 1)
    for k in range(1, m):
        h[k] = h[k - 1] + phi[k - 1]
    for k in range(m):
        px[k + 1] = px[k] - seg_len[k] * math.cos(h[k])
        py[k + 1] = py[k] - seg_len[k] * math.sin(h[k])
    return h, px, py


@njit(cache=True)
def element_force(vx, vy, c, s, cs, cf, cl, kk, eps):
    """RFT force per unit length (N/m) on an element with velocity (vx, vy) and axis (c, s).

    CONTRACT §6: ``F_perp = C_S sin(beta_0) + C_F sin(psi)``, ``F_par = C_F cos(psi) +
    C_L (1 - sin(psi))``, ``tan(beta_0) = cot(gamma_0) sin(psi)``, each opposing its velocity
    component. With signed unit components ``ct = v.t/|v|``, ``sn = v.n/|v|`` this is
    ``F_t = -C_F ct - C_L sign(ct)(1-|sn|)`` and ``F_n = -(C_S k sn/sqrt(1+k^2 sn^2) + C_F sn)``.
    """
    vt = vx * c + vy * s
    vn = -vx * s + vy * c
    v2 = vx * vx + vy * vy
    speed = math.sqrt(v2 + eps * eps)
    ct = vt / speed
    sn = vn / speed
    ft = -cf * ct
    if cl != 0.0 and vt != 0.0:
        # C_L term: full strength above eps, fading to zero with the speed (continuity at rest).
        ft -= cl * math.copysign(1.0, vt) * (1.0 - abs(sn)) * math.sqrt(v2) / speed
    fn = -(cs * kk * sn / math.sqrt(1.0 + kk * kk * sn * sn) + cf * sn)
    return ft * c - fn * s, ft * s + fn * c


@njit(cache=True)
def element_jacobian(vx, vy, c, s, cs, cf, kk, eps):
    """d(force per length)/d(velocity) (2 x 2, world axes) of :func:`element_force` (the C_L
    term, zero in the reference preset, is left out: Newton still converges with it)."""
    vt = vx * c + vy * s
    vn = -vx * s + vy * c
    s2 = vt * vt + vn * vn + eps * eps
    sp = math.sqrt(s2)
    s3 = s2 * sp
    sn = vn / sp
    dct_dvt = (vn * vn + eps * eps) / s3
    dct_dvn = -vt * vn / s3
    dsn_dvt = dct_dvn
    dsn_dvn = (vt * vt + eps * eps) / s3
    q = 1.0 + kk * kk * sn * sn
    dfn_dsn = -(cs * kk / (q * math.sqrt(q)) + cf)
    a11 = -cf * dct_dvt          # dFt/dvt
    a12 = -cf * dct_dvn          # dFt/dvn
    a21 = dfn_dsn * dsn_dvt      # dFn/dvt
    a22 = dfn_dsn * dsn_dvn      # dFn/dvn
    # world J = R A R^T with R = [t n] = [[c, -s], [s, c]]
    b11 = a11 * c - a12 * s
    b12 = a11 * s + a12 * c
    b21 = a21 * c - a22 * s
    b22 = a21 * s + a22 * c
    jxx = c * b11 - s * b21
    jxy = c * b12 - s * b22
    jyx = s * b11 + c * b21
    jyy = s * b12 + c * b22
    return jxx, jxy, jyx, jyy


@njit(cache=True, inline="always")
def _element_force_jac(vx, vy, c, s, cs, cf, cl, kk, eps):
    """:func:`element_force` and :func:`element_jacobian` in one pass (shared terms)."""
    vt = vx * c + vy * s
    vn = -vx * s + vy * c
    v2 = vt * vt + vn * vn
    s2 = v2 + eps * eps
    sp = math.sqrt(s2)
    ct = vt / sp
    sn = vn / sp
    ft = -cf * ct
    if cl != 0.0 and vt != 0.0:
        ft -= cl * math.copysign(1.0, vt) * (1.0 - abs(sn)) * math.sqrt(v2) / sp
    q = 1.0 + kk * kk * sn * sn
    sq = math.sqrt(q)
    fn = -(cs * kk * sn / sq + cf * sn)
    fx = ft * c - fn * s
    fy = ft * s + fn * c
    s3 = s2 * sp
    dct_dvt = (vn * vn + eps * eps) / s3
    dct_dvn = -vt * vn / s3
    dsn_dvn = (vt * vt + eps * eps) / s3
    dfn_dsn = -(cs * kk / (q * sq) + cf)
    a11 = -cf * dct_dvt
    a12 = -cf * dct_dvn
    a21 = dfn_dsn * dct_dvn
    a22 = dfn_dsn * dsn_dvn
    b11 = a11 * c - a12 * s
    b12 = a11 * s + a12 * c
    b21 = a21 * c - a22 * s
    b22 = a21 * s + a22 * c
    return (fx, fy, c * b11 - s * b21, c * b12 - s * b22, s * b11 + c * b21,
            s * b12 + c * b22)


@njit(cache=True)
def _system(x, rates_fixed, passive, targets, h, px, py, seg_len, gl_s, gl_w, coeffs, eps,
            ext_fx, ext_fy, ext_seg, ext_s, fscale, mscale, torques, res, jac, want_jac):
    """Residual (and Jacobian) of the balance; see :func:`solve_balance`. Returns |res|."""
    m = seg_len.size
    n = x.size
    npas = passive.size
    cs, cf, cl, kk = coeffs[0], coeffs[1], coeffs[2], coeffs[3]
    if npas > 0:
        rates = rates_fixed.copy()
        for q in range(npas):
            rates[passive[q]] = x[3 + q]
    else:
        rates = rates_fixed
    if want_jac:
        for i in range(n):
            for j in range(n):
                jac[i, j] = 0.0
    work = np.empty(3 * m + 2 * n)
    seg_fx = work[:m]
    seg_fy = work[m:2 * m]
    seg_mz = work[2 * m:3 * m]
    dvx = work[3 * m:3 * m + n]
    dvy = work[3 * m + n:]
    pdx, pdy = x[0], x[1]     # velocity of the proximal point of segment k
    hd = x[2]                 # yaw rate of segment k
    ne = gl_s.size
    for k in range(m):
        if k > 0:
            hd += rates[k - 1]
        c = math.cos(h[k])
        s = math.sin(h[k])
        lk = seg_len[k]
        fx_sum = 0.0
        fy_sum = 0.0
        mz_sum = 0.0
        for e in range(ne):
            se = gl_s[e] * lk
            dl = gl_w[e] * lk
            rx = px[k] - se * c
            ry = py[k] - se * s
            vx = pdx + se * hd * s
            vy = pdy - se * hd * c
            if want_jac:
                fx, fy, jxx, jxy, jyx, jyy = _element_force_jac(vx, vy, c, s, cs, cf, cl, kk,
                                                                eps)
            else:
                fx, fy = element_force(vx, vy, c, s, cs, cf, cl, kk, eps)
            fx *= dl
            fy *= dl
            fx_sum += fx
            fy_sum += fy
            mz_sum += rx * fy - ry * fx
            if want_jac:
                # d(element velocity)/d(unknowns)
                dvx[0] = 1.0
                dvy[0] = 0.0
                dvx[1] = 0.0
                dvy[1] = 1.0
                dvx[2] = -ry
                dvy[2] = rx
                for q in range(npas):
                    j = passive[q]        # joint point j+1 is proximal to segment j+1
                    if j + 1 <= k:
                        dvx[3 + q] = -(ry - py[j + 1])
                        dvy[3 + q] = rx - px[j + 1]
                    else:
                        dvx[3 + q] = 0.0
                        dvy[3 + q] = 0.0
                for col in range(n):
                    dfx = dl * (jxx * dvx[col] + jxy * dvy[col])
                    dfy = dl * (jyx * dvx[col] + jyy * dvy[col])
                    jac[0, col] += dfx
                    jac[1, col] += dfy
                    jac[2, col] += rx * dfy - ry * dfx
                    for q in range(npas):
                        j = passive[q]
                        if j + 1 <= k:
                            jac[3 + q, col] -= ((rx - px[j + 1]) * dfy - (ry - py[j + 1]) * dfx)
        if k == ext_seg:
            rx = px[k] - ext_s * c
            ry = py[k] - ext_s * s
            fx_sum += ext_fx
            fy_sum += ext_fy
            mz_sum += rx * ext_fy - ry * ext_fx
        seg_fx[k] = fx_sum
        seg_fy[k] = fy_sum
        seg_mz[k] = mz_sum
        pdx += lk * hd * s
        pdy -= lk * hd * c
    sfx = 0.0
    sfy = 0.0
    smz = 0.0
    for k in range(m - 1, 0, -1):
        sfx += seg_fx[k]
        sfy += seg_fy[k]
        smz += seg_mz[k]
        torques[k - 1] = -(smz - (px[k] * sfy - py[k] * sfx))
    res[0] = (sfx + seg_fx[0]) / fscale
    res[1] = (sfy + seg_fy[0]) / fscale
    res[2] = (smz + seg_mz[0]) / mscale
    for q in range(npas):
        res[3 + q] = (torques[passive[q]] - targets[q]) / mscale
    if want_jac:
        for col in range(n):
            jac[0, col] /= fscale
            jac[1, col] /= fscale
            jac[2, col] /= mscale
            for q in range(npas):
                jac[3 + q, col] /= mscale
    nrm = 0.0
    for i in range(n):
        nrm += res[i] * res[i]
    return math.sqrt(nrm)


@njit(cache=True)
def _solve_linear(a, b):
    """Solve a x = b by Gaussian elimination with partial pivoting (small dense systems;
    numba's np.linalg.solve needs SciPy's LAPACK, this keeps the dependency list short)."""
    n = b.size
    a = a.copy()
    x = b.copy()
    for col in range(n):
        piv = col
        big = abs(a[col, col])
        for r in range(col + 1, n):
            if abs(a[r, col]) > big:
                big = abs(a[r, col])
                piv = r
        if big == 0.0:
            return np.zeros(n), False
        if piv != col:
            for c in range(n):
                tmp = a[col, c]
                a[col, c] = a[piv, c]
                a[piv, c] = tmp
            tmp = x[col]
            x[col] = x[piv]
            x[piv] = tmp
        for r in range(col + 1, n):
            f = a[r, col] / a[col, col]
            if f != 0.0:
                for c in range(col, n):
                    a[r, c] -= f * a[col, c]
                x[r] -= f * x[col]
    for r in range(n - 1, -1, -1):
        acc = x[r]
        for c in range(r + 1, n):
            acc -= a[r, c] * x[c]
        x[r] = acc / a[r, r]
    return x, True


@njit(cache=True)
def _newton(x0, rates_fixed, passive, targets, h, px, py, seg_len, gl_s, gl_w, coeffs, eps,
            ext_fx, ext_fy, ext_seg, ext_s, fscale, mscale, torques, max_it, stats,
            rate_bound, vbound, stall):
    """Newton with backtracking (``stall``: give up early when the residual stalls); every trial point is evaluated with its Jacobian, so an
    accepted step (the usual case) costs one evaluation. ``torques`` ends consistent with x."""
    n = x0.size
    length = seg_len.sum()
    x = x0.copy()
    res = np.zeros(n)
    jac = np.zeros((n, n))
    t_res = np.zeros(n)
    t_jac = np.zeros((n, n))
    best_tq = np.zeros(torques.size)
    r0 = _system(x, rates_fixed, passive, targets, h, px, py, seg_len, gl_s, gl_w, coeffs, eps,
                 ext_fx, ext_fy, ext_seg, ext_s, fscale, mscale, torques, res, jac, True)
    best_tq[:] = torques
    r_check = r0
    for it in range(max_it):
        if r0 < _NEWTON_TOL:
            break
        if stall and it > 0 and it % _STALL_IT == 0:
            # far from the solution the residual of the rate-independent law is nearly flat
            # and (all but) homogeneous of degree 0 in the twist: Newton then creeps towards
            # infinite body speed with a residual that barely falls. Give up early (the
            # caller restarts elsewhere) instead of walking off.
            if r0 > _STALL_FACTOR * r_check:
                break
            r_check = r0
        dx, ok = _solve_linear(jac, -res)
        if not ok:
            break
        # trust region: the medium force is bounded, so far from the solution the residual
        # is flat and a full Newton step can shoot off towards infinite body speed (where the
        # residual creeps down to a spurious limit). Limit each step to the shape's speeds.
        scale = 1.0
        lims = (vbound, vbound, vbound * 4.0 / length)
        for j in range(3):
            if abs(dx[j]) * scale > lims[j]:
                scale = lims[j] / abs(dx[j])
        for j in range(3, n):
            if abs(dx[j]) * scale > rate_bound:
                scale = rate_bound / abs(dx[j])
        for j in range(n):
            dx[j] *= scale
        lam = 1.0
        improved = False
        for _ls in range(20):
            xt = x + lam * dx
            for q in range(3, n):
                # passive joints: the torque law is flat at large rates, keep them in range
                xt[q] = min(max(xt[q], -rate_bound), rate_bound)
            rt = _system(xt, rates_fixed, passive, targets, h, px, py, seg_len, gl_s, gl_w,
                         coeffs, eps, ext_fx, ext_fy, ext_seg, ext_s, fscale, mscale, torques,
                         t_res, t_jac, True)
            stats[0] += 1
            if rt < r0:
                x = xt
                r0 = rt
                res[:] = t_res
                jac[:, :] = t_jac
                best_tq[:] = torques
                improved = True
                break
            lam *= 0.5
        if not improved:
            break
    torques[:] = best_tq
    return x, r0


@njit(cache=True)
def solve_balance(x0, rates_fixed, passive, targets, h, px, py, seg_len, gl_s, gl_w, coeffs,
                  eps_rel, ext_fx, ext_fy, ext_seg, ext_s, torques, stats, rate_bound, x_alt):
    """Newton on the quasi-static balance: net force = 0, net moment = 0, and for each
    ``passive`` fine joint its torque = ``targets``; unknowns: the head twist (u, w, om) and the
    passive joints' rates (analytic Jacobian, backtracking line search; passive rates kept
    within +-``rate_bound`` rad/s). Returns (x, residual
    norm relative to the body's drag scale). ``torques`` gets the joint torques at x.

    The rate-independent law is regularised below ``eps = eps_rel * v_char`` (v_char: the
    shape's speed scale, body length times the fastest joint rate). Newton starts from the
    warm start ``x0``; if it does not converge there (e.g. at the first step, where the head is
    at rest and the law is non-smooth) it walks down a ladder of larger eps (continuation).
    """
    length = seg_len.sum()
    fscale = (abs(coeffs[0]) + abs(coeffs[1]) + abs(coeffs[2])) * length + 1e-30
    mscale = fscale * length
    # speed scale from the joint rates only: taking the warm start's body speed into it let a
    # runaway twist widen its own trust region step after step (exponential blow-up)
    vchar = 0.0
    for j in range(rates_fixed.size):
        vchar = max(vchar, abs(rates_fixed[j]) * length)
    for j in range(3, x0.size):
        vchar = max(vchar, min(abs(x0[j]), rate_bound) * length)
    if vchar == 0.0:
        # joints at rest: only an external load moves the body
        vchar = math.sqrt(x0[0] * x0[0] + x0[1] * x0[1])
    vchar = max(vchar, 1e-12)
    eps = eps_rel * vchar
    vbound = 2.0 * vchar + 1e-12
    x, r = _newton(x0, rates_fixed, passive, targets, h, px, py, seg_len, gl_s, gl_w, coeffs,
                   eps, ext_fx, ext_fy, ext_seg, ext_s, fscale, mscale, torques,
                   _NEWTON_MAX_IT, stats, rate_bound, vbound, passive.size == 0)
    stats[1] += 1
    if r > _NEWTON_TOL:
        stats[2] += 1
        best_x = x.copy()
        best_r = r
        best_tq = torques.copy()
        for attempt in range(3):
            # from the alternative start (the last solution, unextrapolated), from rest at the
            # final eps, then a continuation ladder from rest
            if attempt == 0 and x_alt.size != x0.size:
                continue
            x = np.zeros(x0.size)
            for q in range(3, x0.size):
                x[q] = x0[q]
            if attempt == 0:
                x[:3] = x_alt[:3]
            e = eps if attempt < 2 else 0.3 * vchar
            while True:
                last = e <= eps
                x, r = _newton(x, rates_fixed, passive, targets, h, px, py, seg_len, gl_s,
                               gl_w, coeffs, max(e, eps), ext_fx, ext_fy, ext_seg, ext_s,
                               fscale, mscale, torques, _NEWTON_MAX_IT, stats, rate_bound,
                               vbound,
                               passive.size == 0 and attempt < 2)
                if last:
                    break
                e *= 0.1
            if r < best_r:
                best_x = x.copy()
                best_r = r
                best_tq[:] = torques
            if best_r < _NEWTON_TOL:
                break
        x = best_x
        r = best_r
        torques[:] = best_tq
    return x, r


@njit(cache=True)
def _tangent_predict(twist, rates_old, rates_new, h, px, py, seg_len, gl_s, gl_w, coeffs,
                     eps_rel, ext_fx, ext_fy, ext_seg, ext_s, x0):
    """Warm start for new joint rates: the last twist plus its first-order change with the
    rates, ``x0 = twist - J_x^-1 (J_r (rates_new - rates_old))`` at (twist, rates_old) on the
    current shape (J_r times the rate change by a finite difference: one extra evaluation,
    whatever the number of joints). The balance is homogeneous of degree one in (twist, rates)
    but far from linear in the rates' direction; when a command switch (or saturation) turns
    the joint rates, scaling the last twist by the rates' size is a poor start. Returns False
    (x0 untouched) when there is nothing to predict or the Jacobian is singular."""
    nf = rates_old.size
    length = seg_len.sum()
    fscale = (abs(coeffs[0]) + abs(coeffs[1]) + abs(coeffs[2])) * length + 1e-30
    mscale = fscale * length
    vchar = 0.0
    dmax = 0.0
    for j in range(nf):
        vchar = max(vchar, abs(rates_old[j]) * length, abs(rates_new[j]) * length)
        dmax = max(dmax, abs(rates_new[j] - rates_old[j]))
    if vchar == 0.0 or dmax == 0.0:
        return False
    eps = eps_rel * vchar
    no_passive = np.zeros(0, dtype=np.int64)
    no_targets = np.zeros(0)
    x = np.zeros(3)
    x[:] = twist[:3]
    res = np.zeros(3)
    jac = np.zeros((3, 3))
    res2 = np.zeros(3)
    jac2 = np.zeros((3, 3))
    torques = np.zeros(nf)
    _system(x, rates_old, no_passive, no_targets, h, px, py, seg_len, gl_s, gl_w, coeffs,
            eps, ext_fx, ext_fy, ext_seg, ext_s, fscale, mscale, torques, res, jac, True)
    # step of 1e-3 eps in element speed: inside the smooth (regularised) zone of every element
    delta = 1e-3 * eps / (length * dmax)
    r2 = rates_old.copy()
    for j in range(nf):
        r2[j] += delta * (rates_new[j] - rates_old[j])
    _system(x, r2, no_passive, no_targets, h, px, py, seg_len, gl_s, gl_w, coeffs,
            eps, ext_fx, ext_fy, ext_seg, ext_s, fscale, mscale, torques, res2, jac2, False)
    b = np.zeros(3)
    for i in range(3):
        b[i] = -(res2[i] - res[i]) / delta
    dx, ok = _solve_linear(jac, b)
    if not ok:
        return False
    for i in range(3):
        if not math.isfinite(dx[i]):
            return False
    for i in range(3):
        x0[i] = twist[i] + dx[i]
    return True


@njit(cache=True)
def _se2_step(pose, u, w, om, dt):
    """Advance the head pose (x, y, theta, world) by a constant head-frame twist for dt."""
    a = om * dt
    if abs(a) < 1e-9:
        dx = u * dt
        dy = w * dt
    else:
        sa = math.sin(a)
        ca = 1.0 - math.cos(a)
        dx = (sa * u - ca * w) / om
        dy = (ca * u + sa * w) / om
    c = math.cos(pose[2])
    s = math.sin(pose[2])
    pose[0] += c * dx - s * dy
    pose[1] += s * dx + c * dy
    pose[2] += a


@njit(cache=True)
def _limit_torques(x, resid, n, motor_joint, torque_limit, torques, rates, h, px, py, seg_len,
                   gl_s, gl_w, coeffs, eps, efx, efy, ext_seg, ext_s, stats, vmax, servo,
                   joint, new_servo, new_joint, h_step, sat_sign, sat_rate, last_twist):
    """Servo torque limit (a complementarity problem, solved by an active set): every motor
    either follows its servo with |torque| <= limit, or holds exactly +-limit and its joint
    moves at whatever rate the medium allows, lagging the servo (for torque +limit the joint
    turns no faster than the servo wants, for -limit no slower). One joint at a time joins the
    set (the most overloaded one) or leaves it (one that would run ahead of its servo), each
    change solved with the body; joints interact (stalling a mid-body joint unloads its
    neighbours), so adding every overloaded joint at once asked for torques no motion gives.
    The stalled servo turns with its joint. Updates rates, new_servo, new_joint (motor order)
    in place; returns (twist, residual). ``sat_sign`` (N,) (0 free, +-1 stalled) and
    ``sat_rate`` (N,) carry the stalled set and its joint rates from step to step: the set
    rarely changes between steps, so the previous one (warm-started with its rates) is tried
    first."""
    is_sat = np.zeros(n, dtype=np.bool_)
    sign = np.zeros(n)
    rates0 = rates.copy()
    cur_rates = rates.copy()
    cur_x = np.zeros(3)
    cur_x[:] = x[:3]
    cur_tq = torques.copy()
    cur_r = resid
    n_prev = 0
    for i in range(n):
        if sat_sign[i] != 0.0:
            n_prev += 1
    if n_prev > 0:
        passive = np.zeros(n_prev, dtype=np.int64)
        targets = np.zeros(n_prev)
        xs = np.zeros(3 + n_prev)
        xs[:3] = last_twist[:3]
        q = 0
        for i in range(n):
            if sat_sign[i] != 0.0:
                passive[q] = motor_joint[i] - 1
                targets[q] = sat_sign[i] * torque_limit
                xs[3 + q] = sat_rate[i]
                q += 1
        trial_rates = rates0.copy()
        xsol, r = solve_balance(xs, trial_rates, passive, targets, h, px, py, seg_len, gl_s,
                                gl_w, coeffs, eps, efx, efy, ext_seg, ext_s, torques, stats,
                                max(3.0 * vmax, 3.0 * np.abs(rates0).max()), x)
        if r <= 1e-8:
            for q in range(n_prev):
                trial_rates[passive[q]] = xsol[3 + q]
            cur_rates[:] = trial_rates
            cur_x[:] = xsol[:3]
            cur_r = r
            cur_tq[:] = torques
            for i in range(n):
                if sat_sign[i] != 0.0:
                    is_sat[i] = True
                    sign[i] = sat_sign[i]
        else:
            torques[:] = cur_tq
    tol = torque_limit * 1e-9
    # back-driving bound: the medium may turn a stalled joint faster than its servo would
    rate_bound = 3.0 * vmax
    for j in range(rates0.size):
        rate_bound = max(rate_bound, 3.0 * abs(rates0[j]))
    rtol = 1e-9 * (rate_bound + 1.0)
    for _round in range(4 * n + 4):
        # a stalled joint running ahead of its servo is not torque limited: release the worst
        rel = -1
        worst = rtol
        for i in range(n):
            if is_sat[i]:
                j = motor_joint[i] - 1
                ahead = (cur_rates[j] - rates0[j]) * sign[i]
                if ahead > worst:
                    worst = ahead
                    rel = i
        add = -1
        if rel < 0:
            worst = torque_limit + tol
            for i in range(n):
                if not is_sat[i]:
                    tq = abs(cur_tq[motor_joint[i] - 1])
                    if tq > worst:
                        worst = tq
                        add = i
        if rel < 0 and add < 0:
            break
        if rel >= 0:
            is_sat[rel] = False
        else:
            is_sat[add] = True
            sign[add] = 1.0 if cur_tq[motor_joint[add] - 1] > 0.0 else -1.0
        n_sat = 0
        for i in range(n):
            if is_sat[i]:
                n_sat += 1
        passive = np.zeros(n_sat, dtype=np.int64)
        targets = np.zeros(n_sat)
        xs = np.zeros(3 + n_sat)
        xs[:3] = cur_x
        q = 0
        for i in range(n):
            if is_sat[i]:
                j = motor_joint[i] - 1
                passive[q] = j
                targets[q] = sign[i] * torque_limit
                xs[3 + q] = cur_rates[j]
                q += 1
        trial_rates = rates0.copy()
        xsol, r = solve_balance(xs, trial_rates, passive, targets, h, px, py, seg_len, gl_s,
                                gl_w, coeffs, eps, efx, efy, ext_seg, ext_s, torques, stats,
                                rate_bound, x)
        if r > 1e-8 and n_sat < n - 1:
            # once more from the unlimited motion (Newton on the stalled joints' kinks is
            # sensitive to its start); not when (nearly) every motor is stalled, where the
            # motion's scale is open and retries only cost time
            xs[:3] = x[:3]
            for q in range(n_sat):
                xs[3 + q] = rates0[passive[q]]
            xsol, r = solve_balance(xs, trial_rates, passive, targets, h, px, py, seg_len,
                                    gl_s, gl_w, coeffs, eps, efx, efy, ext_seg, ext_s, torques,
                                    stats, rate_bound, last_twist)
        if r > 1e-8:
            # no consistent solution with this set within the back-driving bound: stop with
            # the last consistent state
            if stats.size > 4:
                stats[3] += 1
                stats[4] += n_sat
            if rel >= 0:
                is_sat[rel] = True
            else:
                is_sat[add] = False
            break
        for q in range(n_sat):
            trial_rates[passive[q]] = xsol[3 + q]
        cur_rates[:] = trial_rates
        cur_x[:] = xsol[:3]
        cur_r = r
        cur_tq[:] = torques
    rates[:] = cur_rates
    torques[:] = cur_tq
    for i in range(n):
        sat_sign[i] = sign[i] if is_sat[i] else 0.0
        sat_rate[i] = cur_rates[motor_joint[i] - 1]
    for i in range(n):
        j = motor_joint[i] - 1
        if rates[j] != rates0[j]:
            moved = rates[j] * h_step
            new_servo[i] = servo[i] + moved
            new_joint[i] = joint[i] + moved
    return cur_x.copy(), cur_r


@njit(cache=True)
def run(state_t, servo, joint, pose, twist, cmd_t, cmd, t_end, dt, tau, vmax, backlash,
        torque_limit, ext_wx, ext_wy, ext_seg, ext_s, seg_len, gl_s, gl_w, motor_joint, coeffs, eps,
        out_t, out_joint, out_pose, out_torque, out_rate, out_resid, stats, limit_state):
    """Integrate from ``state_t[0]`` to ``t_end`` (s) in steps of ``dt``.

    State (updated in place): ``servo`` (N,) servo output angles, ``joint`` (N,) joint angles
    (they differ only through backlash), ``pose`` (3,) head tip x, y (m) and heading (rad) in
    the container frame, ``twist`` (3 + N,) last solution (warm start). Commands: ``cmd`` (K, N)
    held from ``cmd_t[k]`` to ``cmd_t[k+1]`` (before ``cmd_t[0]`` the servos hold).
    Physics: servo ``tau`` (s), ``vmax`` (rad/s), gear ``backlash`` width (rad), motor
    ``torque_limit`` (N m, inf = none), an external force (``ext_wx``, ``ext_wy``) N in the
    container (world) frame applied at (``ext_seg``, ``ext_s``) (the tether pulls towards -x).
    Outputs at times ``out_t`` (in (start, t_end]) are linearly interpolated between steps:
    joint angles, head pose, motor torques (N m) and joint rates of the step; ``out_resid``
    gets the balance residual; ``stats`` (5,) int64 counts trial evaluations, balance solves,
    solves that needed the continuation ladder, torque-limit steps left without a consistent
    stalled set and their stalled joints. ``limit_state`` (2, N) carries the torque limit's
    stalled set (row 0: +-1 stalled, 0 free) and the stalled joints' rates (row 1) from call to
    call. Returns the number of outputs written.
    """
    n = servo.size
    m = seg_len.size
    t = state_t[0]
    k_cmd = -1
    n_out = 0
    n_total_out = out_t.size
    while n_out < n_total_out and out_t[n_out] <= t:
        n_out += 1
    first_out = n_out
    phi = np.zeros(m - 1)
    rates = np.zeros(m - 1)
    torques = np.zeros(m - 1)
    new_servo = np.zeros(n)
    new_joint = np.zeros(n)
    no_passive = np.zeros(0, dtype=np.int64)
    no_targets = np.zeros(0)
    x0 = np.zeros(3)
    prev_twist = np.zeros(3)
    have_prev = False
    prev_new_frame = False
    prev_rates = np.zeros(m - 1)
    # torque limit: stalled set (+-1, 0 free) and stalled joint rates, kept between calls
    sat_sign = limit_state[0]
    sat_rate = limit_state[1]
    prev_rnorm = 0.0
    while t < t_end - 1e-12:
        h_step = min(dt, t_end - t)
        k_before = k_cmd
        while k_cmd + 1 < cmd_t.size and cmd_t[k_cmd + 1] <= t + 1e-9:
            k_cmd += 1
        new_frame = k_cmd != k_before
        for i in range(n):
            target = servo[i] if k_cmd < 0 else cmd[k_cmd, i]
            new_servo[i] = servo_step(servo[i], target, h_step, tau, vmax)
            half = 0.5 * backlash
            new_joint[i] = min(max(joint[i], new_servo[i] - half), new_servo[i] + half)
        for i in range(n):
            j = motor_joint[i] - 1
            phi[j] = 0.5 * (joint[i] + new_joint[i])
            rates[j] = (new_joint[i] - joint[i]) / h_step
        h, px, py = chain_geometry(phi, seg_len)
        # external force (world frame), seen in the head frame at mid-step
        th_mid = pose[2] + 0.5 * twist[2] * h_step
        c_mid, s_mid = math.cos(th_mid), math.sin(th_mid)
        efx = ext_wx * c_mid + ext_wy * s_mid
        efy = -ext_wx * s_mid + ext_wy * c_mid
        # predictor: within a frame the twist changes smoothly (extrapolate); when a new
        # command starts, the joint rates jump: the balance is homogeneous of degree one in
        # the rates, so scale the last twist by the change of the rates' size instead
        rnorm = 0.0
        for j in range(m - 1):
            rnorm += rates[j] * rates[j]
        rnorm = math.sqrt(rnorm)
        # (linear extrapolation only from two steps of the same frame: across a command
        # switch it doubled the jump and started Newton far off)
        if have_prev and not (new_frame or prev_new_frame):
            for i in range(3):
                x0[i] = 2.0 * twist[i] - prev_twist[i]
        elif not (have_prev and _tangent_predict(twist, prev_rates, rates, h, px, py, seg_len,
                                                 gl_s, gl_w, coeffs, eps, efx, efy, ext_seg,
                                                 ext_s, x0)):
            for i in range(3):
                x0[i] = twist[i] * (rnorm / prev_rnorm if prev_rnorm > 0.0 else 1.0)
        x, resid = solve_balance(x0, rates, no_passive, no_targets, h, px, py, seg_len, gl_s,
                                 gl_w, coeffs, eps, efx, efy, ext_seg, ext_s, torques, stats,
                                 3.0 * vmax, twist)
        if torque_limit < np.inf:
            x, resid = _limit_torques(x, resid, n, motor_joint, torque_limit, torques, rates,
                                      h, px, py, seg_len, gl_s, gl_w, coeffs, eps, efx, efy,
                                      ext_seg, ext_s, stats, vmax, servo, joint, new_servo,
                                      new_joint, h_step, sat_sign, sat_rate, twist)
        old_pose0 = pose[0]
        old_pose1 = pose[1]
        old_pose2 = pose[2]
        _se2_step(pose, x[0], x[1], x[2], h_step)
        t_new = t + h_step
        while n_out < n_total_out and out_t[n_out] <= t_new + 1e-12:
            a = (out_t[n_out] - t) / h_step
            for i in range(n):
                out_joint[n_out, i] = (1.0 - a) * joint[i] + a * new_joint[i]
                out_torque[n_out, i] = torques[motor_joint[i] - 1]
                out_rate[n_out, i] = rates[motor_joint[i] - 1]
            out_pose[n_out, 0] = (1.0 - a) * old_pose0 + a * pose[0]
            out_pose[n_out, 1] = (1.0 - a) * old_pose1 + a * pose[1]
            out_pose[n_out, 2] = (1.0 - a) * old_pose2 + a * pose[2]
            out_resid[n_out] = resid
            n_out += 1
        for i in range(n):
            servo[i] = new_servo[i]
            joint[i] = new_joint[i]
        for i in range(3):
            prev_twist[i] = twist[i]
            twist[i] = x[i]
        have_prev = True
        prev_new_frame = new_frame
        prev_rates[:] = rates
        prev_rnorm = 0.0
        for j in range(m - 1):
            prev_rnorm += rates[j] * rates[j]
        prev_rnorm = math.sqrt(prev_rnorm)
        t = t_new
    state_t[0] = t
    return n_out - first_out
