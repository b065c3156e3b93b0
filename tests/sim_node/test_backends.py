"""RFT and DEM behind one stepper interface (sim_node.backends): the live node's way in.

* RFT: stepping in pieces gives the batch run of ``simulate`` (to float rounding: a piece's end
  splits an integration step where the batch run does not).
* DEM, on a small prepared bed: the stepper reproduces the DEM batch run
  (``sim_node.dem.swim.simulate``) sample for sample, and refuses what it cannot do.
"""
from __future__ import annotations

import numpy as np
import pytest

from sandswim_core.config import default_config
from sandswim_core.errors import UserError
from sim_node.backends import make_stepper
from sim_node.effects import effect
from sim_node.runs import wave_commands
from sim_node.simulate import simulate


def _run_in_pieces(stepper, ct, cm, t_end, out_dt, piece):
    out = [stepper.sample()]
    t = 0.0
    while t < t_end - 1e-12:
        nxt = min(t + piece, t_end)
        times = np.arange(1, int(round(t_end / out_dt)) + 1) * out_dt
        out.append(stepper.advance(nxt, ct, cm, times))
        t = nxt
    return {k: np.concatenate([o[k] for o in out]) for k in out[0]}


def test_rft_stepper_in_pieces_is_the_batch_run():
    cfg = default_config()
    ct, cm = wave_commands(cfg, 1.0, duration=0.6)
    fx = [effect("camera_scale", scale=1.02), effect("backlash", width=0.05)]
    batch = simulate(cfg, ct, cm, effects=fx, output_dt=0.01, t_end=0.6)
    st = make_stepper("rft", cfg, fx)
    s = _run_in_pieces(st, ct, cm, 0.6, 0.01, 0.02)
    np.testing.assert_array_equal(s["t"], batch.t)
    np.testing.assert_allclose(s["segment_pose"], batch.segment_pose, rtol=0, atol=1e-9)
    head, tail = st.markers(s["segment_pose"])
    np.testing.assert_allclose(head, batch.head_xy, rtol=0, atol=1e-9)   # the measurement effect
    assert not np.allclose(head, s["segment_pose"][:, 0, :2], rtol=0, atol=1e-4)
    assert st.now == pytest.approx(0.6)
    np.testing.assert_array_equal(st.holding_command(), st.servo - st.offsets)


def test_unknown_physics_is_refused():
    with pytest.raises(UserError, match="physics = 'fem'"):
        make_stepper("fem", default_config())


@pytest.fixture(scope="module")
def small_cfg():
    """A short 3-segment robot (0.15 m) that fits a ~2,500-sphere bed."""
    return default_config().with_changes(
        robot={"segments": 3, "length": 0.15, "width": 0.02, "height": 0.015, "depth": 0.005,
               "mass": 0.1, "start": {"x": 0.11, "y": 0.025, "heading": 0.0}},
        wave={"motors": 2, "frequency": 2.0, "amplitude": 0.6})


@pytest.fixture(scope="module")
def small_bed(small_cfg, tmp_path_factory):
    from sim_node.dem.swim import prepare_robot_bed

    path = tmp_path_factory.mktemp("dem") / "bed.npz"
    prepare_robot_bed(small_cfg, box=(0.22, 0.05), depth=0.035, progress=False, pour_steps=8000,
                      resettle_steps=1500, out=path)
    return path


def test_dem_stepper_is_the_dem_batch_run(small_cfg, small_bed):
    t = np.arange(0, 0.04, 0.02)
    cmd = np.array([[0.4, -0.4], [0.4, -0.4]])
    batch = simulate(small_cfg, t, cmd, physics="dem", output_dt=0.005, t_end=0.03,
                     bed=small_bed, progress=False)
    st = make_stepper("dem", small_cfg, bed=small_bed)
    s = _run_in_pieces(st, t, cmd, 0.03, 0.005, 0.01)
    np.testing.assert_allclose(s["t"], batch.t, atol=1e-12)
    np.testing.assert_allclose(s["joint_angle"], batch.joint_angle, rtol=0, atol=1e-12)
    np.testing.assert_allclose(s["segment_pose"], batch.segment_pose, rtol=0, atol=1e-12)
    np.testing.assert_allclose(s["torque"], batch.torque, rtol=0, atol=1e-12)
    assert np.abs(s["torque"][1:]).max() > 1e-4      # the sand pushes back
    st.reset()
    assert st.now == 0.0 and np.all(st.holding_command() == 0.0)


def test_dem_stepper_refuses_effects_and_a_missing_bed(small_cfg, tmp_path):
    with pytest.raises(UserError, match="needs a prepared bed"):
        make_stepper("dem", small_cfg, bed=tmp_path / "none.npz")
    with pytest.raises(UserError, match="effects are not modelled"):
        make_stepper("dem", small_cfg, [effect("backlash", width=0.1)], bed=tmp_path / "x.npz")


