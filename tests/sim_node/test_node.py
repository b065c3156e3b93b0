"""The simulated robot node over real Fast DDS: driven by the real controller node, through
/joint_commands and through the serial stream of the emulated microcontroller (HIL)."""
from __future__ import annotations

import time

import numpy as np
import pytest

pytestmark = pytest.mark.ros


class Watch:
    """Subscriber node collecting what the simulated robot publishes."""

    def __init__(self, ctx):
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseArray, PoseStamped
        from rclpy.node import Node
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import JointState

        from sandswim_ros import topics as T

        self.node = Node("watch", context=ctx)
        from sensor_msgs.msg import Image

        self.body, self.joints, self.clock, self.segs, self.diag = [], [], [], [], []
        self.images = []
        self.infos = []
        q = T.qos_for
        self.node.create_subscription(Image, T.CAMERA_IMAGE, lambda m: self.images.append(
            (m.width, m.height, m.encoding, len(m.data))), q(T.CAMERA_IMAGE))
        from sensor_msgs.msg import CameraInfo

        self.node.create_subscription(CameraInfo, T.CAMERA_INFO, self.infos.append,
                                      q(T.CAMERA_INFO))
        self.node.create_subscription(PoseStamped, T.SIM_BODY_POSE,
                                      lambda m: self.body.append((m.pose.position.x,
                                                                  m.pose.position.y)),
                                      q(T.SIM_BODY_POSE))
        self.node.create_subscription(JointState, T.JOINT_STATES,
                                      lambda m: self.joints.append(list(m.position)),
                                      q(T.JOINT_STATES))
        self.node.create_subscription(Clock, T.CLOCK, lambda m: self.clock.append(
            m.clock.sec + 1e-9 * m.clock.nanosec), q(T.CLOCK))
        self.node.create_subscription(PoseArray, T.SIM_SEGMENT_POSES,
                                      lambda m: self.segs.append(len(m.poses)),
                                      q(T.SIM_SEGMENT_POSES))
        self.node.create_subscription(DiagnosticArray, T.DIAGNOSTICS,
                                      lambda m: self.diag.extend(s.name for s in m.status),
                                      q(T.DIAGNOSTICS))


def _spin(executor, seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.005)


def _spin_until_swum(executor, w: "Watch", dx: float, min_s: float, max_s: float,
                     images: int = 0) -> None:
    """Spin at least ``min_s`` and until the body moved ``dx`` m (and ``images`` frames came),
    at most ``max_s`` s: a loaded CI machine may start the nodes late."""
    start = time.monotonic()
    while time.monotonic() - start < max_s:
        executor.spin_once(timeout_sec=0.005)
        if time.monotonic() - start < min_s or len(w.body) < 2:
            continue
        if w.body[-1][0] - w.body[0][0] > dx and len(w.images) >= images:
            break


def _check_swims(w: Watch, min_dx: float) -> None:
    body = np.array(w.body)
    assert body.shape[0] > 50, body.shape
    assert body[-1, 0] - body[0, 0] > min_dx, (body[0], body[-1])
    assert abs(body[-1, 1] - body[0, 1]) < 0.05
    joints = np.array(w.joints)
    assert np.abs(joints).max() > 0.5                # the wave reached the joints
    assert set(w.segs) == {7}
    assert np.all(np.diff(w.clock) > 0)
    assert "sandswim: simulated robot" in w.diag


