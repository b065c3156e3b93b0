"""ROS 2 adapter of the simulated robot: the same topics as the physical one (CONTRACT §3).

Input, one of:
  * ``/joint_commands`` (``input:=topic``): the controller's frames act when they arrive;
  * the serial byte stream through the microcontroller emulator (``input:=serial``, hardware in
    the loop): the servo bridge writes to the emulator's pty (``serial_link`` path); the joint
    targets the emulated counters actually produce (inverse calibration of the pulses) drive the
    simulated servos.

Output: ``/joint_states`` (simulated angles, rates, torques as effort), ``/clock`` (sim time),
``/sim/segment_poses``, ``/sim/joint_torques``, ``/sim/body_pose`` (ground truth), optionally
``/camera/image_raw`` rendered by :mod:`sim_node.render` (overhead pinhole camera) so the
tracker runs on simulated video, and ``/diagnostics``; all at the camera rate.

With ``render`` it also publishes ``/camera/camera_info`` (``sensor_msgs/CameraInfo`` of the
rendered camera, one per image). ``/tf`` (container -> body -> segment_1..N -> marker_head /
marker_tail) and ``/tf_static`` (container -> camera) come from :mod:`sandswim_ros.scene`, the
frames sim-run writes into its bags; they need the ``tf2_msgs`` Python package, which a system
ROS has and the PyPI wheels lack (without it the node says so once and publishes no /tf).
Topic names are relative (a namespace moves them); parameter ``camera_fps`` is read-only.

With ``render``, ``calibration_out`` writes the tracking calibration file (CONTRACT §7) of the
rendered camera, so ``tracking`` can run on the simulated images as on real ones.

Time: ``mode:=realtime`` follows the wall clock; ``mode:=fast`` runs as fast as possible under
sim time (``/clock``): after each 20 ms frame it waits (up to ``lockstep_timeout`` s of wall
time) for the next command, so a controller on ``use_sim_time`` stays in lock step.
Stamps are sim time from 0 at start (``realtime``: sim time = wall time since start, offset to
the wall epoch so other nodes on the wall clock agree).
"""
from __future__ import annotations

import math
import threading
import time
from collections import deque

import numpy as np
from geometry_msgs.msg import Pose, PoseArray, PoseStamped
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CameraInfo, Image, JointState

from sandswim_core.config import RunConfig
from sandswim_core.constants import FRAME_PERIOD_S
from sandswim_ros import msgconv, readiness, scene
from sandswim_ros import topics as T
from sandswim_ros.node_util import OK, WARN, Diagnostics, declare_ranged

from .effects import Effect
from .backends import make_stepper
from .simulate import warm_up

#: Commands kept for the latency effect (s of history).
HISTORY_S = 2.0
#: Camera samples one step may render; a larger (late) batch renders only its newest image.
MAX_RENDER_BATCH = 3


#: Wall time (ns) for a command to come back through controller, bridge, pty and emulator
#: after a /clock message (two 20 ms emulator periods): lock step with serial input.
SERIAL_ROUND_TRIP_NS = 40_000_000

#: Niceness of the simulator's physics and renderer (see SimNode.__init__).
SIM_NICE = 5


def _lower_priority(increment: int) -> int:
    """Add ``increment`` to this thread's niceness (always permitted); returns the new value."""
    import os

    try:
        return os.nice(increment)
    except OSError:
        return os.nice(0)


