"""Standard ROS arguments on every node: ``--ros-args`` remaps (``__ns``), ``-p``, and parameters
refused with their reason; ``sandswim run --namespace``: two graphs side by side, no cross-talk.

Real processes over Fast DDS (localhost, this test run's own domain)."""
from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.ros
SANDSWIM = str(Path(sys.executable).with_name("sandswim"))


class Probe:
    """A test node: subscriptions by full name, parameter services of other nodes."""

    def __init__(self, ctx):
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node

        self.node = Node("probe", context=ctx)
        self.executor = SingleThreadedExecutor(context=ctx)
        self.executor.add_node(self.node)
        self.msgs: dict[str, list] = {}

    def listen(self, topic: str, type_name: str):
        from sandswim_ros.topics import msg_class, qos_for

        self.msgs[topic] = []
        self.node.create_subscription(msg_class(type_name), topic,
                                      lambda m, t=topic: self.msgs[t].append(m),
                                      qos_for("/" + topic.rsplit("/", 1)[-1]))

    def spin_until(self, cond, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and not cond():
            self.executor.spin_once(timeout_sec=0.02)
        return cond()

    def _call(self, srv_type, name: str, request, timeout: float = 20.0):
        cli = self.node.create_client(srv_type, name)
        assert self.spin_until(cli.service_is_ready, timeout), f"no service {name}"
        fut = cli.call_async(request)
        assert self.spin_until(fut.done, timeout)
        return fut.result()

    def get(self, node: str, *names: str):
        from rcl_interfaces.srv import GetParameters
        from rclpy.parameter import parameter_value_to_python

        res = self._call(GetParameters, f"{node}/get_parameters", GetParameters.Request(names=list(names)))
        return [parameter_value_to_python(v) for v in res.values]

    def set(self, node: str, name: str, value):
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter

        req = SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()])
        return self._call(SetParameters, f"{node}/set_parameters", req).results[0]


@pytest.fixture
def probe(ros_context):
    p = Probe(ros_context)
    yield p
    p.node.destroy_node()


def _start(env, *args):
    return subprocess.Popen([SANDSWIM, *args], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)


def _stop(*procs):
    for proc in procs:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
    for proc in procs:
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def test_ros_args_namespace_and_p_set_the_controller(probe, ros_env):
    """``-r __ns:=/t1 -p frequency:=0.5``: the wave at 0.5 Hz on /t1/joint_commands, not on
    /joint_commands; ``ros2 param get`` sees 0.5; an unsafe amplitude is refused with the reason."""
    probe.listen("/t1/joint_commands", "sensor_msgs/msg/JointState")
    probe.listen("/joint_commands", "sensor_msgs/msg/JointState")
    proc = _start(ros_env, "controller", "--ramp-cycles", "0", "--wait-for-subscribers", "1",
                  "--ros-args", "-r", "__ns:=/t1", "-p", "frequency:=0.5", "-p", "amplitude:=0.8")
    try:
        assert probe.spin_until(lambda: len(probe.msgs["/t1/joint_commands"]) >= 60, 40), \
            proc.stdout.read() if proc.poll() is not None else "no /t1/joint_commands"
        assert probe.get("/t1/controller", "frequency", "amplitude") == [0.5, 0.8]
        msgs = probe.msgs["/t1/joint_commands"]
        t = np.array([m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for m in msgs])
        q1 = np.array([m.position[0] for m in msgs])
        # joint 1 of Eq. 3 is a sine of 0.5 Hz and amplitude 0.8 rad (its phase: a fit)
        basis = np.column_stack([np.sin(2 * np.pi * 0.5 * t), np.cos(2 * np.pi * 0.5 * t)])
        coef, *_ = np.linalg.lstsq(basis, q1, rcond=None)
        assert np.hypot(*coef) == pytest.approx(0.8, abs=1e-3)
        assert np.abs(basis @ coef - q1).max() < 1e-3
        refused = probe.set("/t1/controller", "frequency", 3.0)   # 15 rad/s peak joint speed
        assert not refused.successful and "speed" in refused.reason
        assert probe.msgs["/joint_commands"] == []           # nothing outside the namespace
    finally:
        _stop(proc)


