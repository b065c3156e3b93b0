"""Contact-law variants (CONTRACT §9): the seed group's sliding friction and rolling
resistance (cdt, epsd) against analytic single-sphere motions, the default law unchanged,
and bad law inputs refused before any work."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from sandswim_core.errors import ConfigError, UserError
from sim_node.dem import DemParams, DemSystem
from sim_node.dem.params import UnstableTimeStep
from sim_node.dem.swim import contact_overrides

from .make_default_law_golden import golden_run

GOLDEN = Path(__file__).parents[1] / "data" / "dem_default_law_golden.npz"


def test_default_law_gives_the_numbers_of_the_engine_before_the_variants():
    """Bit for bit: the golden file was written by commit 4fce6b3 (no variants) on this
    project's host (make_default_law_golden.py); a bed falling in 2 chunks with halos and
    walls, then a box ploughing through it."""
    ref = np.load(GOLDEN)
    now = golden_run()
    for name in ref.files:
        np.testing.assert_array_equal(now[name], ref[name], err_msg=name)


def _sphere_on_floor(params: DemParams, v, w):
    """One sphere resting on the floor (at its equilibrium overlap) with velocity ``v`` (m/s)
    and spin ``w`` (rad/s)."""
    r = params.diameter / 2
    m = params.sphere_mass(params.diameter)
    delta = (m * params.gravity / params.k) ** (2 / 3)
    lx, ly = params.container
    s = DemSystem(np.array([[0.02, ly / 2, r - delta]]), np.array([r]), params,
                  velocities=np.array([v], float), threads=1)
    s.w[0] = w
    return s, r


@pytest.mark.parametrize("law,rel", [("cdt", 0.03), ("epsd", 0.05)])
def test_rolling_sphere_stops_at_the_analytic_distance(law, rel):
    """A sphere rolling without slip under a constant rolling torque M = mu_r r m g loses its
    kinetic energy 7/10 m v0^2 over d = 0.7 v0^2 / (mu_r g)."""
    v0, mu_r = 0.1, 0.1
    p = DemParams(rolling=law, mu_r=mu_r, container=(0.3, 0.05))
    r = p.diameter / 2
    s, _ = _sphere_on_floor(p, (v0, 0, 0), (0, v0 / r, 0))
    x0 = s.x[0, 0]
    s.run(20000)  # 0.2 s: the stop takes 1.4 v0/(mu_r g) = 0.14 s
    d = 0.7 * v0 ** 2 / (mu_r * p.gravity)
    assert s.x[0, 0] - x0 == pytest.approx(d, rel=rel)
    assert abs(s.v[0, 0]) < 2e-3 * v0


def test_free_rolling_sphere_does_not_stop():
    """Without rolling resistance the same sphere rolls on (control case)."""
    v0 = 0.1
    p = DemParams(container=(0.3, 0.05))
    r = p.diameter / 2
    s, _ = _sphere_on_floor(p, (v0, 0, 0), (0, v0 / r, 0))
    s.run(20000)
    assert s.v[0, 0] > 0.95 * v0


@pytest.mark.parametrize("tangential", ["sliding", "history"])
def test_sliding_friction_gives_the_analytic_deceleration(tangential):
    """A sphere launched without spin slides at deceleration mu g until it rolls, at 5/7 of
    its speed, after t* = 2 v0 / (7 mu g)."""
    v0, mu = 0.5, 0.3
    p = DemParams(tangential=tangential, mu_pw=mu, container=(0.3, 0.05))
    s, r = _sphere_on_floor(p, (v0, 0, 0), (0, 0, 0))
    t_star = 2 * v0 / (7 * mu * p.gravity)
    half = int(round(0.5 * t_star / p.dt))
    s.run(half)
    decel = (v0 - s.v[0, 0]) / (half * p.dt)
    assert decel == pytest.approx(mu * p.gravity, rel=0.01)
    s.run(2 * half + 2000)
    assert s.v[0, 0] == pytest.approx(5 / 7 * v0, rel=0.01)
    assert s.w[0, 1] * r == pytest.approx(s.v[0, 0], rel=0.01)  # rolling, no slip


def test_sliding_law_has_no_spring():
    """The sliding law keeps no tangential history (the seed's F_s = mu F_n)."""
    p = DemParams(tangential="sliding", container=(0.3, 0.05))
    s, r = _sphere_on_floor(p, (0.2, 0, 0), (0, 0, 0))
    s.run(500)
    assert not s.whist.any()
    h = DemParams(container=(0.3, 0.05))
    s2, _ = _sphere_on_floor(h, (0.2, 0, 0), (0, 0, 0))
    s2.run(500)
    assert np.abs(s2.whist).max() > 0


def test_every_law_is_named():
    p = DemParams(tangential="sliding", rolling="epsd", mu_r=0.2)
    assert p.law_name == "sliding+epsd(0.2)"
    assert p.law["rolling"] == "epsd" and p.law["mu_r"] == 0.2
    assert DemParams().law_code == 0 and DemParams().law_name == "history"


@pytest.mark.parametrize("params,message", [
    ({"tangential": "spring"}, "tangential law 'spring': unknown"),
    ({"rolling": "cdt2"}, "rolling law 'cdt2': unknown"),
    ({"mu_r": -0.1}, "mu_r = -0.1"),
    ({"mu_pb": -0.2}, "mu_pb = -0.2"),
    ({"k": 1e8}, "time step 1e-05 s is too long"),
    ({"rolling": "epsd", "mu_r": 0.9, "k": 1e7}, "epsd rolling spring"),
    ({"friction": 0.3}, "dem.params.friction: not a contact parameter"),
])
def test_bad_law_inputs_are_refused_in_one_line(params, message):
    """The run config's ``dem: {params: ...}`` is checked before any bed is loaded."""
    with pytest.raises((UserError, UnstableTimeStep)) as err:
        contact_overrides({"params": params})
    text = str(err.value)
    assert message in text and "\n" not in text, text


def test_epsd_history_is_carried_and_dropped_with_the_law():
    """epsd keeps a rolling spring per contact (history 6 floats wide); switching the law of
    a running system gives its contacts the history the new law needs."""
    p = DemParams(rolling="epsd", mu_r=0.2, container=(0.3, 0.05))
    r = p.diameter / 2
    s, _ = _sphere_on_floor(p, (0.05, 0, 0), (0, 0.05 / r, 0))
    s.run(300)
    assert s.whist.shape[-1] == 6 and np.abs(s.whist[0, 4, 3:]).max() > 0
    s.params = s.params.replace(rolling="none")
    s.run(10)
    assert s.whist.shape[-1] == 3
    assert math.isfinite(s.x[0, 0])


@pytest.mark.parametrize("law", [dict(tangential="sliding", rolling="cdt", mu_r=0.3),
                                 dict(rolling="epsd", mu_r=0.3)])
def test_variant_pair_contact_conserves_momentum_and_angular_momentum(law):
    """An offset impact of two spinning spheres: the rolling torque on one is minus that on the
    other, so linear and angular momentum stay as they were; the rolling resistance slows the
    relative spin."""
    from .test_contact import D, _collide

    p = DemParams(gravity=0.0, dt=2e-6, mu_pp=0.5).replace(**law)
    spin = np.array([[0.0, 0.0, 200.0], [0.0, 0.0, -200.0]])
    s, p0, steps = _collide(1.0, p, offset_y=0.4 * D, spin=spin)
    assert steps > 10
    np.testing.assert_allclose((s.mass[:, None] * s.v).sum(0), p0, atol=1e-15)
    x0 = np.array([[0.05, 0.05, 0.05], [0.05 + D + 0.2e-3, 0.05 + 0.4 * D, 0.05]])
    v0 = np.array([[0.5, 0, 0], [-0.5, 0, 0]])
    inertia = 1.0 / s.inv_i
    L0 = np.cross(x0, s.mass[:, None] * v0).sum(0) + (inertia[:, None] * spin).sum(0)
    L1 = np.cross(s.x, s.mass[:, None] * s.v).sum(0) + (inertia[:, None] * s.w).sum(0)
    np.testing.assert_allclose(L1, L0, atol=1e-9 * np.abs(L0).max())
    free = DemParams(gravity=0.0, dt=2e-6, mu_pp=0.5).replace(
        tangential=law.get("tangential", "history"))
    s_free, _, _ = _collide(1.0, free, offset_y=0.4 * D, spin=spin)
    assert abs(s.w[0, 2] - s.w[1, 2]) < abs(s_free.w[0, 2] - s_free.w[1, 2])


def test_the_shipped_preset_loads_as_the_defaults(tmp_path, monkeypatch):
    """``DemParams.from_preset`` (``python -m sim_node.dem.prepare``, ``sandswim calibrate``)
    reads the shipped preset as the dataclass defaults. Its ``k: 2.0e5`` is a string to PyYAML
    (YAML 1.1 wants a signed exponent), which once made every from_preset call fail; a value
    that is not a number at all is refused naming the key."""
    import dataclasses

    import sandswim_core.config as config

    p = DemParams.from_preset("dem-plastic-6mm")
    assert isinstance(p.k, float) and p == dataclasses.replace(DemParams(), name=p.name)
    (tmp_path / "bad-dem.yaml").write_text("name: bad-dem\nmodel: dem\nk: stiff\n")
    monkeypatch.setattr(config, "PRESET_DIR", tmp_path)
    with pytest.raises(ConfigError, match="k = 'stiff'"):
        DemParams.from_preset("bad-dem")
