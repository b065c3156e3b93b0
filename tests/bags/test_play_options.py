"""`Player` options over real DDS (in-process, isolated domain): --rate, --clock, --loop, topics."""
from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from sandswim_core.config import DEFAULT_CONFIG_YAML
from sandswim_ros import msgconv as mc
from sandswim_ros import topics as T
from sandswim_ros.bag import BagError, BagReader, BagWriter
from sandswim_ros.bag.play import Player

pytestmark = pytest.mark.ros
FRAMES = 25
T0 = 5_000_000_000


@pytest.fixture
def bag(tmp_path):
    path = tmp_path / "small.mcap"
    with BagWriter(path) as w:
        w.write(T.RUN_CONFIG, mc.string_msg(DEFAULT_CONFIG_YAML), T0)
        for k in range(FRAMES):
            t = T0 + k * 20_000_000
            w.write(T.JOINT_COMMANDS, mc.joint_state(T.joint_names(6), np.full(6, k), t), t)
    return path


class Listener:
    def __init__(self, ctx):
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import JointState
        from std_msgs.msg import String

        self.node = Node("play_listener", context=ctx)
        self.cmds, self.clock, self.config = [], [], []
        self.node.create_subscription(
            JointState, T.JOINT_COMMANDS,
            lambda m: self.cmds.append((time.perf_counter(), m.position[0])),
            T.qos_for(T.JOINT_COMMANDS))
        self.node.create_subscription(
            Clock, T.CLOCK, lambda m: self.clock.append(mc.stamp_to_ns(m.clock)), 10)
        self.node.create_subscription(String, T.RUN_CONFIG, lambda m: self.config.append(m.data),
                                      T.qos_for(T.RUN_CONFIG))
        self.executor = SingleThreadedExecutor(context=ctx)
        self.executor.add_node(self.node)
        self.running = True
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self):
        while self.running:
            self.executor.spin_once(timeout_sec=0.01)

    def close(self):
        self.running = False
        self.thread.join(timeout=5)
        self.node.destroy_node()


def _play(ctx, bag, topics=None, **kw):
    from rclpy.node import Node

    node = Node("test_player", context=ctx)
    reader = BagReader(bag)
    player = Player(node, reader, topics, clock=kw.pop("clock", False))
    assert player.wait_for_subscribers(20)
    time.sleep(0.3)
    stats = player.play(**kw)
    player.wait_for_acks()
    time.sleep(0.2)
    player.close()
    node.destroy_node()
    return stats


def test_rate_clock_and_latched_config(ros_context, bag):
    listener = Listener(ros_context)
    try:
        stats = _play(ros_context, bag, rate=2.0, clock=True, clock_hz=200)
    finally:
        listener.close()
    assert stats.messages == FRAMES + 1
    assert listener.config == [DEFAULT_CONFIG_YAML]
    assert [v for _, v in listener.cmds] == list(range(FRAMES))
    gaps = np.diff([t for t, _ in listener.cmds])
    # 20 ms recorded spacing at rate 2 -> 10 ms, within scheduling jitter
    assert abs(np.median(gaps) - 0.010) < 0.003, np.median(gaps)
    clock = np.array(listener.clock)
    assert len(clock) >= 0.5 * (FRAMES * 0.02) * 200  # ~200 Hz of bag time (at rate 2: 2 x wall)
    assert np.all(np.diff(clock) > 0)
    assert clock[0] >= T0 and clock[-1] <= T0 + FRAMES * 20_000_000


def test_loop_and_topic_selection(ros_context, bag):
    listener = Listener(ros_context)
    stop = threading.Event()
    try:
        from rclpy.node import Node

        node = Node("loop_player", context=ros_context)
        player = Player(node, BagReader(bag), [T.JOINT_COMMANDS])
        assert player.wait_for_subscribers(20)
        time.sleep(0.3)
        def stop_after_two_passes():  # each pass takes 0.125 s at rate 4
            deadline = time.monotonic() + 20
            while len(listener.cmds) < 2 * FRAMES + 2 and time.monotonic() < deadline:
                time.sleep(0.01)
            stop.set()

        watcher = threading.Thread(target=stop_after_two_passes, daemon=True)
        watcher.start()
        stats = player.play(rate=4.0, loop=True, stop=stop)
        watcher.join()
        time.sleep(0.2)
        player.close()
        node.destroy_node()
    finally:
        listener.close()
    assert stats.loops >= 3  # the third pass had begun when the watcher stopped it
    assert listener.config == []  # not selected
    values = [v for _, v in listener.cmds]
    assert values[: 2 * FRAMES] == list(range(FRAMES)) * 2


def test_unknown_topic_is_clear(ros_context, bag):
    from rclpy.node import Node

    node = Node("bad_player", context=ros_context)
    try:
        with pytest.raises(BagError, match="no topic /nope"):
            Player(node, BagReader(bag), ["/nope"])
    finally:
        node.destroy_node()


def test_uninstalled_type_is_skipped_unless_asked_for(ros_context, tmp_path):
    """A bag from another lab with a custom message type: the rest still plays."""
    from mcap.writer import Writer
    from rclpy.node import Node

    from sandswim_ros.bag.qos import dump_profiles
    from sandswim_ros.bag.schema import message_definition

    path = tmp_path / "custom.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="another lab")
        custom = w.register_schema("nonexistent_msgs/msg/Thing", "ros2msg", b"string data\n")
        string = w.register_schema("std_msgs/msg/String", "ros2msg",
                                   message_definition("std_msgs/msg/String").encode())
        qos = {"offered_qos_profiles": dump_profiles([T.RELIABLE])}
        c1 = w.register_channel("/custom", "cdr", custom, qos)
        c2 = w.register_channel(T.RUN_CONFIG, "cdr", string, qos)
        w.add_message(c1, 1, b"\x00\x01\x00\x00\x02\x00\x00\x00a\x00", 1)
        w.add_message(c2, 2, b"\x00\x01\x00\x00\x02\x00\x00\x00b\x00", 2)
        w.finish()
    node = Node("skip_player", context=ros_context)
    try:
        reader = BagReader(path)
        assert reader.topics()["/custom"] == ("nonexistent_msgs/msg/Thing", 1)
        player = Player(node, reader)
        assert player.topics == [T.RUN_CONFIG] and player.skipped == ["/custom"]
        with pytest.raises(BagError, match="nonexistent_msgs/msg/Thing is not installed"):
            Player(node, reader, ["/custom"])
    finally:
        node.destroy_node()