def test_controller_drives_the_simulated_robot_over_topics(ros_context, tmp_path):
    from rclpy.executors import SingleThreadedExecutor

    from controller.node import ControllerNode
    from sandswim_core.config import default_config
    from sim_node.node import SimNode

    cfg = default_config()
    calib = tmp_path / "calib.yaml"
    sim = SimNode(cfg, mode="realtime", render=True, image_size=(320, 180),
                  calibration_out=str(calib), context=ros_context)
    watch = Watch(ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(sim)
    ex.add_node(watch.node)
    _spin(ex, 1.0)                                    # discovery
    ctrl = ControllerNode(cfg, autostart=True, context=ros_context)
    ex.add_node(ctrl)
    try:
        _spin_until_swum(ex, watch, 0.15, 3.0, 15.0, images=150)
    finally:
        for n in (ctrl, sim, watch.node):
            ex.remove_node(n)
            n.destroy_node()
        ex.shutdown()
    _check_swims(watch, 0.12)
    # the rendered overhead camera (best effort QoS: most frames arrive)
    assert len(watch.images) > 100
    assert set(watch.images) == {(320, 180, "bgr8", 320 * 180 * 3)}
    import yaml

    c = yaml.safe_load(calib.read_text())
    assert len(c["image_points"]) >= 4 and c["marker_height"] == cfg.robot.mast_height
    # CameraInfo with the images: the lens of the calibration file, frame "camera"
    assert len(watch.infos) > 100
    info = watch.infos[-1]
    assert (info.width, info.height, info.header.frame_id) == (320, 180, "camera")
    assert list(info.k) == [v for row in c["camera_matrix"] for v in row]


def test_hardware_in_the_loop_through_the_emulated_microcontroller(ros_context, tmp_path):
    """controller -> servo bridge -> serial bytes on a pty -> emulated MCU -> simulated robot."""
    from rclpy.executors import SingleThreadedExecutor

    from controller.node import ControllerNode
    from sandswim_core.config import default_config
    from servo_bridge.node import ServoBridgeNode
    from sim_node.node import SimNode

    cfg = default_config()
    link = tmp_path / "mcu"
    sim = SimNode(cfg, mode="realtime", input_="serial", serial_link=str(link),
                  context=ros_context)
    assert link.exists()
    watch = Watch(ros_context)
    bridge = ServoBridgeNode(cfg, port=str(link), context=ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    for n in (sim, watch.node, bridge):
        ex.add_node(n)
    _spin(ex, 1.0)
    ctrl = ControllerNode(cfg, autostart=True, context=ros_context)
    ex.add_node(ctrl)
    try:
        _spin_until_swum(ex, watch, 0.12, 3.0, 15.0)
    finally:
        for n in (ctrl, bridge, sim, watch.node):
            ex.remove_node(n)
            n.destroy_node()
        ex.shutdown()
    assert sim.emulator is None or sim._n_cmd > 100   # targets came from the emulated counters
    _check_swims(watch, 0.1)


def test_fast_mode_runs_ahead_of_the_wall_clock_in_lock_step(ros_context):
    """mode=fast: the controller follows /clock (use_sim_time); sim time outruns wall time and
    every 20 ms frame still gets its command."""
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    from controller.node import ControllerNode
    from sandswim_core.config import default_config
    from sim_node.node import SimNode

    cfg = default_config()
    sim = SimNode(cfg, mode="fast", duration=6.0, context=ros_context)
    watch = Watch(ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(sim)
    ex.add_node(watch.node)
    ctrl = ControllerNode(cfg, autostart=True, context=ros_context,
                          parameter_overrides=[Parameter("use_sim_time", value=True)])
    ex.add_node(ctrl)
    t0 = time.monotonic()
    try:
        while not sim.finished and time.monotonic() - t0 < 60:
            ex.spin_once(timeout_sec=0.001)
        wall = time.monotonic() - t0
        _spin(ex, 0.3)
    finally:
        for n in (ctrl, sim, watch.node):
            ex.remove_node(n)
            n.destroy_node()
        ex.shutdown()
    assert sim.finished
    assert sim._n_cmd > 0.8 * 6.0 / 0.02              # a command for (nearly) every frame
    _check_swims(watch, 0.3)
    print(f"fast mode: 6 s simulated in {wall:.1f} s wall")


def test_sim_robot_command_publishes_and_stops_cleanly_on_ctrl_c(ros_context, ros_env):
    import signal
    import subprocess
    import sys
    from pathlib import Path

    from rclpy.executors import SingleThreadedExecutor

    exe = str(Path(sys.executable).with_name("sandswim"))
    proc = subprocess.Popen([exe, "sim-robot", "--mode", "realtime"], env=ros_env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    watch = Watch(ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(watch.node)
    try:
        end = time.monotonic() + 30
        while len(watch.body) < 20 and time.monotonic() < end and proc.poll() is None:
            ex.spin_once(timeout_sec=0.05)
    finally:
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=20)
        ex.remove_node(watch.node)
        watch.node.destroy_node()
        ex.shutdown()
    assert len(watch.body) >= 20, out
    assert proc.returncode in (0, 130), out
    assert "Traceback" not in out, out
    # no commands: the robot lies still at its start
    assert np.allclose(watch.body, [0.30, 0.18], atol=1e-9)
