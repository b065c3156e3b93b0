"""Controller services (pause/resume/stop/start) and sim time, with real rclpy nodes in-process."""
from __future__ import annotations

import numpy as np
import pytest

from controller.node import ControllerNode
from sandswim_core.wave import eq3
from sandswim_core.config import default_config
from sandswim_ros.testing import spin_until

pytestmark = pytest.mark.ros


@pytest.fixture
def graph(ros_context):
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    from sandswim_ros.topics import JOINT_COMMANDS, qos_for

    probe = Node("probe", context=ros_context)
    got = []
    probe.create_subscription(JointState, JOINT_COMMANDS,
                              lambda m: got.append((m.header.stamp.sec * 10**9 + m.header.stamp.nanosec,
                                                    np.array(m.position))),
                              qos_for(JOINT_COMMANDS))
    exe = SingleThreadedExecutor(context=ros_context)
    exe.add_node(probe)
    nodes = [probe]

    def add(node):
        nodes.append(node)
        exe.add_node(node)
        return node

    yield probe, exe, got, add
    for n in nodes:
        n.destroy_node()


def call(probe, exe, service):
    from std_srvs.srv import Trigger

    cli = probe.create_client(Trigger, service)
    assert cli.wait_for_service(timeout_sec=10)
    fut = cli.call_async(Trigger.Request())
    assert spin_until(exe, fut.done, 10)
    return fut.result()


def test_pause_resume_stop_start(graph, ros_context):
    probe, exe, got, add = graph
    cfg = default_config().with_changes(wave={"ramp_cycles": 0.25})
    add(ControllerNode(cfg, wait_for_subscribers=1, context=ros_context))
    assert spin_until(exe, lambda: len(got) >= 30, 20)
    assert call(probe, exe, "/controller/pause").success
    n = len(got)
    assert spin_until(exe, lambda: len(got) >= n + 15, 20)
    held = np.array([p for _, p in got[n + 2:]])
    assert np.ptp(held, axis=0).max() == 0.0, "pose not held while paused"
    assert not call(probe, exe, "/controller/pause").success  # already paused: refused, says why
    assert call(probe, exe, "/controller/resume").success
    n = len(got)
    assert spin_until(exe, lambda: len(got) >= n + 10, 20)
    moving = np.array([p for _, p in got[n + 2:]])
    assert np.ptp(moving, axis=0).max() > 0.0
    assert call(probe, exe, "/controller/stop").success
    n = len(got)
    assert spin_until(exe, lambda: len(got) >= n + 30, 20)  # ramp-out 0.25 s = 12.5 frames
    assert np.allclose(got[-1][1], 0.0), "body not straight after stop"
    assert call(probe, exe, "/controller/start").success
    n = len(got)
    assert spin_until(exe, lambda: len(got) >= n + 30, 20)
    assert np.abs(got[-1][1]).max() > 0.1


def test_sim_time_every_frame_stamped_on_the_clock(graph, ros_context):
    from rclpy.parameter import Parameter
    from rosgraph_msgs.msg import Clock

    from sandswim_ros.msgconv import ns_to_stamp
    from sandswim_ros.topics import CLOCK, qos_for

    probe, exe, got, add = graph
    cfg = default_config().with_changes(wave={"ramp_cycles": 0.0, "amplitude": 1.0})
    ctl = add(ControllerNode(cfg, context=ros_context,
                             parameter_overrides=[Parameter("use_sim_time", value=True)]))
    clock_pub = probe.create_publisher(Clock, CLOCK, qos_for(CLOCK))
    t_ns = 5_000_000_000  # sim time starts at 5 s
    assert spin_until(exe, lambda: clock_pub.get_subscription_count() >= 1, 10)
    # advance simulated time 4 ms per publication: many ticks per wall second, none skipped
    for _ in range(400):
        t_ns += 4_000_000
        clock_pub.publish(Clock(clock=ns_to_stamp(t_ns)))
        exe.spin_once(timeout_sec=0.002)
    assert spin_until(exe, lambda: len(got) >= ctl.frames_published > 50, 10)
    stamps = np.array([s for s, _ in got])
    assert stamps[0] > 5_000_000_000 and stamps[-1] <= t_ns
    assert np.all(np.diff(stamps) == 20_000_000)
    pos = np.array([p for _, p in got])
    t = (stamps - ctl._t0_ns) / 1e9
    assert np.allclose(pos, eq3(t, 6, 1.0, cfg.wave.frequency, 1.0), atol=1e-12)
