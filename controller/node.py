"""ROS 2 adapter around :class:`controller.wave.WaveGenerator`: publishes ``/joint_commands``.

One ``sensor_msgs/JointState`` per 20 ms frame, ``header.stamp`` = the frame's time on the node's
clock (wall or ``/clock`` with ``use_sim_time``). Frame times are exact multiples of 20 ms from
the first frame (``t0 + k*20 ms``), whatever the scheduling jitter of the timer callback; a late
callback publishes every frame that has come due (frames skipped after a stall of over a second
are counted in ``/diagnostics``).

Parameters (ranges enforced by rclpy; ``--ros-args -p frequency:=0.5`` or ``--params-file``
set them at start, over the run configuration): ``frequency`` Hz, ``amplitude`` rad,
``allow_saturation``; read-only start-up ones ``periods`` (waves on the body) and
``ramp_cycles`` (cycles). The topic name is relative (a namespace moves it). Changing ``frequency`` or ``amplitude`` while running keeps
the phase continuous and ramps the amplitude (no angle jump); an unsafe value is rejected with
the reason. Services (``std_srvs/Trigger``): ``~/start``, ``~/pause``, ``~/resume``, ``~/stop``.
"""
from __future__ import annotations

import math
import threading

from rcl_interfaces.msg import SetParametersResult
from rclpy._rclpy_pybind11 import RCLError
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from controller.safety import check_wave, joint_limits
from controller.wave import State, WaveGenerator
from sandswim_core.config import RunConfig
from sandswim_core.constants import FRAME_PERIOD_NS
from sandswim_core.errors import SafetyError
from sandswim_core.realtime import DeadlineLoop, Overrun, periods_due, set_realtime
from sandswim_ros import readiness
from sandswim_ros.msgconv import joint_state
from sandswim_ros.node_util import OK, WARN, Diagnostics, declare_ranged
from sandswim_ros.topics import JOINT_COMMANDS, joint_names, qos_for, relative

#: A late wake-up publishes every frame that came due (recorders and simulators under sim time
#: need each 20 ms frame); after a stall of over a second it resumes at the present frame.
OVERRUN = Overrun.CATCH_UP


