"""RFT simulator physics: balance, symmetry, known limits, servo model, convergence."""
from __future__ import annotations

import math

import numpy as np
import pytest

from sandswim_core.wave import amplitude_for_ratio
from sandswim_core.config import default_config
from sim_node import kernel
from sim_node.metrics import run_metrics
from sim_node.model import medium_from_preset
from sim_node.robot import body_from_config, seed_body_config
from sim_node.runs import run_wave, wave_commands
from sim_node.simulate import simulate
from sim_node.theory import rft_force, smooth_body_eta

CFG = default_config()


@pytest.fixture(scope="module")
def base_run():
    """The seed's robot at 1 Hz: ramp + 2 cycles, sampled every 2 ms."""
    return run_wave(CFG, 1.0, cycles=2, output_dt=0.002)


def _independent_wrench(res, k: int, n_el: int = 400):
    """Net medium force (N) and torque (N m) on the chain at sample k, recomputed from the
    recorded poses with a numpy RFT law and velocities by finite differences (no kernel code)."""
    dt = res.t[k + 1] - res.t[k - 1]
    seg = res.cfg.robot.segment_length
    force = np.zeros(2)
    torque = 0.0
    c = res.body_xy[k]
    for i in range(res.segment_pose.shape[1]):
        pose = res.segment_pose[k, i]
        vel = (res.segment_pose[k + 1, i] - res.segment_pose[k - 1, i]) / dt
        axis = np.array([math.cos(pose[2]), math.sin(pose[2])])
        s = ((np.arange(n_el) + 0.5) / n_el - 0.5) * seg       # along the axis from the centre
        pts = pose[:2] + s[:, None] * axis
        v = vel[:2] + vel[2] * s[:, None] * np.array([-axis[1], axis[0]])
        f = rft_force(v, np.broadcast_to(axis, v.shape), medium_from_preset("plastic-6mm-reference"))
        f *= seg / n_el
        force += f.sum(axis=0)
        d = pts - c
        torque += float(np.sum(d[:, 0] * f[:, 1] - d[:, 1] * f[:, 0]))
    return force, torque


def test_force_and_torque_balance_hold(base_run):
    res, _ = base_run
    assert res.residual.max() < 1e-8
    # an independent check from the recorded motion: the net force is a tiny fraction of the
    # drag scale (one segment broadside ~3 N, the body ~22 N)
    drag_scale = 47.0 * CFG.robot.length
    for k in range(300, res.t.size - 2, 97):
        f, m = _independent_wrench(res, k)
        assert np.hypot(*f) < 0.02 * drag_scale, (res.t[k], f)
        assert abs(m) < 0.02 * drag_scale * CFG.robot.length, (res.t[k], m)
    # the check can fail: the same motion without the body's net translation is off balance
    k = 400
    moved = res.segment_pose.copy()
    moved[k + 1, :, :2] -= res.body_xy[k + 1] - res.body_xy[k - 1]
    f, _ = _independent_wrench(type("R", (), {"t": res.t, "cfg": res.cfg, "body_xy": res.body_xy,
                                               "segment_pose": moved})(), k)
    assert np.hypot(*f) > 0.05 * drag_scale


def test_straight_body_does_not_move():
    t = np.arange(100) * 0.02
    res = simulate(CFG, t, np.zeros((100, 6)))
    assert np.allclose(res.body_xy, [CFG.robot.start.x, CFG.robot.start.y], atol=1e-12)
    assert np.allclose(res.heading, CFG.robot.start.heading, atol=1e-12)
    assert np.allclose(res.torque, 0.0, atol=1e-12)


def test_symmetric_wave_swims_forward_without_drift(base_run):
    res, m = base_run
    assert m.speed > 0.05                      # m/s forward (towards +x at heading 0)
    assert abs(m.lateral_speed) < 0.01 * m.speed
    assert res.body_xy[-1, 0] - res.body_xy[0, 0] > 0.15
    # the heading oscillates (recoil) but does not drift from cycle to cycle
    t0, t1 = m.window_s
    h0 = np.interp(t0, res.t, res.heading)
    h1 = np.interp(t1, res.t, res.heading)
    assert abs(h1 - h0) < 0.01


def test_reversed_wave_swims_backwards():
    t, cmd = wave_commands(CFG, 1.0, cycles=2)
    res = simulate(CFG, t, -cmd[:, ::-1])          # mirror image travelling tail to head
    m_back = run_metrics(res, 1.0)
    _, m = run_wave(CFG, 1.0, cycles=2)
    assert m_back.speed < -0.5 * m.speed