@pytest.mark.ros
def test_sim_node_runs_the_dem_backend_in_lock_step(small_cfg, small_bed, ros_context):
    """The ROS node on the DEM stepper: the controller (use_sim_time) drives it over
    /joint_commands, and it publishes /clock, /joint_states and /sim/segment_poses at the camera
    rate under simulated time, as with RFT."""
    import time

    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    from controller.node import ControllerNode
    from sim_node.node import SimNode

    from test_node import Watch   # tests/sim_node is on sys.path (no __init__.py)

    cfg = small_cfg.with_changes(camera={"fps": 100}, wave={"amplitude": 0.5})
    sim = SimNode(cfg, mode="fast", duration=0.08, physics="dem",
                  physics_options={"bed": str(small_bed)}, context=ros_context)
    watch = Watch(ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(sim)
    ex.add_node(watch.node)
    ctrl = ControllerNode(cfg, autostart=True, context=ros_context,
                          parameter_overrides=[Parameter("use_sim_time", value=True)])
    ex.add_node(ctrl)
    t0 = time.monotonic()
    try:
        while not sim.finished and time.monotonic() - t0 < 120:
            ex.spin_once(timeout_sec=0.001)
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            ex.spin_once(timeout_sec=0.005)
    finally:
        for n in (ctrl, sim, watch.node):
            ex.remove_node(n)
            n.destroy_node()
        ex.shutdown()
    assert sim.finished and sim._n_cmd >= 2
    clock = np.array(watch.clock)   # /clock keeps the last message only: bursts lose some
    assert clock.size >= 3 and np.all(np.diff(clock) > 0) and clock[-1] == pytest.approx(0.08)
    assert set(watch.segs) == {3}                      # the small robot's 3 segments
    joints = np.array(watch.joints)
    assert joints.shape[1] == 2 and np.abs(joints[-1]).max() > 1e-3   # the wave reached them


def test_sim_robot_command_refuses_dem_without_a_bed(tmp_path, ros_env):
    import subprocess
    import sys
    from pathlib import Path

    exe = str(Path(sys.executable).with_name("sandswim"))
    res = subprocess.run([exe, "sim-robot", "--physics", "dem", "--bed", str(tmp_path / "no.npz"),
                          "--mode", "fast", "--duration", "0.02"], env=ros_env,
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 2, res.stdout + res.stderr
    assert "needs a prepared bed" in res.stderr and "Traceback" not in res.stderr


@pytest.mark.ros
@pytest.mark.slow
def test_run_graph_on_the_dem_backend_under_sim_time(small_cfg, small_bed, tmp_path, ros_env):
    """`sandswim run --robot sim --physics dem`: controller, bridge, serial bytes, emulator, DEM
    robot, rendered camera, tracker and recorder as separate processes, the simulator setting
    the time on /clock; the recording holds the RFT graph's topics, stamped on that clock."""
    import subprocess
    import sys
    from pathlib import Path

    from sandswim_ros.bag import BagReader

    cfg_path = tmp_path / "small.yaml"
    cfg_path.write_text(small_cfg.with_changes(camera={"fps": 100}, wave={"amplitude": 0.5}).to_yaml())
    bag = tmp_path / "dem.mcap"
    exe = str(Path(sys.executable).with_name("sandswim"))
    res = subprocess.run([exe, "run", "--robot", "sim", "--physics", "dem", "--bed", str(small_bed),
                          "--config", str(cfg_path), "--image-size", "320x180",
                          "--record", str(bag), "--duration", "25"], env=ros_env,
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    topics = BagReader(bag).topics()
    for name in ("/clock", "/joint_commands", "/servo_frames", "/joint_states",
                 "/sim/segment_poses", "/sim/body_pose", "/camera/image_raw",
                 "/sandswim/run_config"):
        assert topics.get(name, (None, 0))[1] > 0, f"{name} missing from the recording: {topics}"
    r = BagReader(bag)
    clock = np.array([m.clock.sec + 1e-9 * m.clock.nanosec for _, m, _ in r.messages(["/clock"])])
    assert clock.size >= 3 and np.all(np.diff(clock) > 0)
    assert clock[-1] < 5.0          # simulated time, not the wall clock's epoch
    # the commands are stamped on the simulator's clock, each 20 ms frame of it in order
    cmd = np.array([m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec
                    for _, m, _ in r.messages(["/joint_commands"])])
    assert cmd.size >= 2 and cmd[-1] <= clock[-1] + 0.021
    np.testing.assert_allclose(np.diff(cmd), 0.02, atol=1e-6)
    # the wave reached the DEM robot's joints through the serial link
    joints = np.array([m.position for _, m, _ in r.messages(["/joint_states"])])
    assert joints.shape[1] == 2 and np.abs(joints).max() > 1e-3
    logs = bag.with_suffix("").parent / (bag.stem + "-logs")
    assert "Traceback" not in "".join(p.read_text() for p in logs.glob("*.log"))
