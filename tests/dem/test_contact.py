"""Two-sphere collisions against the Hertz (Kuwabara-Kono damped) solution; time-step check."""
from __future__ import annotations

import math

import numpy as np
import pytest

from sim_node.dem import DemParams, DemSystem, UnstableTimeStep

D = 0.00587


def _collide(v_rel: float, params: DemParams, offset_y: float = 0.0, spin=None):
    """Head-on (or offset) collision of two equal spheres in free space; returns the system
    after separation and the number of steps in contact."""
    r = D / 2
    gap = 0.2e-3
    x = np.array([[0.05, 0.05, 0.05], [0.05 + 2 * r + gap, 0.05 + offset_y, 0.05]])
    v = np.array([[v_rel / 2, 0, 0], [-v_rel / 2, 0, 0]])
    s = DemSystem(x, [r, r], params, velocities=v, walls=False, threads=1)
    if spin is not None:
        s.w[:] = spin
    p0 = (s.mass[:, None] * s.v).sum(0)
    in_contact = 0
    steps_to_contact = int(math.ceil(gap / v_rel / params.dt)) + 1
    s.run(steps_to_contact)
    for _ in range(20000):
        s.run(1)
        d = np.linalg.norm(s.x[0] - s.x[1])
        if d < s.rad.sum():
            in_contact += 1
        elif in_contact:
            break
    return s, p0, in_contact


def _hertz_restitution(v: np.ndarray, k: float, gn: float, m_eff: float) -> tuple[np.ndarray, np.ndarray]:
    """RK4 of m* d'' = -max(0, k d^1.5 + G_n d' d^0.5) from d = 0, d' = v: (e, contact time)."""
    h = 2e-8
    d = np.zeros_like(v)
    dv = v.copy()
    t = np.zeros_like(v)
    done = np.zeros(v.shape, bool)
    e = np.zeros_like(v)

    def acc(d, dv):
        dp = np.maximum(d, 0.0)
        return -np.maximum(k * dp ** 1.5 + gn * dv * np.sqrt(dp), 0.0) / m_eff

    for _ in range(200000):
        k1v, k1a = dv, acc(d, dv)
        k2v, k2a = dv + 0.5 * h * k1a, acc(d + 0.5 * h * k1v, dv + 0.5 * h * k1a)
        k3v, k3a = dv + 0.5 * h * k2a, acc(d + 0.5 * h * k2v, dv + 0.5 * h * k2a)
        k4v, k4a = dv + h * k3a, acc(d + h * k3v, dv + h * k3a)
        d = d + h / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
        dv = dv + h / 6 * (k1a + 2 * k2a + 2 * k3a + k4a)
        t = np.where(done, t, t + h)
        newly = (~done) & (d <= 0)
        e = np.where(newly, -dv / v, e)
        done |= newly
        if done.all():
            break
    return e, t


@pytest.mark.parametrize("gn", [5.0])
def test_restitution_matches_hertz_and_falls_with_speed(gn):
    p = DemParams(G_n=gn, gravity=0.0, dt=2e-6)
    speeds = np.array([0.5, 1.0, 2.0, 3.0])
    m = p.density * math.pi / 6 * D ** 3
    e_ref, tc_ref = _hertz_restitution(speeds, p.k, gn, m / 2)
    e_sim = []
    for v, tc in zip(speeds, tc_ref):
        s, p0, n_contact = _collide(v, p)
        v_after = s.v[1, 0] - s.v[0, 0]
        e_sim.append(v_after / v)
        # momentum conserved exactly (equal and opposite pair forces)
        p1 = (s.mass[:, None] * s.v).sum(0)
        assert np.allclose(p1, p0, atol=1e-15 + 1e-12 * np.abs(p0).max())
        assert n_contact * p.dt == pytest.approx(tc, rel=0.05)
    e_sim = np.array(e_sim)
    assert np.allclose(e_sim, e_ref, atol=0.01), (e_sim, e_ref)
    # Kuwabara-Kono damping: restitution falls with impact speed, and is well below 1
    assert np.all(np.diff(e_sim) < 0)
    assert 0.3 < e_sim.min() and e_sim.max() < 0.99


def test_elastic_contact_time_is_hertz():
    """Without damping e = 1 and the contact lasts 2.9432 d_max / v (Hertz)."""
    p = DemParams(G_n=0.0, gravity=0.0, dt=1e-6)
    v = 1.0
    s, _, n_contact = _collide(v, p)
    assert (s.v[1, 0] - s.v[0, 0]) / v == pytest.approx(1.0, abs=2e-3)
    m = p.density * math.pi / 6 * D ** 3
    assert n_contact * p.dt == pytest.approx(p.contact_time(v, m / 2), rel=0.01)


def test_default_step_resolves_contact():
    """The contract's dt = 1e-5 s gives restitution within 3 % of the fine-step value."""
    p = DemParams(gravity=0.0)
    s_coarse, _, _ = _collide(1.0, p)
    s_fine, _, _ = _collide(1.0, p.replace(dt=1e-6))
    e_c = s_coarse.v[1, 0] - s_coarse.v[0, 0]
    e_f = s_fine.v[1, 0] - s_fine.v[0, 0]
    assert e_c == pytest.approx(e_f, rel=0.03)


