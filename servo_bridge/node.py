"""ROS 2 adapter around :class:`servo_bridge.bridge.ServoBridge`: /joint_commands -> serial.

Subscribes ``/joint_commands`` (``sensor_msgs/JointState``, joint_1..joint_N, rad). A heartbeat
thread sends one FRAME every 20 ms (wall clock: the servos and the MCU live in real time),
repeating the last command, and publishes what it sent: ``/servo_frames`` (pulse widths, us) and
``/joint_states`` (the angles those pulses stand for, so clamping is visible). Nothing is
published for a period in which no pulses went out (LIMP, link down).

``/diagnostics`` (name ``sandswim: servo_bridge``), once a second and at once on a change:
ERROR when the serial port is gone or the MCU has not answered for ``reply_timeout_s``; WARN for
clamped joints (with the joint and the requested angle), stale commands (host fail-safe active)
or a tripped MCU watchdog; OK otherwise. Values: link, frames_per_s, crc_errors,
last_reply_age_s, and the MCU counters.

Topic names are relative (a namespace moves them). Parameters, each with a descriptor (unit,
range); read-only start-up ones: ``port`` (device or symlink), ``baud``, ``watchdog_ms`` and
``mcu_failsafe`` (sent to the MCU when the link comes up), ``reconnect_s``,
``realtime_priority`` (SCHED_FIFO for the heartbeat thread), ``publish_joint_states``;
changeable at run time (``ros2 param set``, validated and applied by a callback):
``failsafe`` (hold|neutral|limp, host side, after ``stale_after_s`` s without a command),
``stale_after_s``, ``reply_timeout_s``, ``lock_lead_us`` (the heartbeat
slews its phase so each frame leaves this long after its command arrived: a small, constant
command latency instead of a random 0..20 ms one; 0 = free-running). On a loaded machine the period stays
within a fraction of a millisecond only if every thread that can hold the GIL is real-time too
(else the heartbeat waits for a preempted GIL holder): run the bridge's process under
``chrt -f 50`` (see bench/bridge_timing.py for the figures). ``publish_joint_states``
(default true): false when a simulated robot behind the serial link publishes ``/joint_states``
itself (``sandswim run --robot sim``), so the topic has one source.
"""
from __future__ import annotations

import threading
import time

from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import UInt16MultiArray

from sandswim_core.config import RunConfig
from sandswim_ros import readiness
from sandswim_ros.msgconv import joint_positions, joint_state, uint16_array
from sandswim_ros.node_util import ERROR, OK, WARN, Diagnostics, declare_ranged
from sandswim_ros.topics import (JOINT_COMMANDS, JOINT_STATES, SERVO_FRAMES, joint_names, qos_for,
                                 relative)
from servo_bridge.bridge import Heartbeat, ServoBridge, TickResult
from servo_bridge.calibration import ServoCalibration
from servo_bridge.cd4017 import layout_from_config
from servo_bridge.link import SerialLink
from servo_bridge.protocol import Failsafe, Watchdog

DIAG_NAME = "sandswim: servo_bridge"
#: How long a clamp keeps the diagnostics at WARN after it happened (s).
CLAMP_WARN_S = 1.0


