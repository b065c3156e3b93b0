"""Rigid bodies in the bed: Newton's third law, momentum of a free body, save/reload."""
from __future__ import annotations

import numpy as np
import pytest

from sim_node.dem import BedFileError, Body, DemParams, DemSystem, standard_bed
from sim_node.dem import kernels as K


def _bed_with_block(rng_seed=2):
    x, r, p = standard_bed(600, layers=6, seed=rng_seed)
    s = DemSystem(x, r, p, threads=1)
    s.run(8000)
    top = s.surface_height(0.9)
    lx, ly = p.container
    seg = Body("box", (0.0686, 0.028, 0.054), centre=(lx / 2, ly / 2, top - 0.01),
               rot=np.array([[np.cos(0.3), -np.sin(0.3), 0], [np.sin(0.3), np.cos(0.3), 0], [0, 0, 1]]),
               velocity=(0.1, 0.02, -0.05), omega=(0.0, 0.0, 1.0))
    s.set_bodies([seg])
    return s


def test_newton_third_law_on_a_segment():
    """Every body-particle contact puts equal and opposite forces on the body and the particle;
    the body's torque about its centre equals the moment of the particles' reactions."""
    s = _bed_with_block()
    s.run(200)  # the segment ploughs into the bed
    # the default law, and the variants (their rolling torque has its reaction on the body)
    for p in (s.params, s.params.replace(tangential="sliding", rolling="cdt", mu_r=0.3),
              s.params.replace(rolling="epsd", mu_r=0.3)):
        cand_f = np.zeros_like(s.cand_f)
        bhist = np.zeros(s.bhist.shape[:2] + (p.history_width,))
        bhist[..., :3] = s.bhist[..., :3]
        bhist[..., 3:] = 1e-6  # an epsd spring already loaded (clipped to the plastic limit)
        K.body_forces(s.x, s.v, s.w, s.rad, cand_f, s.bshape, s.bhalf, s.brot, s.bcen, s.bvel,
                      s.bomega, s.cand, s.cand_body, s.ncand, bhist, s.bforce_chunks, p.k,
                      p.G_n, p.kt, p.G_t, p.mu_pb, p.dt, s.bforce_chunks.shape[0], p.law_code,
                      p.law_params)
        f_i = np.zeros_like(s.x)
        t_i = np.zeros_like(s.x)
        K.add_body_forces(f_i, t_i, s.cand, cand_f, s.ncand)
        body = s.bforce_chunks.sum(0)[0]
        on_particles = f_i.sum(0)
        assert np.abs(body[:3]).max() > 0.05  # N: really in contact
        np.testing.assert_allclose(body[:3], -on_particles, rtol=1e-10, atol=1e-12)
        # angular momentum balance about the body centre: sum (x_i - c) x F_i + T_i = -T_body
        moment = np.cross(s.x - s.bcen[0], f_i).sum(0) + t_i.sum(0)
        np.testing.assert_allclose(body[3:], -moment, rtol=1e-8, atol=1e-10)


def test_free_ball_impact_conserves_momentum():
    """A free sphere hits a free cluster with no gravity and no walls: total momentum kept."""
    p = DemParams(gravity=0.0)
    a = 0.0064
    g = np.stack(np.meshgrid(np.arange(5), np.arange(5), np.arange(3), indexing="ij"), -1).reshape(-1, 3)
    x = g * a + 0.05
    r = np.full(len(x), 0.5 * p.diameter)
    ball = Body("sphere", [0.03175], centre=(0.05 + 2 * a, 0.05 + 2 * a, 0.05 + 2 * a + 0.035),
                velocity=(0.0, 0.3, -1.4), free=True, mass=0.385)
    s = DemSystem(x, r, p, bodies=[ball], walls=False, threads=1)
    m = s.mass
    p0 = (m[:, None] * s.v).sum(0) + 0.385 * s.bvel[0]
    s.run(3000)
    p1 = (m[:, None] * s.v).sum(0) + 0.385 * s.bvel[0]
    assert np.linalg.norm(s.v, axis=1).max() > 0.1  # the cluster was hit
    np.testing.assert_allclose(p1, p0, rtol=0, atol=1e-9)


def test_save_and_reload_bed(tmp_path):
    s = _bed_with_block()
    path = tmp_path / "bed.npz"
    s.save(path, note="test")
    t = DemSystem.load(path)
    np.testing.assert_allclose(t.positions_by_id(), s.positions_by_id())
    assert t.bodies[0].shape == "box" and t.n == s.n
    np.testing.assert_allclose(t.bcen, s.bcen)
    assert str(t.extra["note"]) == "test"
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(BedFileError, match="cannot read"):
        DemSystem.load(bad)


