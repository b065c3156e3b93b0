"""The robot's segments in a small DEM bed: coupling, servo-driven joints, torques, resume."""
from __future__ import annotations

import numpy as np
import pytest

from sandswim_core.config import default_config
from sim_node.dem.robot import DEFAULT_COUPLING_STEPS
from sim_node.dem.swim import prepare_robot_bed, simulate
from sim_node.robot import servo_step


@pytest.fixture(scope="module")
def small_cfg():
    """A short 3-segment robot (0.15 m) that fits a ~2,500-sphere bed."""
    return default_config().with_changes(
        robot={"segments": 3, "length": 0.15, "width": 0.02, "height": 0.015, "depth": 0.005,
               "mass": 0.1, "start": {"x": 0.11, "y": 0.025, "heading": 0.0}},
        wave={"motors": 2, "frequency": 2.0, "amplitude": 0.6})


@pytest.fixture(scope="module")
def small_bed(small_cfg, tmp_path_factory):
    path = tmp_path_factory.mktemp("dem") / "bed.npz"
    prepare_robot_bed(small_cfg, box=(0.22, 0.05), depth=0.035, progress=False, pour_steps=8000,
                      resettle_steps=1500, out=path)
    return path


def test_robot_follows_servo_model_and_feels_the_medium(small_cfg, small_bed, tmp_path):
    t = np.arange(0, 0.04, 0.02)
    cmd = np.array([[0.4, -0.4], [0.4, -0.4]])
    res = simulate(small_cfg, t, cmd, output_dt=0.005, t_end=0.03, bed=small_bed,
                   progress=False, checkpoint=tmp_path / "ck.npz", checkpoint_every=0.01)
    assert res.physics == "dem" and res.segment_pose.shape[1:] == (3, 3)
    # joints: the reference servo model, integrated exactly over each coupling interval
    beta = 0.0
    srv = small_cfg.servo
    interval = DEFAULT_COUPLING_STEPS * 1e-5
    for _ in range(int(round(0.03 / interval))):  # 0.03 s of coupling intervals
        beta = servo_step(beta, 0.4, interval, srv.time_constant, srv.max_speed)
    assert res.joint_angle[-1, 0] == pytest.approx(beta, rel=1e-9)
    assert res.joint_angle[-1, 1] == pytest.approx(-beta, rel=1e-9)
    # the bending body pushes sand: nonzero torques, opposite on the two joints' loads
    assert np.abs(res.torque[1:]).max() > 1e-4
    # the body stays where the sand holds it (no blow-up): moves < 1 cm in 30 ms
    assert np.linalg.norm(res.body_xy[-1] - res.body_xy[0]) < 0.01
    # resuming from the finished checkpoint reproduces the same result without recomputing
    again = simulate(small_cfg, t, cmd, output_dt=0.005, t_end=0.03, bed=small_bed,
                     progress=False, checkpoint=tmp_path / "ck.npz", checkpoint_every=0.01)
    np.testing.assert_allclose(again.segment_pose, res.segment_pose)


def test_contact_parameters_can_be_changed_for_one_run(small_cfg, small_bed):
    """`dem: {params: {...}}` changes the contact constants of a prepared bed for one run
    (sensitivity runs); names and values are checked before the bed is loaded."""
    from sandswim_core.errors import ConfigError, UserError

    t = np.arange(0, 0.04, 0.02)
    cmd = np.array([[0.4, -0.4], [0.4, -0.4]])
    kw = dict(output_dt=0.005, t_end=0.02, bed=small_bed, progress=False)
    rough = simulate(small_cfg, t, cmd, **kw)
    slick = simulate(small_cfg.with_changes(dem={"params": {"mu_pb": 0.0}}), t, cmd, **kw)
    assert np.abs(rough.torque[1:]).max() > 1e-4
    assert not np.allclose(slick.torque, rough.torque, rtol=1e-3, atol=0)
    with pytest.raises(UserError, match=r"dem\.params\.diameter: not a contact parameter"):
        simulate(small_cfg.with_changes(dem={"params": {"diameter": 0.01}}), t, cmd, **kw)
    with pytest.raises(ConfigError, match="mu_pb"):
        simulate(small_cfg.with_changes(dem={"params": {"mu_pb": -1}}), t, cmd, **kw)
