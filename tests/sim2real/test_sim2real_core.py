"""Building blocks of the diagnosis: noise estimate, alignment, replay shortcuts, observables,
input errors."""
from __future__ import annotations

import math

import numpy as np
import pytest

from sandswim_core.config import default_config
from sandswim_core.measures import noise_sigma
from sim2real import Recording, RecordingError, Replayer, residual
from sim2real.coords import ParamSpec
from sim2real.search import parabolic_min, profile_ci
from sim2real.observables import estimate_delay, run_observables
from sim2real.replay import Alignment, Prediction, rigid_align
from sim2real.synthetic import make_recording
from sim_node.effects import effect


@pytest.fixture(scope="module")
def rec():
    return make_recording(1.5, cycles=2, noise=0.0, seed=0)


def test_noise_is_estimated_from_the_data(rec):
    from sim2real.problem import Problem

    for sigma, seed in ((0.0003, 5), (0.001, 6)):
        noisy = make_recording(1.5, cycles=2, noise=sigma, seed=seed)
        # from the residual of the nominal replay: the servo staircase's jerk cancels
        assert Problem([noisy]).sigma[0] == pytest.approx(sigma, rel=0.15)
        # from the raw tracks: an upper bound (the staircase adds real jerk)
        assert noise_sigma(noisy.head) >= 0.9 * sigma
    assert Problem([rec]).sigma[0] < 0.00012      # noise-free: the model-resolution floor


def test_rigid_align_undoes_a_placement_error(rec):
    al = Alignment(0.05, np.array([0.02, -0.01]))
    moved = Prediction(al.apply(rec.head), al.apply(rec.tail))
    back = rigid_align(moved, rec.head, rec.tail)
    assert np.allclose(back.apply(moved.head), rec.head, atol=1e-9)
    assert np.allclose(back.apply(moved.tail), rec.tail, atol=1e-9)


@pytest.mark.parametrize("fx", [effect("command_latency", delay=0.05),
                                effect("camera_scale", scale=1.04)])
def test_post_physics_shortcut_matches_the_simulator(rec, fx):
    rp = Replayer([rec])
    fast = rp.predict(0, [fx], fast=True)
    exact = rp.predict(0, [fx], fast=False)
    nominal = rp.predict(0, [], fast=True)
    assert np.max(np.abs(fast.head - exact.head)) < 2e-4
    assert np.max(np.abs(fast.tail - exact.tail)) < 2e-4
    # and the effect is not nothing
    assert np.max(np.abs(nominal.head - exact.head)) > 2e-3


def test_replay_of_own_commands_matches_the_recording(rec):
    rp = Replayer([rec])
    res = residual(rec, rp.predict(0, []))
    assert math.sqrt(res.mean_sq) < 1e-4     # fit step (2 ms) vs the recording's 4 ms step
    assert abs(res.alignment.angle) < 1e-3


def test_replays_are_shared_by_content_not_by_measurement(rec, monkeypatch):
    """The process-wide replay cache: another recording with the same commands and config
    (different measured tracks) gets the same replays without simulating; other commands,
    effects or step do not hit; SANDSWIM_DIAGNOSE_CACHE=0 turns it off."""
    from sim2real import replay

    replay.clear_shared_cache()
    fx = [effect("tether_drag", force=0.5)]
    first = Replayer([rec])
    a = first.predict(0, fx)
    assert (first.n_sims, first.n_shared) == (1, 0)
    other = Recording("other", rec.config, rec.commands_t, rec.commands, rec.head_t,
                      rec.head + 0.001, rec.tail_t, rec.tail - 0.001)
    again = Replayer([other])
    b = again.predict(0, fx)
    assert (again.n_sims, again.n_shared) == (0, 1)
    assert np.array_equal(a.head, b.head) and np.array_equal(a.tail, b.tail)
    fresh = Replayer([other], shared=False).predict(0, fx)
    assert np.array_equal(fresh.head, b.head) and np.array_equal(fresh.tail, b.tail)
    for rp, f in ((Replayer([other], dt=0.001), fx),
                  (Replayer([other]), [effect("tether_drag", force=0.6)]),
                  (Replayer([Recording("moved", rec.config, rec.commands_t, rec.commands + 0.01,
                                       rec.head_t, rec.head, rec.tail_t, rec.tail)]), fx)):
        rp.predict(0, f)
        assert (rp.n_sims, rp.n_shared) == (1, 0)
    monkeypatch.setenv("SANDSWIM_DIAGNOSE_CACHE", "0")
    off = Replayer([other])
    off.predict(0, fx)
    assert (off.n_sims, off.n_shared) == (1, 0)


def test_delay_is_estimated_first(rec):
    late = make_recording(1.5, cycles=2, noise=0.0003, seed=1,
                          effects=[effect("command_latency", delay=0.04)])
    rp = Replayer([late])
    from sim_node.effects import Effect

    d, curv = estimate_delay(lambda d: residual(late, rp.predict(
        0, [Effect("command_latency", {"delay": d})])).mean_sq)
    assert d == pytest.approx(0.04, abs=0.002)
    assert curv > 0


