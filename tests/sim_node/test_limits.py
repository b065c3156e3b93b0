"""Servo limits in the simulator: speed saturation (``servo_speed_limit``) and stall torque
(``torque_limit``): no blow-up, convergence with the step, and the limits obeyed."""
from __future__ import annotations

import numpy as np
import pytest

from sandswim_core.config import default_config
from sim_node import kernel
from sim_node.effects import effect
from sim_node.runs import run_wave
from sim_node.rft import RFTStepper as Simulator

CFG = default_config()


def _speed_limited(f, max_speed, dt, cycles=2, output_dt=0.002):
    return run_wave(CFG, f, cycles=cycles, dt=dt, output_dt=output_dt,
                    effects=[effect("servo_speed_limit", max_speed=max_speed)])


# --------------------------------------------------------------------------------------------
# The balance solve
# --------------------------------------------------------------------------------------------
def test_balance_solution_does_not_depend_on_the_warm_start():
    """A warm start far off (a runaway twist of the step before) must not change the answer.
    The old solver took its regularising speed from the warm start too, so a large start
    solved a more viscous law: a wrong twist with a tiny residual, fed to the next step as its
    warm start (the 4 ms divergence of speed-saturated runs)."""
    body = Simulator(CFG).body
    coeffs = Simulator(CFG)._coeffs
    phi = np.array([0.3, -0.5, 0.7, -0.4, 0.2, 0.6])
    rates = np.array([1.0, -2.0, 3.0, 0.5, -1.5, 2.5])
    h, px, py = kernel.chain_geometry(phi, body.seg_len)

    def solve(x0):
        tq = np.zeros(6)
        stats = np.zeros(5, dtype=np.int64)
        return kernel.solve_balance(x0, rates, np.zeros(0, dtype=np.int64), np.zeros(0), h, px,
                                    py, body.seg_len, body.gl_s, body.gl_w, coeffs,
                                    kernel.EPS_REL, 0.0, 0.0, 0, 0.0, tq, stats, 22.4,
                                    np.zeros(0))

    x_ref, r = solve(np.zeros(3))
    assert r < 1e-10
    for scale in (30.0, 1e3, 1e5):
        x, r = solve(scale * (x_ref + np.array([0.01, -0.02, 0.1])))
        assert r < 1e-10
        assert np.abs(x - x_ref).max() < 1e-8 * np.abs(x_ref).max(), (scale, x, x_ref)


# --------------------------------------------------------------------------------------------
# Servo speed limit
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("f", [0.25, 0.5, 1.0, 1.5, 2.0])
def test_speed_limited_runs_stay_bounded_on_a_grid(f):
    """4 ms steps across 0.25-2 Hz and max_speed 0.5-7.48 rad/s: finite, balanced, sane."""
    for max_speed in np.geomspace(0.5, 7.48, 5):
        res, m = _speed_limited(f, float(max_speed), 0.004, cycles=2, output_dt=0.005)
        assert np.all(np.isfinite(res.segment_pose)), (f, max_speed)
        assert np.abs(res.heading - res.heading[0]).max() < 1.0, (f, max_speed)
        assert res.residual.max() < 1e-8, (f, max_speed)
        assert 0.0 <= m.speed < 0.25, (f, max_speed, m.speed)


@pytest.mark.parametrize("f, max_speed", [(0.5, 0.5), (1.0, 1.5), (2.0, 1.0), (2.0, 3.0),
                                          (2.0, 7.48)])
def test_speed_limited_runs_converge_as_the_step_shrinks(f, max_speed):
    """4 ms against 1 ms: markers within 0.2 mm, speed within 0.5 % (+1e-5 m/s), joint
    angles at the steps' ends identical (the servo step is exact)."""
    coarse, mc = _speed_limited(f, max_speed, 0.004, output_dt=0.004)
    fine, mf = _speed_limited(f, max_speed, 0.001, output_dt=0.004)
    for a, b in ((coarse.head_xy, fine.head_xy), (coarse.tail_xy, fine.tail_xy)):
        assert np.abs(a - b).max() < 2e-4
    assert abs(mc.speed - mf.speed) < 0.005 * abs(mf.speed) + 1e-5
    assert np.abs(coarse.joint_angle - fine.joint_angle).max() < 1e-9


@pytest.mark.parametrize("max_speed", [0.5, 1.0, 3.0])
def test_saturated_joint_trajectories_obey_the_speed_limit(max_speed):
    res, _ = _speed_limited(2.0, max_speed, 0.004, output_dt=0.002)
    rate = np.diff(res.joint_angle, axis=0) / np.diff(res.t)[:, None]
    assert np.abs(rate).max() <= max_speed * (1 + 1e-9)
    assert np.abs(res.joint_rate).max() <= max_speed * (1 + 1e-9)
    # saturated: the joints spend most of the time at the limit
    assert np.mean(np.abs(res.joint_rate) > 0.99 * max_speed) > 0.5


