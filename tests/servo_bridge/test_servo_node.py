"""The bridge node over real rclpy/Fast DDS, talking to the MCU emulator over a real pty."""
from __future__ import annotations

import time

import numpy as np
import pytest

from sandswim_core.config import default_config
from servo_bridge.emulator import McuEmulator

pytestmark = pytest.mark.ros
CFG = default_config()


class Harness:
    """A test node: publishes /joint_commands, records /servo_frames, /joint_states, /diagnostics."""

    def __init__(self, ctx, bridge_node):
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from sensor_msgs.msg import JointState
        from std_msgs.msg import UInt16MultiArray

        from sandswim_ros.topics import (DIAGNOSTICS, JOINT_COMMANDS, JOINT_STATES, SERVO_FRAMES,
                                         qos_for)

        self.node = Node("bridge_test", context=ctx)
        self.pub = self.node.create_publisher(JointState, JOINT_COMMANDS, qos_for(JOINT_COMMANDS))
        self.frames, self.states, self.diags = [], [], []
        self.node.create_subscription(UInt16MultiArray, SERVO_FRAMES,
                                      lambda m: self.frames.append(tuple(m.data)), qos_for(SERVO_FRAMES))
        self.node.create_subscription(JointState, JOINT_STATES,
                                      lambda m: self.states.append(np.array(m.position)),
                                      qos_for(JOINT_STATES))
        self.node.create_subscription(DiagnosticArray, DIAGNOSTICS, self._diag, qos_for(DIAGNOSTICS))
        self.executor = SingleThreadedExecutor(context=ctx)
        self.executor.add_node(self.node)
        self.executor.add_node(bridge_node)
        self.angles = np.zeros(6)
        self.commanding = True
        self._next_cmd = 0.0

    def _diag(self, msg):
        for st in msg.status:
            if st.name == "sandswim: servo_bridge":
                self.diags.append((st.level[0] if isinstance(st.level, bytes) else st.level,
                                   st.message, {kv.key: kv.value for kv in st.values},
                                   time.monotonic()))

    def command(self):
        from sandswim_ros.msgconv import joint_state
        from sandswim_ros.topics import joint_names

        self.pub.publish(joint_state(joint_names(6), self.angles, time.time_ns()))

    def spin_until(self, cond, timeout):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if self.commanding and time.monotonic() >= self._next_cmd:   # the controller's 50 Hz
                self.command()
                self._next_cmd = time.monotonic() + 0.02
            if cond():
                return True
            self.executor.spin_once(timeout_sec=0.005)
        return cond()


def test_node_commands_clamps_link_loss_and_recovery(ros_context, tmp_path):
    from sandswim_ros.node_util import ERROR, OK, WARN
    from servo_bridge.node import ServoBridgeNode

    outputs = []
    emu = McuEmulator(None, CFG, on_output=outputs.append, link_path=str(tmp_path / "mcu")).start()
    node = ServoBridgeNode(CFG, port=emu.link_path, context=ros_context, stale_after_s=0.5,
                           failsafe="neutral",
                           watchdog_ms=100, mcu_failsafe="neutral", reply_timeout_s=0.2,
                           reconnect_s=0.05)
    h = Harness(ros_context, node)
    try:
        assert h.spin_until(lambda: h.pub.get_subscription_count() >= 1, 10)
        h.angles = np.array([0.3, -0.3, 0.0, 0.5, -0.5, 0.1])
        want = (1672, 1328, 1500, 1786, 1214, 1557)
        assert h.spin_until(lambda: h.frames and h.frames[-1] == want, 10)
        assert h.spin_until(lambda: outputs[-1].pulses_us == want, 5)
        assert h.spin_until(lambda: np.allclose(h.states[-1], h.angles, atol=1e-3), 5)
        assert h.spin_until(lambda: h.diags and h.diags[-1][0] == OK
                            and float(h.diags[-1][2]["frames_per_s"]) > 40, 5), h.diags[-3:]
        v = h.diags[-1][2]
        assert v["link"] == "up" and 40 < float(v["frames_per_s"]) < 60 and v["crc_errors"] == "0"
        assert float(v["last_reply_age_s"]) < 0.1

        # A clamped joint: pulses at the limit, WARN naming the joint and the requested angle.
        h.angles = np.array([0.3, -0.3, 2.5, 0.5, -0.5, 0.1])
        assert h.spin_until(lambda: h.frames[-1][2] == 2400, 5)
        assert h.spin_until(lambda: h.diags[-1][0] == WARN and "joint_3" in h.diags[-1][1], 5)
        assert "2.5 rad" in h.diags[-1][1]
        assert h.diags[-1][2]["clamped_joint_3_requested_rad"] == "2.5"
        assert h.spin_until(lambda: abs(h.states[-1][2] - 900 / 572.96) < 1e-3, 5)
        h.angles = np.array([0.3, -0.3, 0.0, 0.5, -0.5, 0.1])

        # A message for the wrong joints is ignored and counted, never sent.
        from sandswim_ros.msgconv import joint_state
        h.pub.publish(joint_state(["joint_1", "joint_2"], [1.0, 1.0], time.time_ns()))
        assert h.spin_until(lambda: h.diags[-1][2].get("ignored_commands") == "1", 3)
        assert all(f[0] != 2073 for f in h.frames[-20:])

        # Unplug: the MCU fail-safe (neutral) within watchdog_ms + one period, and ERROR.
        assert h.spin_until(lambda: outputs[-1].pulses_us == want, 3)
        t0 = time.monotonic_ns()
        emu.unplug()
        assert h.spin_until(lambda: outputs[-1].reason == "neutral", 5)
        trip = next(o for o in outputs if o.t_ns > t0 and o.reason == "neutral")
        assert (trip.t_ns - t0) / 1e6 <= 125
        assert h.spin_until(lambda: h.diags[-1][0] == ERROR, 5), h.diags[-3:]
        assert "link down" in h.diags[-1][1] or "not answering" in h.diags[-1][1]
        assert h.diags[-1][2]["link"] == "down"
        n_frames = len(h.frames)
        h.spin_until(lambda: False, 0.3)
        assert len(h.frames) <= n_frames + 1                # nothing "sent" while unplugged

        # Replug: same node, back to OK and the commanded pulses.
        emu.replug()
        assert h.spin_until(lambda: h.diags[-1][0] == OK and len(h.frames) > n_frames + 5, 5), \
            h.diags[-3:]
        assert h.spin_until(lambda: outputs[-1].pulses_us == want, 5)
        assert h.diags[-1][2]["connects"] == "2" and h.diags[-1][2]["link_losses"] == "1"

        # The controller stops: after stale_after_s the host fail-safe (neutral) and a WARN.
        h.commanding = False
        t0 = time.monotonic()
        assert h.spin_until(lambda: h.frames[-1] == (1500,) * 6, 5)
        assert 0.45 < time.monotonic() - t0 < 2.0
        assert h.spin_until(lambda: h.diags[-1][0] == WARN and "fail-safe neutral" in h.diags[-1][1], 5)
        assert h.diags[-1][2]["stale_command"] == "True"
    finally:
        node.destroy_node()
        h.node.destroy_node()
        emu.close()