class ControllerNode(Node):
    def __init__(self, cfg: RunConfig, autostart: bool = True, allow_saturation: bool = False,
                 wait_for_subscribers: int = 0, max_frames: int | None = None,
                 realtime_priority: int = 0, **kwargs):
        super().__init__("controller", **kwargs)
        w = cfg.wave
        self._p_freq = declare_ranged(self, "frequency", w.frequency, 1e-3, 20.0, "wave frequency f (Hz)")
        self._p_amp = declare_ranged(self, "amplitude", w.amplitude, 0.0, math.pi / 2,
                                     "joint amplitude beta0 (rad)")
        p_periods = declare_ranged(self, "periods", float(w.periods), 1e-3, 10.0,
                                   "waves on the body xi (start-up only)", read_only=True)
        p_ramp = declare_ranged(self, "ramp_cycles", float(w.ramp_cycles), 0.0, 100.0,
                                "amplitude ramp at start (cycles; start-up only)", read_only=True)
        allow_saturation = declare_ranged(
            self, "allow_saturation", allow_saturation,
            description="allow peak joint speed above the servo's rated speed").value
        # --ros-args -p / --params-file values override the run configuration's
        cfg = cfg.with_changes(wave={"frequency": self._p_freq.value, "amplitude": self._p_amp.value,
                                     "periods": p_periods.value, "ramp_cycles": p_ramp.value})
        self.cfg = cfg
        w = cfg.wave
        check_wave(w, cfg.servo, allow_saturation)
        self.gen = WaveGenerator(w.motors, w.periods, w.frequency, w.amplitude, w.ramp_cycles,
                                 limits=joint_limits(cfg.servo))
        self.names = joint_names(w.motors)
        self.pub = self.create_publisher(JointState, relative(JOINT_COMMANDS),
                                         qos_for(JOINT_COMMANDS))
        self.diag = Diagnostics(self, "sandswim: controller")
        self._autostart = autostart
        self._wait_for = wait_for_subscribers
        self._max_frames = max_frames
        self._t0_ns: int | None = None
        self._frame = 0           # index of the next frame to publish
        self.frames_published = 0
        self.frames_missed = 0
        self.done = threading.Event()  # set after max_frames
        #: The wall-clock frame clock (its wake-up lateness is reported in /diagnostics).
        self.clock_loop = DeadlineLoop(FRAME_PERIOD_NS, OVERRUN)
        self._lock = threading.Lock()  # generator state: frame thread vs. executor callbacks
        self.add_on_set_parameters_callback(self._on_params)
        for name, fn in (("start", self._srv_start), ("pause", self._srv_pause),
                         ("resume", self._srv_resume), ("stop", self._srv_stop)):
            self.create_service(Trigger, f"~/{name}", fn)
        self.create_timer(1.0, self._publish_diagnostics)
        readiness.report("waiting", f"for {wait_for_subscribers} subscriber(s) of "
                                    f"{JOINT_COMMANDS}")
        self.sim_time = bool(self.get_parameter("use_sim_time").value)
        if self.sim_time:
            # Under /clock the ROS timer fires as simulated time passes.
            self.timer = self.create_timer(FRAME_PERIOD_NS / 1e9, self._tick)
            self._thread = None
        else:
            # Wall time: a dedicated thread sleeping to absolute monotonic deadlines keeps the
            # 50 Hz period independent of executor load (services, parameters, diagnostics).
            self._stop_thread = threading.Event()
            self._thread = threading.Thread(target=self._frame_loop, args=(realtime_priority,),
                                            name="frame-clock", daemon=True)
            self._thread.start()

    # -- time -------------------------------------------------------------------------------
    def _now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    def _frame_time(self, k: int) -> float:
        return k * FRAME_PERIOD_NS / 1e9

    # -- frame loop -------------------------------------------------------------------------
    def _frame_loop(self, priority: int) -> None:
        set_realtime(priority)
        while self.pub.get_subscription_count() < self._wait_for:
            if self._stop_thread.wait(0.005):
                return
        self.clock_loop.start()
        self._begin(self._now_ns())
        for k in self.clock_loop.periods(self._stop_thread):
            if not self.context.ok():  # Ctrl-C shut the context down before destroy_node()
                return
            try:
                if self._publish_due(k):
                    return
            except RCLError:
                if not self.context.ok():
                    return  # shut down between the check and the publish
                raise

    def _begin(self, now_ns: int) -> None:
        with self._lock:
            self._t0_ns = now_ns
            if self._autostart:
                self.gen.start(0.0)
        readiness.report("ready", f"frame clock running, wave {self.gen.state.value}, "
                                  f"{self.pub.get_subscription_count()} subscriber(s)")

    def _tick(self) -> None:
        now = self._now_ns()
        if self._t0_ns is None:
            if now == 0:  # sim time before the first /clock message
                return
            if self.pub.get_subscription_count() < self._wait_for:
                return
            self._begin(now)
        if self._publish_due((now - self._t0_ns) // FRAME_PERIOD_NS):
            self.timer.cancel()

    def _publish_due(self, due: int) -> bool:
        """Publish every frame up to index ``due``; True once ``max_frames`` are out."""
        with self._lock:
            first, missed = periods_due(self._frame, due, OVERRUN)
            self.frames_missed += missed
            self._frame = first
            while self._frame <= due:
                self._publish_frame(self._frame)
                if self._max_frames is not None and self.frames_published >= self._max_frames:
                    self.done.set()
                    return True
        return False

    def _publish_frame(self, k: int) -> None:
        angles = self.gen.angles(self._frame_time(k))
        self.pub.publish(joint_state(self.names, angles, self._t0_ns + k * FRAME_PERIOD_NS))
        self._frame = k + 1
        self.frames_published += 1

    def destroy_node(self):
        if self._thread is not None:
            self._stop_thread.set()
            self._thread.join(timeout=1.0)
        return super().destroy_node()

    def wave_time(self) -> float:
        """Time (s) on the wave's own axis: 0 at the first frame."""
        if self._t0_ns is None:
            return 0.0
        return (self._now_ns() - self._t0_ns) / 1e9

    # -- parameters -------------------------------------------------------------------------
    def _on_params(self, params) -> SetParametersResult:
        w = self.cfg.wave
        new = {"frequency": self.gen.frequency, "amplitude": self.gen.amplitude}
        allow = self.get_parameter("allow_saturation").value
        for p in params:
            if p.name in new:
                new[p.name] = float(p.value)
            elif p.name == "allow_saturation":
                allow = bool(p.value)
        cand = type(w)(w.motors, w.periods, new["frequency"], new["amplitude"], w.ramp_cycles)
        try:
            check_wave(cand, self.cfg.servo, allow)
        except SafetyError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        with self._lock:
            t = self._frame_time(self._frame)
            if new["frequency"] != self.gen.frequency:
                self.gen.set_frequency(new["frequency"], t)
            if new["amplitude"] != self.gen.amplitude:
                self.gen.set_amplitude(new["amplitude"], t)
        self.get_logger().info(f"wave now f = {self.gen.frequency:g} Hz, beta0 = {self.gen.amplitude:.4g} rad")
        return SetParametersResult(successful=True)

    # -- services ---------------------------------------------------------------------------
    def _reply(self, response, ok: bool, what: str):
        response.success = ok
        response.message = f"{what}" if ok else f"cannot {what}: wave is {self.gen.state.value}"
        self.get_logger().info(response.message)
        return response

    def _srv_start(self, request, response):
        with self._lock:
            ok = self._t0_ns is not None and self.gen.state in (State.IDLE, State.STOPPED)
            if ok:
                self.gen.start(self._frame_time(self._frame))
        return self._reply(response, ok, "start")

    def _transition(self, response, method, what: str):
        """Apply a generator transition at the next frame's time (under the frame lock)."""
        with self._lock:
            ok = method(self._frame_time(self._frame))
        return self._reply(response, ok, what)

    def _srv_pause(self, request, response):
        return self._transition(response, self.gen.pause, "pause")

    def _srv_resume(self, request, response):
        return self._transition(response, self.gen.resume, "resume")

    def _srv_stop(self, request, response):
        return self._transition(response, self.gen.stop, "stop")

    def _publish_diagnostics(self) -> None:
        level = WARN if self.frames_missed else OK
        timing = self.clock_loop.lateness_summary()
        self.diag.update(level, f"wave {self.gen.state.value}",
                         frequency_hz=self.gen.frequency, amplitude_rad=self.gen.amplitude,
                         frames_published=self.frames_published, frames_missed=self.frames_missed,
                         **timing)