def test_a_delay_at_its_search_bound_is_not_located(rec, monkeypatch):
    """DEM runs against an RFT preset that swims 4x faster put the delay estimate at its bound
    (300 ms: shifting the replay later only cuts the forward-position error); such a delay is
    not determined, so it gets z = 0 and is never the located observable."""
    import importlib

    loc = importlib.import_module("sim2real.locate")   # sim2real.locate is also a function
    from sim2real.observables import DELAY_RANGE, delay_at_bound
    from sim2real.problem import Problem

    assert delay_at_bound(DELAY_RANGE[1] - 1e-5) and delay_at_bound(DELAY_RANGE[0])
    assert not delay_at_bound(0.04) and not delay_at_bound(0.0)
    late = make_recording(1.5, cycles=2, noise=0.0003, seed=3,
                          effects=[effect("command_latency", delay=0.06)])
    found = loc.compare_runs(Problem([late]))
    z = [d.z for d in found[0].differences if d.name == "delay"][0]
    assert found[0].delay == pytest.approx(0.06, abs=0.003) and z > 4   # a real delay is seen
    monkeypatch.setattr(loc, "estimate_delay", lambda f: (DELAY_RANGE[1] - 6e-6, 1e-3))
    capped = loc.compare_runs(Problem([late]))
    d = [d for d in capped[0].differences if d.name == "delay"][0]
    assert d.measured == pytest.approx(0.3, abs=1e-4) and d.z == 0.0
    assert loc.locate(capped).observable != "delay"


def test_observables_see_speed_and_amplitude(rec):
    obs = run_observables(rec, rec.head, rec.tail, 0.0005)
    assert 0.05 < obs["forward_speed"].value < 0.3         # m/s, the RFT robot at 1.5 Hz
    assert obs["head_lateral_h1_amplitude"].value > 0.005   # m
    assert abs(obs["heading_drift"].value) < 0.02
    scaled = run_observables(rec, 1.1 * rec.head, 1.1 * rec.tail, 0.0005)
    assert scaled["forward_speed"].value == pytest.approx(1.1 * obs["forward_speed"].value,
                                                          rel=1e-6)


def test_parabolic_min_and_profile_interval():
    spec = ParamSpec("p", "", 0.0, 10.0, ())
    u = np.array([1.0, 2.0, 3.0, 4.0, np.nan])
    y = (u - 2.6) ** 2 * 100.0
    y[-1] = np.inf
    us, curv, idx = parabolic_min(u, y)
    assert us == pytest.approx(2.6, abs=1e-9) and curv == pytest.approx(200.0)
    ci, undetermined = profile_ci(spec, u[:4], y[:4], us, curv, 3.84)
    assert ci[0] < 2.6 < ci[1] and not undetermined
    flat, und = profile_ci(spec, u[:4], np.zeros(4), 2.0, 0.0, 3.84)
    assert und


def test_bad_recordings_give_one_line_errors():
    cfg = default_config()
    t = np.arange(100) * 0.01
    xy = np.zeros((100, 2))
    cmd_t = np.arange(50) * 0.02
    with pytest.raises(RecordingError, match="commands must be K x 6"):
        Recording("r", cfg, cmd_t, np.zeros((50, 5)), t, xy, t, xy)
    with pytest.raises(RecordingError, match="only 5 head tracking samples"):
        Recording("r", cfg, cmd_t, np.zeros((50, 6)), t[:5], xy[:5], t, xy)
    bad = xy.copy()
    bad[3] = np.nan
    with pytest.raises(RecordingError, match="non-finite"):
        Recording("r", cfg, cmd_t, np.zeros((50, 6)), t, xy, t, bad)


def test_cli_rejects_a_bag_without_tracking(tmp_path, capsys):
    from sandswim_ros import msgconv as mc
    from sandswim_ros import topics as T
    from sandswim_ros.bag import BagWriter
    from sandswim_ros.cli import main

    path = tmp_path / "no_tracking.mcap"
    with BagWriter(path) as w:
        w.write(T.RUN_CONFIG, mc.string_msg(default_config().to_yaml()), 1)
        for k in range(20):
            w.write(T.JOINT_COMMANDS, mc.joint_state(T.joint_names(6), [0.0] * 6,
                                                     10 + k * 20_000_000), 11 + k * 20_000_000)
    assert main(["diagnose", str(path), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "tracking" in err and "Traceback" not in err
    assert main(["diagnose", str(path), "--out", str(tmp_path / "o"), "--exclude", "bogus"]) == 2
    assert "unknown effect" in capsys.readouterr().err


def test_a_dem_run_is_compared_with_the_rft_medium_it_is_given(rec):
    """A DEM-recorded run names a DEM preset and a bed: the RFT model cannot use it, so the
    comparison needs an RFT preset named (one-line error otherwise); the named preset replaces
    the whole medium (no bed left) and changes the replay (other coefficients)."""
    from sim2real.recording import with_rft_medium

    dem_cfg = rec.config.with_changes(medium={"model": "dem", "preset": "dem-plastic-6mm",
                                              "bed": "bed.npz"})
    dem = Recording("dem", dem_cfg, rec.commands_t, rec.commands, rec.head_t, rec.head,
                    rec.tail_t, rec.tail)
    with pytest.raises(RecordingError, match="--medium"):
        with_rft_medium(dem)
    with pytest.raises(RecordingError, match="'dem' preset"):
        with_rft_medium(dem, "dem-plastic-6mm")
    assert with_rft_medium(rec) is rec                    # an RFT run keeps its medium
    ref = with_rft_medium(dem, "plastic-6mm-reference")
    cal = with_rft_medium(dem, "dem-calibrated")
    assert (ref.config.medium.model, ref.config.medium.preset) == ("rft", "plastic-6mm-reference")
    assert "bed" not in ref.config.medium.extra
    assert ref.config.robot == rec.config.robot and ref.config.wave == rec.config.wave
    p_ref = Replayer([ref]).predict(0, [])
    p_cal = Replayer([cal]).predict(0, [])
    assert np.sqrt(np.mean((p_ref.head - p_cal.head) ** 2)) > 1e-3   # the medium matters