def test_eta_approaches_the_smooth_body_limit():
    med = medium_from_preset("plastic-6mm-reference")
    limit = smooth_body_eta(0.2, med)
    assert 0.54 < limit < 0.60                       # the seed's RFT value is 0.56
    # a long many-segment body carrying 4 waves behaves like the infinite smooth swimmer
    n, xi = 96, 4
    cfg = CFG.with_changes(robot={"segments": n}, wave={
        "motors": n - 1, "periods": xi, "amplitude": amplitude_for_ratio(0.2, n - 1, xi)})
    _, m = run_wave(cfg, 1.0, cycles=1)
    assert abs(m.amplitude_ratio - 0.2) < 0.01
    at_shape = smooth_body_eta(m.amplitude_ratio, med)   # the servo lag trims A slightly
    assert abs(m.eta - at_shape) < 0.1 * at_shape, (m.eta, at_shape)
    # and the 7-segment robot is well below it (the seed's point: too few segments)
    _, m7 = run_wave(CFG, 1.0, cycles=1)
    assert m7.eta < 0.7 * at_shape


def test_eta_independent_of_frequency_and_of_force_magnitude():
    _, m_slow = run_wave(CFG, 0.25, cycles=1)
    _, m_fast = run_wave(CFG, 0.5, cycles=1)
    assert abs(m_slow.eta - m_fast.eta) < 0.02 * m_slow.eta
    # RFT: eta depends only on the shape of the law, not its magnitude (deeper = stronger)
    deep = CFG.with_changes(robot={"depth": 0.12})
    _, m_deep = run_wave(deep, 0.5, cycles=1)
    assert abs(m_deep.eta - m_fast.eta) < 1e-6
    assert max(m_deep.torque_amplitude) > 1.5 * max(m_fast.torque_amplitude)


def test_servo_step_is_the_reference_model():
    """Exact step of dbeta/dt = clamp((cmd - beta)/tau, +-vmax) against a fine Euler solution."""
    for start, target, tau, vmax in [(0.0, 1.0, 0.03, 7.48), (0.2, -0.1, 0.03, 7.48),
                                     (0.0, 0.5, 0.0, 2.0), (0.0, 0.02, 0.05, 1.0)]:
        s = start
        for _ in range(10):
            s = kernel.servo_step(s, target, 0.002, tau, vmax)
        e = start
        n = 200000
        h = 0.02 / n
        for _ in range(n):
            rate = (target - e) / tau if tau > 0 else math.copysign(1e12, target - e)
            e += h * min(max(rate, -vmax), vmax)
        assert abs(s - e) < 1e-4, (start, target, tau, vmax, s, e)


def test_servo_speed_limit_and_lag_show_in_joint_angles(base_run):
    res, _ = base_run
    assert np.abs(res.joint_rate).max() <= CFG.servo.max_speed + 1e-9
    late = res.t > 1.0
    # the joints lag and undershoot the commands slightly (tau = 30 ms, 20 ms frames)
    err = res.joint_angle[late] - res.joint_cmd[late]
    assert 0.05 < np.abs(err).max() < 0.6
    assert np.abs(res.joint_angle[late]).max() < np.abs(res.joint_cmd[late]).max()


def test_quadrature_and_time_step_converged():
    _, m = run_wave(CFG, 1.0, cycles=1)
    _, m_fine = run_wave(CFG, 1.0, cycles=1, body_elements=112, dt=0.0005)
    assert abs(m.eta - m_fine.eta) < 0.002 * m_fine.eta
    assert np.allclose(m.torque_amplitude, m_fine.torque_amplitude, rtol=0.02)


def test_torques_largest_in_the_middle(base_run):
    _, m = base_run
    amp = np.array(m.torque_amplitude)
    assert amp.argmax() in (2, 3)                     # motors 3, 4 (seed Fig. 9)
    assert amp[0] < 0.5 * amp.max() and amp[-1] < 0.5 * amp.max()
    assert 0.1 < amp.max() < 2.0                      # N m: same order as the seed's 0.7


def test_seed_fine_body_matches_the_plain_chain():
    """The seed's 49-segment body with every 7th joint driven is the 7-segment robot."""
    fine = seed_body_config(CFG)
    body = body_from_config(fine)
    assert body.n_fine == 49 and body.motor_joint.tolist() == [7, 14, 21, 28, 35, 42]
    res_f, m_f = run_wave(fine, 1.0, cycles=1)
    _, m = run_wave(CFG, 1.0, cycles=1)
    assert res_f.segment_pose.shape[1] == 7
    assert abs(m_f.eta - m.eta) < 0.003 * m.eta
    assert np.allclose(m_f.torque_amplitude, m.torque_amplitude, rtol=0.02)


def test_swims_along_its_start_heading_anywhere():
    """Frame invariance: a rotated, shifted start gives the same swim, rotated and shifted."""
    _, m = run_wave(CFG, 1.0, cycles=1)
    turned = CFG.with_changes(robot={"start": {"x": 0.6, "y": 0.1, "heading": 2.0}})
    res, m_t = run_wave(turned, 1.0, cycles=1)
    assert m_t.speed == pytest.approx(m.speed, rel=1e-6)
    d = res.body_xy[-1] - res.body_xy[0]
    assert abs(math.atan2(d[1], d[0]) - 2.0) < 0.15
    assert np.allclose(res.body_xy[0], [0.6, 0.1]) and res.heading[0] == pytest.approx(2.0)