# --------------------------------------------------------------------------------------------
# Torque limit
# --------------------------------------------------------------------------------------------
def _torque_limited(f, limit, dt=0.004, cycles=2, output_dt=0.004):
    return run_wave(CFG, f, cycles=cycles, dt=dt, output_dt=output_dt,
                    effects=[effect("torque_limit", max_torque=limit)])


@pytest.mark.parametrize("f", [0.25, 1.0, 2.0])
def test_recorded_torque_never_exceeds_the_limit(f):
    """Tolerance 1e-6 relative. The old code reported 0.62 N m under a 0.4 N m limit (and
    0.55-0.6 N m under 0.3, 0.24 under 0.15)."""
    for limit in (0.15, 0.2, 0.3, 0.4):
        res, m = _torque_limited(f, limit)
        assert np.abs(res.torque).max() <= limit * (1 + 1e-6), (f, limit)
        assert max(m.torque_amplitude) <= limit * (1 + 1e-6)
        assert res.residual.max() < 1e-8


def test_severe_torque_limit_holds_after_the_ramp():
    """Limits far below the load (0.05-0.1 N m against ~0.35): (nearly) every motor stalls and
    the rate-independent medium leaves the motion's scale open; isolated steps may keep the last
    consistent state (docs/simulation.md, Limits): at most 2 % of the samples over the limit,
    here none after the ramp."""
    for f, limit in ((1.0, 0.1), (2.0, 0.05)):
        res, m = _torque_limited(f, limit)
        over = (np.abs(res.torque) > limit * (1 + 1e-6)).any(axis=1)
        assert over.mean() <= 0.02, (f, limit, over.sum())
        late = res.t >= CFG.wave.ramp_cycles / f
        assert not over[late].any(), (f, limit)
        assert max(m.torque_amplitude) <= limit * (1 + 1e-6)


def test_torque_limit_costs_amplitude_at_the_mid_body_joints_first():
    """REFERENCE: torque limits bite where the load is largest (mid-body). A limit a little
    below the nominal peak torque: the mid-body joints hold at the limit and lag their
    commands (amplitude lost), the lightly loaded end joints move as without the limit."""
    base, mb = run_wave(CFG, 1.0, cycles=2, output_dt=0.004)
    res, m = _torque_limited(1.0, 0.25)
    late = res.t > 0.5
    amp0 = np.ptp(base.joint_angle[late], axis=0)
    amp = np.ptp(res.joint_angle[late], axis=0)
    ratio = amp / amp0
    nominal = np.array(mb.torque_amplitude)
    assert nominal[[0, 5]].max() < 0.25 < nominal[[2, 3]].min()
    assert ratio[0] > 0.999 and ratio[5] > 0.999           # end joints unaffected
    assert ratio[2:5].min() < 0.95                          # mid-body joints lose amplitude
    held = np.isclose(np.abs(res.torque[late]), 0.25, rtol=1e-6)
    assert held[:, 2:5].any() and not held[:, [0, 5]].any()
    lag = np.abs(res.joint_angle[late] - res.joint_cmd[late]).max(axis=0)
    lag0 = np.abs(base.joint_angle[late] - base.joint_cmd[late]).max(axis=0)
    assert lag[3] > lag0[3] + 0.05                          # the stalled joint lags
    assert m.speed < mb.speed


def test_torque_limited_runs_converge_as_the_step_shrinks():
    _, mc = _torque_limited(1.0, 0.25, dt=0.004)
    _, mf = _torque_limited(1.0, 0.25, dt=0.001)
    assert abs(mc.speed - mf.speed) < 0.01 * mf.speed
    assert np.allclose(mc.torque_amplitude, mf.torque_amplitude, atol=0.005)


def test_torque_limit_in_frame_by_frame_stepping():
    """The node advances one 20 ms frame per call: the stalled set carries over between calls,
    the limit holds there as in one batch run, and the motion is the batch run's."""
    from sim_node.runs import run_duration, wave_commands

    limit = 0.25
    fx = [effect("torque_limit", max_torque=limit)]
    d = run_duration(CFG, 1.0, 1)
    ct, cm = wave_commands(CFG, 1.0, d)
    sim = Simulator(CFG, fx)
    t, torques, heads = [], [], []
    for k in range(1, ct.size + 1):
        t_end = min(k * 0.02, d)
        out = sim.advance(t_end, ct[:k], cm[:k], np.array([t_end]))
        t.append(out["t"])
        torques.append(out["torque"])
        heads.append(out["head_pose"][:, :2])
    t, tq, head = np.concatenate(t), np.concatenate(torques), np.concatenate(heads)
    assert np.abs(tq[t >= 0.05]).max() <= limit * (1 + 1e-6)
    batch = Simulator(CFG, fx).advance(d, ct, cm, t)
    assert np.abs(batch["head_pose"][:, :2] - head).max() < 5e-4