def _as_format_1(path, out):
    """Rewrite a saved bed in format 1 (neighbour list in padded rows, as beds saved before the
    compressed-row list)."""
    d = dict(np.load(path, allow_pickle=False))
    nstart, pj, hist = d.pop("nstart"), d.pop("pj"), d.pop("hist")
    nn = np.diff(nstart)
    width = max(int(nn.max()), 1) + 3
    nbr = np.zeros((len(nn), width), np.int32)
    phist = np.zeros((len(nn), width, 3))
    for i in range(len(nn)):
        nbr[i, :nn[i]] = pj[nstart[i]:nstart[i + 1]]
        phist[i, :nn[i]] = hist[nstart[i]:nstart[i + 1]]
    d.update(format=np.array("sandswim-dem-1"), nbr=nbr, nn=nn.astype(np.int32), hist=phist)
    np.savez(out, **d)


def test_reloaded_bed_resumes_exactly_with_its_contact_history(tmp_path):
    """A bed saved mid-run continues as if it had not been stopped: the tangential springs
    (contact history) come back with it, also from a format-1 file (padded rows)."""
    from sim_node.dem import standard_bed

    x, r, p = standard_bed(600, layers=6, seed=5)
    s = DemSystem(x, r, p.replace(mu_pp=0.5), threads=1)
    s.run(2500)  # fallen and packed: many sticking contacts
    s.rebuild()  # list built from the saved positions, as the reloaded one will be
    assert np.count_nonzero(np.abs(s.hist).sum(1)) > 100
    path = tmp_path / "bed.npz"
    s.save(path)
    old = tmp_path / "bed-format-1.npz"
    _as_format_1(path, old)
    a, b = DemSystem.load(path, threads=1), DemSystem.load(old, threads=1)
    np.testing.assert_array_equal(a.hist, s.hist)
    np.testing.assert_array_equal(b.hist, s.hist)
    for t in (s, a, b):
        t.run(400)
    np.testing.assert_array_equal(a.positions_by_id(), s.positions_by_id())
    np.testing.assert_array_equal(b.positions_by_id(), s.positions_by_id())
    # and without its springs the same bed goes elsewhere (the check above can fail)
    c = DemSystem.load(path, threads=1)
    c.hist[:] = 0.0
    c.run(400)
    assert np.abs(c.positions_by_id() - s.positions_by_id()).max() > 1e-9


def test_cylinder_closest_point():
    """Joint cylinders (axis = local z): signed distance and outward normal outside and inside,
    on the side and at the caps, for a tilted cylinder."""
    c = np.cos(0.4)
    s_ = np.sin(0.4)
    rot = np.array([[c, 0.0, s_], [0.0, 1.0, 0.0], [-s_, 0.0, c]])  # tilted about y
    half = np.array([0.01, 0.01, 0.02])  # radius 1 cm, length 4 cm
    cen = np.array([0.1, 0.2, 0.3])
    cases = [  # local point, expected distance, expected local normal
        ((0.03, 0.0, 0.005), 0.02, (1.0, 0.0, 0.0)),
        ((0.0, -0.015, -0.01), 0.005, (0.0, -1.0, 0.0)),
        ((0.004, 0.003, 0.05), 0.03, (0.0, 0.0, 1.0)),
        ((0.02, 0.0, -0.03), np.hypot(0.01, 0.01), (np.sqrt(0.5), 0.0, -np.sqrt(0.5))),
        ((0.008, 0.0, 0.0), -0.002, (1.0, 0.0, 0.0)),      # inside, near the side
        ((0.0, 0.001, -0.019), -0.001, (0.0, 0.0, -1.0)),  # inside, near the bottom cap
    ]
    for local, dist, normal in cases:
        p = cen + rot @ np.array(local)
        qx, qy, qz, nx, ny, nz, d = K._body_closest(K.SHAPE_CYLINDER, half, rot, cen, *p)
        assert d == pytest.approx(dist, abs=1e-12)
        np.testing.assert_allclose([nx, ny, nz], rot @ np.array(normal), atol=1e-12)
        # the closest point lies on the surface, |d| away along the normal
        np.testing.assert_allclose(p - np.array([qx, qy, qz]), d * np.array([nx, ny, nz]), atol=1e-12)