def test_oblique_collision_conserves_angular_momentum_and_friction_spins():
    """Offset impact with friction: spheres start spinning, total angular momentum conserved."""
    p = DemParams(gravity=0.0, dt=2e-6, mu_pp=0.5)
    s, _, _ = _collide(1.0, p, offset_y=0.4 * D)
    assert np.abs(s.w).max() > 1.0  # rad/s: tangential force acted

    def ang_mom(sys_):
        L = np.cross(sys_.x, sys_.mass[:, None] * sys_.v).sum(0)
        return L + ((1.0 / sys_.inv_i)[:, None] * sys_.w).sum(0)

    x = np.array([[0.05, 0.05, 0.05], [0.05 + D + 0.2e-3, 0.05 + 0.4 * D, 0.05]])
    m = s.mass
    L0 = np.cross(x, m[:, None] * np.array([[0.5, 0, 0], [-0.5, 0, 0]])).sum(0)
    assert np.allclose(ang_mom(s), L0, atol=1e-9 * max(1e-9, np.abs(L0).max()) + 1e-14)


def test_unstable_time_step_is_refused():
    p = DemParams()
    with pytest.raises(UnstableTimeStep, match="too long"):
        DemSystem(np.zeros((1, 3)) + 0.01, [D / 2], p.replace(dt=2e-4))
    assert p.check_time_step() == p.dt


def test_history_survives_rebuilds_and_reordering():
    """Rebuilding the neighbour list (re-sorting) every step changes nothing, also when the
    pair changes owner (the spring changes sign) as the spheres slide across a cell boundary."""
    p = DemParams(gravity=0.0, dt=5e-6, mu_pp=0.5)
    r = D / 2
    cell = 2 * r + p.skin
    xd = 0.04  # a far-away sphere that fixes the grid origin
    x0 = xd + cell + 1e-7  # the pair starts just inside the second cell column
    x = np.array([[x0, 0.05, 0.05], [x0, 0.05 + 2 * r - 2e-5, 0.05], [xd, 0.08, 0.05],
                  [xd + 4 * cell, 0.08, 0.05]])
    v = np.zeros((4, 3))
    v[0, 0], v[1, 0] = 0.2, -0.2
    a = DemSystem(x, [r] * 4, p, velocities=v, walls=False, threads=1)
    b = DemSystem(x, [r] * 4, p, velocities=v, walls=False, threads=1)
    owner_before = list(b.ids).index(0) < list(b.ids).index(1)
    for _ in range(40):
        a.run(1)
        b.run(1)
        b.rebuild()
    owner_after = list(b.ids).index(0) < list(b.ids).index(1)
    assert owner_before != owner_after  # the pair did change owner
    assert np.abs(a.hist).max() > 1e-6
    np.testing.assert_allclose(a.positions_by_id(), b.positions_by_id(), rtol=0, atol=1e-13)
    wa = np.empty_like(a.w); wa[a.ids] = a.w
    wb = np.empty_like(b.w); wb[b.ids] = b.w
    np.testing.assert_allclose(wa, wb, rtol=1e-9, atol=1e-12)


def test_chunked_force_loop_matches_the_serial_one():
    """The parallel force loop's chunks and halos (pairs whose partner lies beyond a chunk go to
    its halo, added to the particle in the integrator) give the serial result, and the halos
    are really used."""
    from sim_node.dem import standard_bed

    x, r, p = standard_bed(1500, layers=8, seed=3)
    serial = DemSystem(x, r, p, threads=1)
    chunked = DemSystem(x, r, p, threads=1, chunks=7)
    assert len(chunked.cb) == 8 and chunked.hoff[-1] > 0
    for _ in range(3):  # the lattice falls and packs: contacts, rebuilds, walls
        serial.run(700)
        chunked.run(700)
    assert serial.rebuilds > 2 and np.linalg.norm(serial.v, axis=1).max() > 0.05
    np.testing.assert_allclose(chunked.positions_by_id(), serial.positions_by_id(), rtol=0, atol=1e-12)
    np.testing.assert_allclose(chunked.wall_force_sum, serial.wall_force_sum, rtol=1e-9)


@pytest.mark.parametrize("with_body", [False, True], ids=["bed", "bed+body"])
def test_thread_team_matches_the_thread_pool(monkeypatch, with_body):
    """The persistent thread team (team.py: spin barriers, fixed chunks per thread) steps a
    falling, packing bed exactly as numba's thread pool does (rebuilds and walls included),
    and so with a small sphere ploughing through it (body contacts, body-list rebuilds, force trace)."""
    from sim_node.dem import Body, standard_bed, team

    monkeypatch.setattr(team, "usable", lambda n: True)  # the team even on a 1-core machine
    x, r, p = standard_bed(1500, layers=8, seed=3)
    lo, hi = x.min(axis=0), x.max(axis=0)

    def bodies():
        if not with_body:
            return None
        gap = lo + 0.0064 * np.array([2.5, 2.5, 1.5])  # a hole of the starting lattice
        return [Body("sphere", 0.002, gap, velocity=(0.4, 0.1, 0.0), name="probe")]

    pool = DemSystem(x, r, p, threads=2, chunks=7, bodies=bodies())  # threads own 4 and 3 chunks
    pool.persistent_threads = False
    crew = DemSystem(x, r, p, threads=2, chunks=7, bodies=bodies())
    calls = []
    real_shared = team.shared
    monkeypatch.setattr(team, "shared", lambda n: calls.append(n) or real_shared(n))
    traces = []
    for system in (pool, crew):
        trace = np.zeros((2100, 1, 6))
        for part in range(3):
            system.run(700, trace=trace[700 * part:] if with_body else None)
        traces.append(trace)
    assert calls and set(calls) == {2}, "the team path was not taken"
    assert crew.rebuilds > 2 and np.linalg.norm(crew.v, axis=1).max() > 0.05
    if with_body:
        assert np.abs(traces[1][:, 0, :3]).max() > 0.01  # the probe really pushed particles
    for name in ("x", "v", "w", "hist", "whist", "wall_force_sum", "bhist", "bforce_sum", "bcen"):
        np.testing.assert_array_equal(getattr(crew, name), getattr(pool, name), err_msg=name)
    np.testing.assert_array_equal(traces[1], traces[0])
