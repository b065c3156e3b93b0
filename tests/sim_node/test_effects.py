"""Each physics effect (CONTRACT §8) changes what it should, and only that; parsing is strict."""
from __future__ import annotations

import numpy as np
import pytest

from sandswim_core.config import default_config
from sandswim_core.errors import UserError
from sim_node.effects import REGISTRY, EffectError, apply_effects, effect, parse_effects
from sim_node.runs import run_wave

CFG = default_config()


@pytest.fixture(scope="module")
def base():
    return run_wave(CFG, 1.0, cycles=2, output_dt=0.002)


def _run(text):
    return run_wave(CFG, 1.0, cycles=2, output_dt=0.002, effects=parse_effects(text))


def test_servo_speed_limit_caps_joint_speed_and_slows_the_robot(base):
    res, m = _run("servo_speed_limit=3.0")
    assert np.abs(res.joint_rate).max() <= 3.0 + 1e-9
    assert np.abs(base[0].joint_rate).max() > 5.0
    assert m.speed < 0.9 * base[1].speed
    # amplitude is lost: the joints no longer reach the commanded angle
    assert np.abs(res.joint_angle).max() < 0.9 * np.abs(base[0].joint_angle).max()


def test_command_latency_delays_every_joint_equally(base):
    res, m = _run("command_latency=0.04")
    b = base[0]
    k = 20                                           # 0.04 s at 2 ms samples
    assert np.allclose(res.joint_angle[k:], b.joint_angle[:-k], atol=1e-9)
    assert not np.allclose(res.joint_angle[k:], b.joint_angle[k:], atol=1e-3)
    assert abs(m.eta - base[1].eta) < 0.01          # same gait, just later
    assert np.array_equal(res.joint_cmd, b.joint_cmd)  # commands as sent are unchanged


def test_backlash_flattens_reversals(base):
    res, m = _run("backlash=0.2")
    b = base[0]
    late = res.t > 1.0
    # joints trail the servo by up to half the dead band and stand still around reversals
    lag = np.abs(res.joint_angle[late] - b.joint_angle[late]).max()
    assert 0.05 < lag < 0.2
    still = np.mean(np.abs(res.joint_rate[late]) < 1e-9)
    still_base = np.mean(np.abs(b.joint_rate[late]) < 1e-9)
    assert still > still_base + 0.05


def test_joint_offset_shifts_one_joint(base):
    res, _ = _run("joint_offset.joint=3,joint_offset.offset=0.15")
    late = res.t > 1.0
    mean = res.joint_angle[late].mean(axis=0) - base[0].joint_angle[late].mean(axis=0)
    assert abs(mean[2] - 0.15) < 0.02
    assert np.all(np.abs(np.delete(mean, 2)) < 0.01)
    # the bent body curves its path
    assert abs(res.heading[-1] - base[0].heading[-1]) > 0.05


def test_tether_drag_slows_the_robot(base):
    res, m = _run("tether_drag=1.0")
    assert m.speed < 0.95 * base[1].speed
    assert res.residual.max() < 1e-8


def test_friction_scale_lowers_eta(base):
    _, m_hi = _run("friction_scale=1.5")
    _, m_lo = _run("friction_scale=0.5")
    assert m_hi.eta < base[1].eta < m_lo.eta


def test_camera_scale_changes_only_the_measurement(base):
    res, m = _run("camera_scale.scale=1.1,camera_scale.center_x=0.5,camera_scale.center_y=0.2")
    b = base[0]
    assert np.allclose(res.segment_pose, b.segment_pose)
    c = np.array([0.5, 0.2])
    assert np.allclose(res.head_xy, c + 1.1 * (b.head_xy - c))
    assert np.allclose(res.tail_xy, c + 1.1 * (b.tail_xy - c))
    assert m.eta == pytest.approx(base[1].eta)


def test_torque_limit_caps_motor_torque(base):
    limit = 0.22
    assert max(base[1].torque_amplitude) > 0.3
    res, m = _run(f"torque_limit={limit}")
    assert np.abs(res.torque).max() <= limit * (1 + 1e-6)
    assert res.residual.max() < 1e-8
    assert m.speed < base[1].speed


def test_effects_compose(base):
    res, m = _run("servo_speed_limit=3,command_latency=0.04,camera_scale=1.05")
    assert np.abs(res.joint_rate).max() <= 3.0 + 1e-9
    assert m.speed < base[1].speed


def test_every_contract_effect_is_known():
    for name in ("servo_speed_limit", "command_latency", "backlash", "joint_offset",
                 "tether_drag", "friction_scale", "camera_scale", "torque_limit"):
        assert name in REGISTRY
    assert effect("joint_offset", joint=2, offset=0.1).params == {"joint": 2, "offset": 0.1}


@pytest.mark.parametrize("text, words", [
    ("warp_drive=1", "unknown effect 'warp_drive'"),
    ("backlash.depth=0.1", "unknown parameter 'depth'"),
    ("backlash=abc", "is not a number"),
    ("backlash=2", "must be in [0, 0.5]"),
    ("joint_offset=0.1", "parameter joint is required"),
    ("backlash", "expected NAME=VALUE"),
    ("backlash=0.1,backlash=0.2", "given twice"),
])
def test_bad_effects_are_refused_clearly(text, words):
    with pytest.raises(EffectError) as exc:
        parse_effects(text)
    assert words in str(exc.value)
    assert isinstance(exc.value, UserError)


def test_joint_beyond_the_robot_is_refused():
    with pytest.raises(EffectError, match="robot has 6 joints"):
        apply_effects(parse_effects("joint_offset.joint=9,joint_offset.offset=0.1"), 6)