def test_bridge_parameters_read_only_and_validated(probe, ros_env, tmp_path):
    """``--params-file`` sets start-up parameters; they are read-only (refused, saying so); a
    bad fail-safe name is refused naming the allowed values; a changeable one is applied."""
    params = tmp_path / "bridge.yaml"
    params.write_text("/t2/servo_bridge:\n  ros__parameters:\n    watchdog_ms: 250\n")
    proc = _start(ros_env, "bridge", "--port", str(tmp_path / "no-such-port"),
                  "--ros-args", "-r", "__ns:=/t2", "--params-file", str(params))
    try:
        node = "/t2/servo_bridge"
        assert probe.get(node, "watchdog_ms") == [250]
        r = probe.set(node, "watchdog_ms", 50)
        assert not r.successful and "read-only" in r.reason
        r = probe.set(node, "failsafe", "explode")
        assert not r.successful and "hold" in r.reason and "limp" in r.reason
        r = probe.set(node, "stale_after_s", 0.5)
        assert r.successful
        r = probe.set(node, "stale_after_s", 1000.0)           # out of the declared range
        assert not r.successful
        assert probe.get(node, "stale_after_s", "watchdog_ms", "failsafe") == [0.5, 250, "hold"]
    finally:
        _stop(proc)


@pytest.mark.slow
def test_two_namespaced_graphs_side_by_side(probe, ros_env, tmp_path):
    """``sandswim run --namespace`` twice, different wave frequencies: each robot's topics carry
    its own run only, nothing reaches the root names, and each recording holds its own graph."""
    for ns, f in (("robot1", 0.75), ("robot2", 1.5)):
        (tmp_path / f"{ns}.yaml").write_text(f"wave: {{frequency: {f}, amplitude: 0.6, ramp_cycles: 0}}\n")
        for topic in ("joint_commands", "joint_states"):
            probe.listen(f"/{ns}/{topic}", "sensor_msgs/msg/JointState")
    probe.listen("/joint_commands", "sensor_msgs/msg/JointState")
    procs = [_start(ros_env, "run", "--robot", "sim", "--direct", "--no-camera", "--namespace", ns,
                    "--config", str(tmp_path / f"{ns}.yaml"), "--record", str(tmp_path / f"{ns}.mcap"),
                    "--log-dir", str(tmp_path / f"{ns}-logs"))
             for ns in ("robot1", "robot2")]
    try:
        enough = lambda: all(len(probe.msgs[f"/{ns}/{topic}"]) >= 150   # noqa: E731
                             for ns in ("robot1", "robot2")
                             for topic in ("joint_commands", "joint_states"))
        assert probe.spin_until(enough, 180), [(p.poll(), p.stdout.read() if p.poll() is not None else "")
                                              for p in procs]
    finally:
        _stop(*procs)
    assert [p.returncode for p in procs] == [0, 0], [p.stdout.read() for p in procs]
    assert probe.msgs["/joint_commands"] == []
    from sandswim_ros.bag import BagReader

    for ns, f in (("robot1", 0.75), ("robot2", 1.5)):
        msgs = probe.msgs[f"/{ns}/joint_commands"]
        t = np.array([m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for m in msgs])
        q1 = np.array([m.position[0] for m in msgs])
        # the dominant frequency of joint 1 is this graph's own
        freqs = np.linspace(0.25, 3.0, 221)
        power = [abs(np.sum(q1 * np.exp(-2j * np.pi * fr * t))) for fr in freqs]
        assert freqs[int(np.argmax(power))] == pytest.approx(f, abs=0.05)
        assert len(probe.msgs[f"/{ns}/joint_states"]) > 0
        topics = BagReader(tmp_path / f"{ns}.mcap").topics()
        assert topics["/joint_commands"][1] > 0 and topics["/sandswim/run_config"][1] == 1
        assert not any(name.startswith("/robot") for name in topics), topics
        cfg = [m.data for _, m, _ in BagReader(tmp_path / f"{ns}.mcap").messages("/sandswim/run_config")]
        assert f"frequency: {f}" in cfg[0]


@pytest.mark.parametrize("argv, own, ros", [
    (["controller", "--frames", "5"], ["controller", "--frames", "5"], []),
    (["controller", "--ros-args", "-r", "__ns:=/a", "-p", "f:=1"], ["controller"],
     ["--ros-args", "-r", "__ns:=/a", "-p", "f:=1", "--"]),
    (["bridge", "--ros-args", "--params-file", "p.yaml", "--", "--port", "/dev/x"],
     ["bridge", "--port", "/dev/x"], ["--ros-args", "--params-file", "p.yaml", "--"]),
])
def test_split_ros_args(argv, own, ros):
    from sandswim_ros.node_util import split_ros_args

    assert split_ros_args(argv) == (own, ros)
