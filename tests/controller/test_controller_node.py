"""The controller node over real Fast DDS: a separate process publishes, this one subscribes."""
from __future__ import annotations

import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from sandswim_core.wave import eq3

pytestmark = pytest.mark.ros
SANDSWIM = str(Path(sys.executable).with_name("sandswim"))
DT = 0.02
BETA0 = 1.0
F1, F2 = 1.0, 0.5


class Collector:
    def __init__(self, ctx):
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from sensor_msgs.msg import JointState

        from sandswim_ros.topics import JOINT_COMMANDS, qos_for

        self.node = Node("collector", context=ctx)
        self.msgs = []
        self.node.create_subscription(JointState, JOINT_COMMANDS, self._cb, qos_for(JOINT_COMMANDS))
        self.executor = SingleThreadedExecutor(context=ctx)
        self.executor.add_node(self.node)

    def _cb(self, msg):
        stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        self.msgs.append((stamp, list(msg.name), np.array(msg.position), time.monotonic()))

    def spin_until(self, cond, timeout):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and not cond():
            self.executor.spin_once(timeout_sec=0.01)
        return cond()

    def set_parameter(self, name, value, timeout=10.0):
        from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
        from rcl_interfaces.srv import SetParameters

        cli = self.node.create_client(SetParameters, "/controller/set_parameters")
        assert cli.wait_for_service(timeout_sec=timeout)
        req = SetParameters.Request()
        req.parameters = [Parameter(name=name, value=ParameterValue(
            type=ParameterType.PARAMETER_DOUBLE, double_value=float(value)))]
        fut = cli.call_async(req)
        self.spin_until(fut.done, timeout)
        return fut.result().results[0]


def _fit_start_index(stamps, positions):
    """Frame index of the first received message: the one making every value match Eq. 3."""
    best = None
    for k in range(0, 200):
        t = (stamps - stamps[0]) / 1e9 + k * DT
        err = np.abs(eq3(t, 6, 1.0, F1, BETA0) - positions).max()
        if best is None or err < best[1]:
            best = (k, err)
    return best


@pytest.fixture
def controller_proc(ros_env):
    proc = subprocess.Popen(
        [SANDSWIM, "controller", "--amplitude", str(BETA0), "--frequency", str(F1),
         "--ramp-cycles", "0", "--wait-for-subscribers", "1"],
        env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    yield proc
    proc.terminate()
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()


def test_joint_commands_50hz_exact_eq3_and_continuous_frequency_change(ros_context, controller_proc):
    col = Collector(ros_context)
    assert col.spin_until(lambda: len(col.msgs) >= 100, 30), (
        f"got {len(col.msgs)} messages; controller said: {controller_proc.stdout.read() if controller_proc.poll() is not None else ''}")

    stamps = np.array([m[0] for m in col.msgs])
    pos = np.array([m[2] for m in col.msgs])
    assert all(m[1] == [f"joint_{i}" for i in range(1, 7)] for m in col.msgs)
    # stamps are exact 20 ms frames, one message per frame, none lost
    assert np.all(np.diff(stamps) == 20_000_000), np.unique(np.diff(stamps))
    # values are Eq. 3 at the frame times (the wave starts at the controller's first frame)
    k0, err = _fit_start_index(stamps, pos)
    assert err < 1e-9, f"max deviation from Eq. 3: {err}"
    # 50 Hz on the receiving side (wall clock)
    recv = np.array([m[3] for m in col.msgs])
    rate = (len(recv) - 1) / (recv[-1] - recv[0])
    assert 47.0 < rate < 53.0, f"rate {rate:.2f} Hz"

    normal_step = 2 * math.pi * F1 * BETA0 * DT   # largest per-frame change of Eq. 3 at F1
    n_before = len(col.msgs)
    result = col.set_parameter("frequency", F2)
    assert result.successful, result.reason
    assert col.spin_until(lambda: len(col.msgs) >= n_before + 100, 30)
    pos = np.array([m[2] for m in col.msgs])
    stamps = np.array([m[0] for m in col.msgs])
    assert np.all(np.diff(stamps) == 20_000_000)
    steps = np.abs(np.diff(pos, axis=0)).max(axis=1)
    assert steps.max() <= normal_step * 1.0001, f"angle jump {steps.max():.4f} > {normal_step:.4f}"
    # after the change the wave runs at F2: its steps shrink to the F2 bound
    assert steps[-40:].max() <= 2 * math.pi * F2 * BETA0 * DT * 1.0001
    assert steps[-40:].max() > 0.8 * 2 * math.pi * F2 * BETA0 * DT * math.sin(math.pi / 3)

    # an unsafe change is refused with the highest frequency that fits
    refused = col.set_parameter("frequency", 5.0)
    assert not refused.successful
    assert "frequency <=" in refused.reason
    col.node.destroy_node()
