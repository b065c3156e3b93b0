"""Recorded-bag regression tests: golden bags replayed through the component cores.

The golden bags (tests/data/, made by tests/data/make_golden.py, see docs/golden_bags.md) are live
recordings of the real nodes. Replaying the recorded inputs through today's code must reproduce
the recorded outputs:

* controller: Eq. 3 with the ramp, from the run config in the bag, at the recorded frame stamps
  (core) and from a live controller node started with that config
  -> the recorded /joint_commands, to 1e-12 rad (deterministic code; only float rounding allowed);
* servo bridge: calibration of the recorded config applied to the recorded commands -> every
  recorded /servo_frames pulse vector exactly (integer us), in command order (>= 80 % of the
  commands sent: the bridge heartbeat is not synchronised with the controller); /joint_states =
  the angles those pulses stand for, to 1e-12 rad.
* tracker: the recorded camera frames through a fresh FrameTracker (the node's core) with the
  bag's run config and the golden calibration -> the recorded /tracking/head and /tracking/tail:
  the same stamps, positions to 1e-12 m (the frames were paced so the live tracker saw every
  recorded frame); live: `Player` replays the frames into a tracker node, same comparison.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from sandswim_ros.bag import BagReader, load_run

DATA = Path(__file__).resolve().parents[1] / "data"
CONTROLLER_BRIDGE = DATA / "golden_controller_bridge.mcap"
TRACKER = DATA / "golden_tracker.mcap"
TRACKER_CALIBRATION = DATA / "golden_tracker_calibration.yaml"


@pytest.fixture(scope="module")
def run():
    return load_run(CONTROLLER_BRIDGE, require_tracking=False)


def test_golden_bags_are_small_and_complete():
    for path in DATA.glob("*.mcap"):
        assert path.stat().st_size < 200_000, path
        reader = BagReader(path)  # complete: summary and index present
        assert reader.message_count > 0 and reader.profile == "ros2"


def test_controller_replay_matches_recorded_commands(run):
    from controller.safety import joint_limits
    from controller.wave import WaveGenerator

    w = run.config.wave
    gen = WaveGenerator(w.motors, w.periods, w.frequency, w.amplitude, w.ramp_cycles,
                        limits=joint_limits(run.config.servo))
    gen.start(0.0)
    # frames are exactly 20 ms apart in the recording, starting at the wave's t = 0
    np.testing.assert_array_equal(np.diff(np.round(run.commands_t * 1e9)), 20_000_000)
    replayed = np.array([gen.angles(t) for t in run.commands_t])
    assert run.commands.shape == (150, 6)
    np.testing.assert_allclose(replayed, run.commands, rtol=0, atol=1e-12)
    assert np.abs(run.commands[:10]).max() < 0.5 * w.amplitude  # the ramp is in the recording


def test_bridge_replay_matches_recorded_frames(run):
    from servo_bridge.calibration import ServoCalibration

    cal = ServoCalibration.from_config(run.config)
    expected = np.array([cal.pulses(c).pulses_us for c in run.commands])
    frames = run.servo_frames.astype(np.int64)
    _check_frames_follow_commands(frames, expected)
    # /joint_states report the angles the pulses stand for
    np.testing.assert_allclose(run.joint_states, [cal.angles(f) for f in frames], rtol=0,
                               atol=1e-12)


def _check_frames_follow_commands(frames: np.ndarray, expected: np.ndarray,
                                  coverage: float = 0.8) -> None:
    """Each sent frame is the pulses of a command, in command order (a frame repeats the
    latest command until the next one arrives). The bridge's 20 ms heartbeat is not
    synchronised with the controller, so a command superseded within one period is never sent:
    tolerance, at least ``coverage`` of the commands went out, and the last one did."""
    assert len(frames) >= coverage * len(expected)
    index = []
    k = 0
    for frame in frames:
        while k < len(expected) and not np.array_equal(frame, expected[k]):
            k += 1
        assert k < len(expected), f"frame {frame} is not the pulses of any later command"
        index.append(k)
    assert len(set(index)) >= coverage * len(expected), len(set(index))
    assert index[-1] == len(expected) - 1


@pytest.mark.ros
def test_live_bridge_replay_matches_recorded_frames(run, ros_env, ros_context, tmp_path):
    """`play` the recorded commands into a live bridge node (its own process, as on a rig; the
    MCU emulator on a pty in this one): the frames it sends are the recorded config's pulses of
    the recorded commands, in order.

    The bridge runs in a separate process on purpose: in one process with the player, the
    collector and the emulator, its heartbeat thread competes for one GIL with four others, and
    on a loaded 2-core machine it was starved for 100+ ms at a time (the MCU watchdog tripped).
    """
    import subprocess
    import sys
    import threading
    import time

    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from std_msgs.msg import UInt16MultiArray

    from sandswim_ros import topics as T
    from sandswim_ros.bag.play import Player
    from servo_bridge.calibration import ServoCalibration
    from servo_bridge.emulator import McuEmulator

    cal = ServoCalibration.from_config(run.config)
    expected = np.array([cal.pulses(c).pulses_us for c in run.commands])
    config_file = tmp_path / "run.yaml"
    config_file.write_text(run.config.to_yaml())
    emu = McuEmulator(None, run.config)
    emu.start()
    bridge = subprocess.Popen(
        [str(Path(sys.executable).with_name("sandswim")), "bridge", "--config", str(config_file),
         "--port", emu.path], env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
        text=True)
    got: list[np.ndarray] = []
    collector = Node("frames_collector", context=ros_context)
    # A deep queue: the property is what the bridge sends, not whether this collector keeps up.
    deep = T.qos_profile(T.QosSpec(depth=1000))
    collector.create_subscription(UInt16MultiArray, T.SERVO_FRAMES,
                                  lambda m: got.append(np.array(m.data, dtype=np.int64)), deep)
    player_node = Node("golden_player", context=ros_context)
    reader = BagReader(CONTROLLER_BRIDGE)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(collector)
    spinning = threading.Event()
    spinning.set()

    def spin():
        while spinning.is_set():
            executor.spin_once(timeout_sec=0.02)

    thread = threading.Thread(target=spin, daemon=True)
    thread.start()
    try:
        player = Player(player_node, reader, [T.JOINT_COMMANDS])
        assert player.wait_for_subscribers(30), _process_output(bridge)
        deadline = time.monotonic() + 30
        while collector.count_publishers(T.SERVO_FRAMES) < 1 and time.monotonic() < deadline:
            time.sleep(0.02)
        time.sleep(0.5)  # let the bridge's publisher match the collector's subscription
        n_before = len(got)
        stats = player.play()
        player.wait_for_acks()
        time.sleep(0.3)
        frames = np.array(got[n_before:])
    finally:
        spinning.clear()
        thread.join(timeout=5)
        bridge.terminate()
        try:
            bridge.wait(timeout=10)
        except subprocess.TimeoutExpired:
            bridge.kill()
        for node in (collector, player_node):
            node.destroy_node()
        emu.close()
        reader.close()
    assert stats.messages == len(run.commands)
    assert emu.core.status().crc_errors == 0
    _check_frames_follow_commands(frames, expected)


def _process_output(proc) -> str:
    """What a child process printed, once it has ended (for assertion messages)."""
    if proc.poll() is None:
        return "(bridge still running)"
    return proc.stdout.read()[-3000:]


def _recorded_points(path: Path) -> dict[str, dict[int, tuple]]:
    from sandswim_ros import msgconv as mc
    from sandswim_ros import topics as T

    out: dict[str, dict[int, tuple]] = {"head": {}, "tail": {}}
    for topic, msg, _ in BagReader(path).messages([T.TRACKING_HEAD, T.TRACKING_TAIL]):
        name = "head" if topic == T.TRACKING_HEAD else "tail"
        out[name][mc.stamp_to_ns(msg.header.stamp)] = (msg.point.x, msg.point.y, msg.point.z)
    return out


def _assert_points_equal(got: dict, recorded: dict) -> None:
    for name in ("head", "tail"):
        assert len(recorded[name]) >= 45  # the golden run detects nearly every frame
        assert sorted(got[name]) == sorted(recorded[name]), name
        for stamp, xyz in recorded[name].items():
            np.testing.assert_allclose(got[name][stamp], xyz, rtol=0, atol=1e-12)


def test_tracker_replay_matches_recorded_tracks():
    import cv2

    from sandswim_core.config import parse_yaml
    from sandswim_ros import msgconv as mc
    from sandswim_ros import topics as T
    from tracking import link
    from tracking.calibration import load_calibration

    reader = BagReader(TRACKER)
    (_, cfg_msg, _), = reader.messages(T.RUN_CONFIG)
    cfg = parse_yaml(cfg_msg.data)
    calib = load_calibration(TRACKER_CALIBRATION)
    tracker = link.FrameTracker(calib, cfg, link.TrackerParams())
    got: dict[str, dict[int, tuple]] = {"head": {}, "tail": {}}
    t0 = None
    frames = sorted(((mc.stamp_to_ns(m.header.stamp), m) for _, m, _ in
                     reader.messages(T.CAMERA_IMAGE)), key=lambda p: p[0])
    assert len(frames) == 50
    for stamp, msg in frames:  # what the node does with each frame, in stamp order
        img = mc.image_array(msg)
        if img.ndim == 2:
            img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
        t0 = stamp if t0 is None else t0
        obs = tracker.update(img, (stamp - t0) * 1e-9)
        for name, o in obs.items():
            if o.status in (link.DETECTED, link.PREDICTED):
                x, y = calib.image_to_world([[o.x, o.y]])[0]
                got[name][stamp] = (x, y, calib.marker_height)
    _assert_points_equal(got, _recorded_points(TRACKER))


@pytest.mark.ros
def test_live_tracker_replay_matches_recorded_tracks(ros_context):
    """Replay the recorded config and frames through the Player's publishers (recorded QoS)
    into a live tracker node, one frame at a time (camera QoS is best effort: pacing makes
    sure the node sees every recorded frame, as it did when recording)."""
    import time

    from geometry_msgs.msg import PointStamped
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    from sandswim_ros import msgconv as mc
    from sandswim_ros import topics as T
    from sandswim_ros.bag.play import Player
    from sandswim_ros.testing import spin_until
    from tracking.calibration import load_calibration
    from tracking.node import TrackerNode

    reader = BagReader(TRACKER)
    tracker = TrackerNode(load_calibration(TRACKER_CALIBRATION), None, context=ros_context)
    sink = Node("tracks_sink", context=ros_context)
    got: dict[str, dict[int, tuple]] = {"head": {}, "tail": {}}
    for name, topic in (("head", T.TRACKING_HEAD), ("tail", T.TRACKING_TAIL)):
        sink.create_subscription(
            PointStamped, topic,
            lambda m, name=name: got[name].__setitem__(
                mc.stamp_to_ns(m.header.stamp), (m.point.x, m.point.y, m.point.z)),
            T.qos_for(topic))
    player_node = Node("golden_player", context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    for node in (tracker, sink):
        executor.add_node(node)
    try:
        player = Player(player_node, reader, [T.RUN_CONFIG, T.CAMERA_IMAGE])
        assert spin_until(executor, lambda: all(p.get_subscription_count() > 0
                                                for p in player.publishers.values())
                          and sink.count_publishers(T.TRACKING_TAIL) > 0, 20.0)
        # the latched config first, so the tracker links with the recorded wave frequency
        cfg_time = reader.start_ns
        for raw in reader.raw_messages(T.RUN_CONFIG):
            player.publishers[T.RUN_CONFIG].publish(raw.data)
            cfg_time = raw.log_time_ns
        assert spin_until(executor, lambda: tracker.cfg.wave.frequency == 2.0, 10.0)
        # frames one by one, each once the tracker took the previous (best-effort camera QoS)
        pub = player.publishers[T.CAMERA_IMAGE]
        for k, raw in enumerate(reader.raw_messages(T.CAMERA_IMAGE, start_ns=cfg_time)):
            pub.publish(raw.data)
            assert spin_until(executor, lambda: tracker.frames > k, 5.0), f"frame {k} lost"
        recorded = _recorded_points(TRACKER)
        spin_until(executor, lambda: all(len(got[n]) >= len(recorded[n]) for n in got), 5.0)
        time.sleep(0.1)
        executor.spin_once(timeout_sec=0.05)
    finally:
        for node in (tracker, sink, player_node):
            node.destroy_node()
        reader.close()
    _assert_points_equal(got, recorded)


@pytest.mark.ros
def test_live_controller_matches_recorded_commands(run, ros_context):
    """A controller node started with the bag's run config publishes the recorded commands
    again, frame for frame (positions exact to 1e-12 rad, stamps 20 ms apart)."""
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    from controller.node import ControllerNode
    from sandswim_ros import msgconv as mc
    from sandswim_ros import topics as T
    from sandswim_ros.testing import spin_until

    got = []
    sink = Node("commands_sink", context=ros_context)
    sink.create_subscription(JointState, T.JOINT_COMMANDS,
                             lambda m: got.append((mc.stamp_to_ns(m.header.stamp),
                                                   list(m.name), np.array(m.position))),
                             T.qos_for(T.JOINT_COMMANDS))
    controller = ControllerNode(run.config, max_frames=len(run.commands), wait_for_subscribers=1,
                                context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    for node in (sink, controller):
        executor.add_node(node)
    try:
        assert spin_until(executor, lambda: len(got) >= len(run.commands), 20.0)
    finally:
        for node in (controller, sink):
            node.destroy_node()
    stamps = np.array([g[0] for g in got], dtype=np.int64)
    np.testing.assert_array_equal(np.diff(stamps), 20_000_000)
    assert all(g[1] == run.joint_names for g in got)
    np.testing.assert_allclose(np.array([g[2] for g in got]), run.commands, rtol=0, atol=1e-12)