class ServoBridgeNode(Node):
    def __init__(self, cfg: RunConfig, port: str = "/dev/ttyUSB0", baud: int = 115200,
                 failsafe: str = "hold", stale_after_s: float = 0.1, watchdog_ms: int = 100,
                 mcu_failsafe: str = "neutral", reply_timeout_s: float = 0.5,
                 reconnect_s: float = 0.5, realtime_priority: int = 0, lock_lead_us: int = 3000,
                 publish_joint_states: bool = True, **kwargs):
        super().__init__("servo_bridge", **kwargs)
        ro = {"read_only": True}
        p = {
            "port": declare_ranged(self, "port", str(port), description="serial device of the "
                                   "microcontroller (path or symlink; start-up only)", **ro).value,
            "baud": declare_ranged(self, "baud", int(baud), 1200, 4_000_000,
                                   "serial baud rate (bit/s; start-up only)", **ro).value,
            "failsafe": declare_ranged(self, "failsafe", str(failsafe), description=(
                "host fail-safe after stale_after_s without a command: hold | neutral | limp"
                )).value,
            "stale_after_s": declare_ranged(self, "stale_after_s", float(stale_after_s), 0.02, 60.0,
                                            "host fail-safe after this long without a command (s)").value,
            "watchdog_ms": declare_ranged(self, "watchdog_ms", int(watchdog_ms), 20, 60000,
                                          "MCU fail-safe after this long without a frame (ms; sent "
                                          "to the MCU at start-up only)", **ro).value,
            "mcu_failsafe": declare_ranged(self, "mcu_failsafe", str(mcu_failsafe), description=(
                "MCU fail-safe when its watchdog trips: hold | neutral | limp (sent to the MCU at "
                "start-up only)"), **ro).value,
            "reply_timeout_s": declare_ranged(self, "reply_timeout_s", float(reply_timeout_s), 0.02,
                                              60.0, "link ERROR when the MCU is silent this long (s)").value,
            "reconnect_s": declare_ranged(self, "reconnect_s", float(reconnect_s), 0.01, 60.0,
                                          "retry interval while the port is gone (s; start-up only)",
                                          **ro).value,
            "realtime_priority": declare_ranged(
                self, "realtime_priority", int(realtime_priority), 0, 99,
                "SCHED_FIFO priority of the heartbeat thread (0 = normal; needs CAP_SYS_NICE; "
                "start-up only)", **ro).value,
            "lock_lead_us": declare_ranged(
                self, "lock_lead_us", int(lock_lead_us), 0, 15000,
                "phase-lock the heartbeat to send each frame this long (us) after its command "
                "arrives; 0 = free-running").value,
            "publish_joint_states": declare_ranged(
                self, "publish_joint_states", bool(publish_joint_states),
                description="publish joint_states (false when a simulated robot behind the "
                            "serial link publishes them; start-up only)", **ro).value,
        }
        for key in ("failsafe", "mcu_failsafe"):
            Failsafe.parse(p[key])          # ValueError naming the allowed values
        self.params = p
        self.cal = ServoCalibration.from_config(cfg)
        self.names = joint_names(self.cal.n)
        self.link = SerialLink(p["port"], p["baud"], p["reconnect_s"], on_change=self._on_link)
        self.bridge = ServoBridge(self.cal, layout_from_config(cfg), self.link,
                                  failsafe=p["failsafe"], stale_after_s=p["stale_after_s"],
                                  watchdog_ms=p["watchdog_ms"], mcu_failsafe=p["mcu_failsafe"],
                                  reply_timeout_s=p["reply_timeout_s"])
        self.add_on_set_parameters_callback(self._on_params)
        self.pub_frames = self.create_publisher(UInt16MultiArray, relative(SERVO_FRAMES),
                                                qos_for(SERVO_FRAMES))
        # /joint_states belongs to the robot (CONTRACT §3): the bridge stands for the physical
        # robot, but with a simulated robot behind the serial link the simulator publishes it.
        self.pub_states = (self.create_publisher(JointState, relative(JOINT_STATES),
                                                 qos_for(JOINT_STATES))
                           if p["publish_joint_states"] else None)
        self.create_subscription(JointState, relative(JOINT_COMMANDS), self._on_command,
                                 qos_for(JOINT_COMMANDS))
        self.diag = Diagnostics(self, DIAG_NAME, hardware_id=p["port"])
        self._diag_lock = threading.Lock()
        self._last_clamps: tuple = ()
        self._last_clamp_ns = 0
        self._bad_commands = 0
        self._last_level: int | None = None
        self.last_diag: tuple[int, str, dict] | None = None
        self.create_timer(1.0, self.publish_diagnostics)
        self._link_state: str | None = None
        readiness.report("waiting", f"serial link {p['port']}: opening")
        self.create_timer(0.1, self._check_link)
        self.heartbeat = Heartbeat(self.bridge, on_tick=self._on_tick,
                                   realtime_priority=p["realtime_priority"],
                                   lock_lead_us=p["lock_lead_us"]).start()

    # -- parameters ------------------------------------------------------------------------
    def _on_params(self, params):
        """Apply the changeable parameters (``ros2 param set``) once all of them are valid.

        rclpy has already refused the read-only ones and values out of range; the fail-safe
        name is checked here. Heartbeat attributes are single assignments (atomic in Python).
        """
        from rcl_interfaces.msg import SetParametersResult

        try:
            parsed = {q.name: (Failsafe.parse(q.value) if q.name == "failsafe" else q.value)
                      for q in params}
        except ValueError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        for q in params:
            value = parsed[q.name]
            if q.name == "failsafe":
                self.bridge.failsafe = value
            elif q.name == "stale_after_s":
                self.bridge.stale_after_ns = int(value * 1e9)
            elif q.name == "reply_timeout_s":
                self.bridge.reply_timeout_ns = int(value * 1e9)
            elif q.name == "lock_lead_us":
                self.heartbeat.lock_lead_ns = int(value) * 1000
            else:
                continue
            self.params[q.name] = q.value
        return SetParametersResult(successful=True)

    # -- ROS callbacks ---------------------------------------------------------------------
    def _on_command(self, msg: JointState) -> None:
        try:
            angles = (joint_positions(msg, self.names) if msg.name
                      else joint_positions(msg))
            res = self.bridge.command(angles)
        except Exception as exc:  # wrong joints or count: reported, never sent
            self._bad_commands += 1
            self.get_logger().warning(f"ignored /joint_commands message: {exc}",
                                      throttle_duration_sec=1.0)
            return
        if res.clamped:
            new = tuple((c.joint, c.reason) for c in res.clamped) != \
                tuple((c.joint, c.reason) for c in self._last_clamps)
            self._last_clamps = res.clamped
            self._last_clamp_ns = time.monotonic_ns()
            if new:
                self.publish_diagnostics()

    def _on_tick(self, res: TickResult) -> None:
        if not res.sent or res.pulses_us is None:
            return
        now = self.get_clock().now().nanoseconds
        self.pub_frames.publish(uint16_array(res.pulses_us))
        if self.pub_states is not None:
            self.pub_states.publish(joint_state(self.names, res.angles_rad, now))
        level = self._level_now()[0]
        if level != self._last_level:
            self.publish_diagnostics()

    def _on_link(self, up: bool, detail: str) -> None:
        self.publish_diagnostics()

    def link_problem(self, st=None) -> str | None:
        """What is wrong with the serial link, in words (None: up, the MCU answers)."""
        st = st or self.bridge.stats()
        port = self.params["port"]
        if not st.port_open:
            return f"serial link down: {st.last_error or port + ': not opened yet'}"
        if not st.link_up:
            age = ("no reply yet" if st.last_reply_age_s is None
                   else f"no reply for {st.last_reply_age_s:.1f} s")
            return (f"the microcontroller does not answer on {port} ({age}): wrong baud rate "
                    f"(--baud, now {self.params['baud']}), wrong firmware, or not the servo "
                    f"board on this port")
        return None

    def _check_link(self) -> None:
        """Log each change of the link's state on the console, and report readiness: the bridge
        is ready once the microcontroller answers."""
        problem = self.link_problem()
        state = "up" if problem is None else problem.split(":")[0]
        if state == self._link_state:
            if problem is not None:
                readiness.report("waiting", problem)
            return
        self._link_state = state
        if problem is None:
            self.get_logger().info(f"serial link up on {self.params['port']}: the "
                                   "microcontroller answers")
            readiness.report("ready", f"serial link up on {self.params['port']}")
        else:
            if "does not answer" in problem:
                self.get_logger().error(problem)   # open failures are logged by the link
            readiness.report("waiting", problem)

    # -- diagnostics -----------------------------------------------------------------------
    def _level_now(self) -> tuple[int, str, dict]:
        st = self.bridge.stats()
        values = st.as_values()
        problems: list[tuple[int, str]] = []
        link_problem = self.link_problem(st)
        if link_problem is not None:
            problems.append((ERROR, link_problem))
        if st.stale:
            problems.append((WARN, f"no joint command for over {self.params['stale_after_s']} s: "
                                   f"fail-safe {st.mode}"))
        if st.mcu is not None and st.mcu.watchdog == Watchdog.TRIPPED and st.link_up:
            problems.append((WARN, f"MCU watchdog tripped: fail-safe {st.mcu.failsafe.name.lower()}"))
        if self._last_clamps and time.monotonic_ns() - self._last_clamp_ns < CLAMP_WARN_S * 1e9:
            problems.append((WARN, "clamped: " + "; ".join(c.describe() for c in self._last_clamps)))
            for c in self._last_clamps:
                values[f"clamped_joint_{c.joint}_requested_rad"] = f"{c.requested_rad:.6g}"
        if self._bad_commands:
            values["ignored_commands"] = self._bad_commands
        values["heartbeat_overruns"] = self.heartbeat.overruns if hasattr(self, "heartbeat") else 0
        if not problems:
            return OK, f"link up, {st.frames_per_s:.0f} frames/s", values
        level = max(lvl for lvl, _ in problems)
        return level, "; ".join(m for _, m in sorted(problems, key=lambda x: -x[0])), values

    def publish_diagnostics(self) -> None:
        with self._diag_lock:
            level, message, values = self._level_now()
            self._last_level = level
            self.last_diag = (level, message, values)
            self.diag.update(level, message, **values)

    def destroy_node(self):
        self.heartbeat.stop()
        self.link.close()
        return super().destroy_node()