def wall_reached(pose: np.ndarray, half_length: float) -> str | None:
    """Which wall of the container (CONTRACT §2: x in [0, 1.10], y in [0, 0.36] m) a segment
    end touches, for segment poses ``pose`` (N, 3: x, y, heading) and half a segment's length
    (m); None inside."""
    from sandswim_core.constants import CONTAINER_LENGTH_M as CONTAINER_LENGTH
    from sandswim_core.constants import CONTAINER_WIDTH_M as CONTAINER_WIDTH

    d = half_length * np.c_[np.cos(pose[:, 2]), np.sin(pose[:, 2])]
    ends = np.concatenate([pose[:, :2] + d, pose[:, :2] - d])
    for hit, name, where in ((ends[:, 0].max() >= CONTAINER_LENGTH, "end", f"x = {CONTAINER_LENGTH} m"),
                             (ends[:, 0].min() <= 0.0, "start", "x = 0"),
                             (ends[:, 1].max() >= CONTAINER_WIDTH, "side", f"y = {CONTAINER_WIDTH} m"),
                             (ends[:, 1].min() <= 0.0, "side", "y = 0")):
        if hit:
            return f"the robot reached the container's {name} wall ({where})"
    return None


def _pose(x: float, y: float, heading: float) -> Pose:
    p = Pose()
    p.position.x, p.position.y = float(x), float(y)
    p.orientation.z, p.orientation.w = math.sin(0.5 * heading), math.cos(0.5 * heading)
    return p


class SimNode(Node):
    """The simulated robot. ``effects``: list of :class:`sim_node.effects.Effect`."""

    def __init__(self, cfg: RunConfig, effects: list[Effect] | None = None, mode: str = "realtime",
                 input_: str = "topic", serial_link: str | None = None, render: bool = False,
                 image_size: tuple[int, int] = (640, 360), duration: float | None = None,
                 lockstep_timeout: float = 0.5, calibration_out: str | None = None,
                 physics: str = "rft", physics_options: dict | None = None, **kwargs):
        super().__init__("sim_robot", **kwargs)
        if mode not in ("realtime", "fast"):
            raise ValueError(f"mode = {mode!r}: realtime or fast")
        if input_ not in ("topic", "serial"):
            raise ValueError(f"input = {input_!r}: topic or serial")
        self.cfg = cfg
        self.mode = mode
        self.input = input_
        # Compile (or load from the numba cache) before anything runs on a clock: a compile
        # inside the first step stalls the process (and the emulated microcontroller in it) for
        # seconds, and the body then catches up in a burst. The DEM stepper compiles and
        # prepares its bed when it is made.
        readiness.report("compiling", f"{physics} simulator kernels (numba; cached after the "
                         "first run)")
        t_warm = time.monotonic()
        if physics == "rft":
            warm_up(cfg)
        # the physics backend (sim_node.backends): rft, or dem on a prepared bed
        self.sim = make_stepper(physics, cfg, effects, **(physics_options or {}))
        self.warm_up_s = time.monotonic() - t_warm
        readiness.report("starting", f"kernels warm in {self.warm_up_s:.1f} s")
        self.names = T.joint_names(self.sim.n_joints)
        declare_ranged(self, "camera_fps", float(cfg.camera.fps), 1.0, 1000.0,
                       "rate of /clock, /joint_states, /sim/... and camera images (Hz; start-up "
                       "only)", read_only=True)
        self.out_dt = 1.0 / float(self.get_parameter("camera_fps").value)
        self.duration = duration
        self.lockstep_timeout = float(lockstep_timeout)
        self._lock = threading.Lock()
        self._cmd_t: deque[float] = deque()
        self._cmd: deque[np.ndarray] = deque()
        self._n_cmd = 0
        self._used_cmd = 0
        self._t = 0.0                       # sim time (s) integrated so far
        self._next_out = self.out_dt
        self._wall0 = time.monotonic()
        self._epoch_ns = time.time_ns() if mode == "realtime" else 0
        self._wait_since: float | None = None
        self.finished = False
        self.stop_reason = ""      # why the simulation ended early (the container's wall)
        self._frame_out_ns = 0     # monotonic ns when the last frame's samples were published
        self._ready = False

        q = T.qos_for
        rel = T.relative
        self.pub_js = self.create_publisher(JointState, rel(T.JOINT_STATES), q(T.JOINT_STATES))
        self.pub_clock = self.create_publisher(Clock, rel(T.CLOCK), q(T.CLOCK))
        self.pub_segs = self.create_publisher(PoseArray, rel(T.SIM_SEGMENT_POSES),
                                              q(T.SIM_SEGMENT_POSES))
        self.pub_tq = self.create_publisher(JointState, rel(T.SIM_JOINT_TORQUES),
                                            q(T.SIM_JOINT_TORQUES))
        self.pub_body = self.create_publisher(PoseStamped, rel(T.SIM_BODY_POSE), q(T.SIM_BODY_POSE))
        self.pub_tf = self._tf_publishers()
        self.diag = Diagnostics(self, "sandswim: simulated robot", hardware_id="sim")
        self.renderer = None
        if render:
            from .render import Camera, Renderer

            self.renderer = Renderer(cfg, Camera.default_for(cfg, width=image_size[0],
                                                             height=image_size[1]))
            if calibration_out:
                # the tracking calibration (CONTRACT §7) of exactly this rendered camera
                self.renderer.camera.write_calibration(calibration_out, cfg.robot.mast_height)
            self.pub_img = self.create_publisher(Image, rel(T.CAMERA_IMAGE), q(T.CAMERA_IMAGE))
            self.pub_info = self.create_publisher(CameraInfo, rel(T.CAMERA_INFO), q(T.CAMERA_INFO))
            self._camera_info = msgconv.camera_info_msg(self.renderer.camera)
            self._publish_static_tf(self.renderer.camera)
        self.emulator = None
        self.nice = _lower_priority(0)
        if input_ == "topic":
            self.create_subscription(JointState, rel(T.JOINT_COMMANDS), self._on_command,
                                     q(T.JOINT_COMMANDS))
        else:
            from servo_bridge.calibration import ServoCalibration
            from servo_bridge.emulator import EmulatorProcess

            # its own process: its 20 ms periods never wait for this one's physics or renderer
            self.emulator = EmulatorProcess(ServoCalibration.from_config(cfg), self._on_targets,
                                            link_path=serial_link)
            self.serial_path = self.emulator.link_path or self.emulator.path
            # The physics and the renderer (this thread, which spins the node) yield the CPU
            # to the 20 ms loops of the emulator, the bridge and the controller (on Linux the
            # niceness is per thread: the emulator's process keeps its own).
            self.nice = _lower_priority(SIM_NICE)
        period = FRAME_PERIOD_S if mode == "realtime" else 0.001
        self.create_timer(period, self._step)
        self.create_timer(1.0, self._diagnose)
        # Sim time 0 = now, after the set-up (the renderer's background takes a second or two).
        self._wall0 = time.monotonic()
        self._epoch_ns = time.time_ns() if mode == "realtime" else 0
        self._publish_sample(self.sim.sample(), 0)
        self._wall_last_diag = time.monotonic()
        self._t_last_diag = 0.0
        self.get_logger().info(
            f"simulated robot: {cfg.robot.segments} segments, {mode}, input {input_}"
            + (f" on {self.serial_path}" if self.emulator else "")
            + (f", effects {', '.join(map(str, effects))}" if effects else ""))

    # -- scene -----------------------------------------------------------------------------
    def _tf_publishers(self):
        """(/tf, /tf_static) publishers, or None where tf2_msgs is not installed."""
        try:
            from tf2_msgs.msg import TFMessage
        except ImportError:
            self.get_logger().info("tf2_msgs is not installed (no PyPI wheel): no /tf from the "
                                   "live simulator; sim-run bags carry it")
            return None
        return (self.create_publisher(TFMessage, T.relative(T.TF), T.qos_for(T.TF)),
                self.create_publisher(TFMessage, T.relative(T.TF_STATIC), T.qos_for(T.TF_STATIC)))

    def _publish_static_tf(self, camera) -> None:
        if self.pub_tf is not None:
            trans, quat = scene.camera_transform(camera)
            self.pub_tf[1].publish(msgconv.tf_message(
                [(scene.CONTAINER, scene.CAMERA, trans[None], quat[None])], self._epoch_ns))

    # -- inputs ----------------------------------------------------------------------------
    def _add_command(self, positions: np.ndarray, t_mono_ns: int | None = None) -> None:
        with self._lock:
            # a command acts from when it arrives (``t_mono_ns``: when the emulated counters
            # produced it): wall time in realtime mode (never before what is already
            # integrated), the current sim time in fast mode
            t = self._t
            if self.mode == "realtime":
                now = time.monotonic() if t_mono_ns is None else t_mono_ns / 1e9
                t = max(t, now - self._wall0)
            self._cmd_t.append(t)
            self._cmd.append(np.asarray(positions, dtype=float))
            # On sim time the emulator repeats the last frame every 20 ms of wall time: only a
            # frame produced a serial round trip after the last /clock carries the controller's
            # answer to it (lock step); earlier ones are the previous command again.
            if not (self.mode == "fast" and t_mono_ns is not None
                    and t_mono_ns < self._frame_out_ns + SERIAL_ROUND_TRIP_NS):
                self._n_cmd += 1
            while self._cmd_t and self._cmd_t[0] < t - HISTORY_S and len(self._cmd_t) > 1:
                self._cmd_t.popleft()
                self._cmd.popleft()

    def _on_command(self, msg: JointState) -> None:
        try:
            pos = msgconv.joint_positions(msg, self.names)
        except ValueError as exc:
            self.get_logger().warning(f"ignored /joint_commands: {exc}")
            return
        if not np.all(np.isfinite(pos)):
            self.get_logger().warning("ignored /joint_commands with non-finite angles")
            return
        self._add_command(pos)

    def _on_targets(self, angles_rad, t_ns: int) -> None:
        """Emulator callback (its own thread): the pulses the counters produced this period."""
        self._add_command(np.asarray(angles_rad, dtype=float), t_ns)

    # -- stepping --------------------------------------------------------------------------
    def _step(self) -> None:
        if self.finished:
            return
        if not self._ready:
            self._ready = True   # spinning, first sample out, the emulator's pty (if any) up
            readiness.report("ready", f"first sample out; kernels warm in {self.warm_up_s:.1f} s"
                             + (f"; microcontroller emulator on {self.serial_path}"
                                if self.emulator else ""))
        if self.mode == "realtime":
            target = time.monotonic() - self._wall0
        else:
            # lock step: a new frame once the command of the last one came (or a timeout)
            waiting_for = self._used_cmd < self._n_cmd
            has_source = (self.emulator is not None
                          or self.count_publishers(T.relative(T.JOINT_COMMANDS)) > 0)
            if has_source and not waiting_for:
                now = time.monotonic()
                if self._wait_since is None:
                    self._wait_since = now
                if now - self._wait_since < self.lockstep_timeout:
                    return
            self._wait_since = None
            target = self._t + FRAME_PERIOD_S
        if self.duration is not None:
            target = min(target, self.duration)
        if target <= self._t + 1e-9:
            if self.duration is not None and self._t >= self.duration - 1e-9:
                self.finished = True
            return
        with self._lock:
            ct = np.array(self._cmd_t) if self._cmd_t else np.zeros(0)
            cm = np.array(self._cmd) if self._cmd else np.zeros((0, self.sim.n_joints))
            self._used_cmd = self._n_cmd
        n_out = int(math.floor((target - self._next_out) / self.out_dt + 1e-9)) + 1
        out_t = self._next_out + self.out_dt * np.arange(max(n_out, 0))
        if ct.size == 0:   # nothing commanded yet: servos hold their neutral
            ct, cm = np.zeros(1), self.sim.holding_command()[None]
        s = self.sim.advance(target, ct, cm, out_t)
        with self._lock:
            self._t = target
        n = s["t"].size
        for k in range(n):
            # Behind the wall clock (a slow start, a loaded machine) the camera drops frames, as
            # a real one does (gaps in the image stamps), instead of rendering the backlog and
            # falling further behind: only the newest image of a late batch is rendered.
            render = n <= MAX_RENDER_BATCH or k == n - 1
            self._publish_sample({key: v[k:k + 1] for key, v in s.items()}, k, render=render)
        self._frame_out_ns = time.monotonic_ns()   # this frame's /clock is out
        if s["t"].size:
            self._next_out = float(s["t"][-1]) + self.out_dt
            pose = s["segment_pose"][-1]
            wall = wall_reached(pose, 0.5 * self.cfg.robot.segment_length)
            if wall:
                # the model has no walls: end the run where a real robot would be stopped
                self.finished = True
                self.stop_reason = f"{wall} at t = {float(s['t'][-1]):.2f} s: simulation stopped"
                self.get_logger().warning(self.stop_reason)
                self._diagnose()

    def _publish_sample(self, s: dict, _k: int, render: bool = True) -> None:
        t = float(s["t"][0])
        ns = self._epoch_ns + int(round(t * 1e9))
        stamp = msgconv.ns_to_stamp(ns)
        pose = s["segment_pose"][0]
        self.pub_clock.publish(Clock(clock=stamp))
        self.pub_js.publish(msgconv.joint_state(self.names, s["joint_angle"][0], ns,
                                                velocities=s["joint_rate"][0],
                                                efforts=s["torque"][0]))
        self.pub_tq.publish(msgconv.joint_state(self.names, s["joint_angle"][0], ns,
                                                efforts=s["torque"][0]))
        arr = PoseArray()
        arr.header.stamp = stamp
        arr.header.frame_id = "container"
        arr.poses = [_pose(*p) for p in pose]
        self.pub_segs.publish(arr)
        body = PoseStamped()
        body.header = arr.header
        body.pose = _pose(pose[:, 0].mean(), pose[:, 1].mean(), pose[:, 2].mean())
        self.pub_body.publish(body)
        self.last_body = (t, float(pose[:, 0].mean()), float(pose[:, 1].mean()))
        self.last_residual = float(s["residual"][0])
        if self.pub_tf is not None:
            self.pub_tf[0].publish(msgconv.tf_message(
                scene.robot_transforms(pose[None], self.cfg.robot), ns))
        if self.renderer is not None and render:
            self.pub_img.publish(msgconv.image_msg(self.renderer.render(pose, t), ns, scene.CAMERA))
            self._camera_info.header.stamp = stamp
            self.pub_info.publish(self._camera_info)

    def _diagnose(self) -> None:
        now = time.monotonic()
        rate = (self._t - self._t_last_diag) / max(now - self._wall_last_diag, 1e-9)
        self._wall_last_diag, self._t_last_diag = now, self._t
        level = OK if getattr(self, "last_residual", 0.0) < 1e-6 and not self.stop_reason else WARN
        self.diag.update(level, self.stop_reason or ("simulating" if not self.finished
                                                     else "finished"),
                         sim_time_s=f"{self._t:.3f}", realtime_factor=f"{rate:.2f}",
                         commands=self._n_cmd, input=self.input, mode=self.mode,
                         niceness=self.nice, camera_fps=f"{1.0 / self.out_dt:g}",
                         emulator="own process" if self.emulator is not None else "none",
                         balance_residual=f"{getattr(self, 'last_residual', 0.0):.2e}")

    def destroy_node(self):
        if self.emulator is not None:
            self.emulator.close()
        return super().destroy_node()


def main(cfg: RunConfig, effects=None, context=None, **kwargs) -> None:
    """Run the simulated robot until Ctrl-C (or ``duration`` s of sim time)."""
    import rclpy

    from sandswim_ros.node_util import init_ros, run_nodes

    if not rclpy.ok(context=context):
        init_ros(context)
    node = SimNode(cfg, effects, context=context, **kwargs)
    run_nodes([node], context=context)
