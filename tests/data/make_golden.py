#!/usr/bin/env python
"""Regenerate the golden bags in tests/data/ (see docs/golden_bags.md before committing new ones).

    .venv/bin/python tests/data/make_golden.py            # all golden bags
    .venv/bin/python tests/data/make_golden.py controller_bridge

Each golden bag is a *live recording*: the real nodes run over Fast DDS in a private localhost
domain and the project recorder (sandswim_ros.bag.record.Recorder, the core of `sandswim record`)
writes what went over the wire. The recorded-bag tests (tests/bags/test_golden_replay.py) then
replay the recorded inputs through the component cores and compare with the recorded outputs.

golden_controller_bridge.mcap (about 3 s, default run config, < 200 kB):
    controller node (150 frames of Eq. 3 with the 0.5-cycle ramp) -> servo bridge node -> the MCU
    emulator on a pty; recorded: /sandswim/run_config, /joint_commands, /servo_frames,
    /joint_states, /diagnostics.

golden_tracker.mcap (0.5 s, < 200 kB) + golden_tracker_calibration.yaml:
    50 overhead frames (320x180 bgr8, 100 fps, noise-free so the chunk compresses) rendered by
    sim_node.render for a 2 Hz wave -> /camera/image_raw -> tracker node; recorded:
    /sandswim/run_config, /camera/image_raw, /tracking/head, /tracking/tail. Frames are paced
    (each is published once the tracker and the recorder took the previous one), so the tracker
    saw exactly the recorded frames.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
MAX_BYTES = 200_000


def make_controller_bridge(out: Path, frames: int = 150) -> None:
    from rclpy.executors import MultiThreadedExecutor
    from rclpy.node import Node

    from controller.node import ControllerNode
    from sandswim_core.config import default_config
    from sandswim_ros import topics as T
    from sandswim_ros.bag import BagWriter
    from sandswim_ros.bag.record import Recorder
    from sandswim_ros.msgconv import string_msg
    from sandswim_ros.testing import close_context, new_context
    from servo_bridge.emulator import McuEmulator
    from servo_bridge.node import ServoBridgeNode

    cfg = default_config()
    ctx = new_context()
    emu = McuEmulator(None, cfg)
    emu.start()
    nodes = []
    try:
        starter = Node("golden_run_starter", context=ctx)
        cfg_pub = starter.create_publisher(T.msg_class("std_msgs/msg/String"), T.RUN_CONFIG,
                                           T.qos_for(T.RUN_CONFIG))
        cfg_pub.publish(string_msg(cfg.to_yaml()))
        rec_node = Node("golden_recorder", context=ctx)
        recorder = Recorder(rec_node, BagWriter(out, chunk_seconds=1.0),
                            topics=[T.RUN_CONFIG, T.JOINT_COMMANDS, T.SERVO_FRAMES, T.JOINT_STATES,
                                    T.DIAGNOSTICS])
        bridge = ServoBridgeNode(cfg, port=emu.path, context=ctx)
        executor = MultiThreadedExecutor(num_threads=3, context=ctx)
        nodes = [starter, rec_node, bridge]
        for n in nodes:
            executor.add_node(n)
        deadline = time.monotonic() + 20
        while len(recorder.subscribed) < 4 and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        # the controller starts once the bridge and the recorder both listen
        controller = ControllerNode(cfg, max_frames=frames, wait_for_subscribers=2, context=ctx)
        nodes.append(controller)
        executor.add_node(controller)
        deadline = time.monotonic() + 30
        while not controller.done.is_set() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        if not controller.done.is_set():
            raise RuntimeError("controller did not finish its frames")
        end = time.monotonic() + 0.3  # the bridge's last frames and the recorder's queue
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.02)
        # stop the bridge first so the recording ends on the last command's frames
        bridge.heartbeat.stop()
        end = time.monotonic() + 0.2
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.02)
        recorder.close()
    finally:
        for n in nodes:
            try:
                n.destroy_node()
            except Exception:  # noqa: BLE001 - best effort teardown
                pass
        emu.close()
        close_context(ctx)


TRACKER_CALIBRATION = "golden_tracker_calibration.yaml"


def tracker_config():
    from sandswim_core.config import default_config

    return default_config().with_changes(wave={"frequency": 2.0, "ramp_cycles": 0.0})


def make_tracker(out: Path, frames: int = 50) -> None:
    import numpy as np
    import yaml
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    from sandswim_ros import msgconv as mc
    from sandswim_ros import topics as T
    from sandswim_ros.bag import BagWriter
    from sandswim_ros.bag.record import Recorder
    from sandswim_ros.testing import close_context, new_context, spin_until
    from sim_node.render import Camera, Renderer, RenderOptions
    from sim_node.artificial import wave_poses
    from tracking.calibration import from_mapping
    from tracking.node import TrackerNode

    cfg = tracker_config()
    ren = Renderer(cfg, Camera.default_for(cfg).with_resolution(320, 180),
                   RenderOptions(seed=21, noise_sigma=0.0))
    calib_map = ren.calibration_dict()
    (out.parent / TRACKER_CALIBRATION).write_text(
        "# golden_tracker.mcap's camera (made by tests/data/make_golden.py)\n"
        + yaml.safe_dump(calib_map, sort_keys=False))
    calib = from_mapping(calib_map)
    times = np.arange(frames) * 0.01
    poses = wave_poses(cfg, times, 0.06)
    base = 1_700_000_000 * 10**9
    ctx = new_context()
    nodes = []
    try:
        camera = Node("golden_camera", context=ctx)
        img_pub = camera.create_publisher(T.msg_class("sensor_msgs/msg/Image"), T.CAMERA_IMAGE,
                                          T.qos_for(T.CAMERA_IMAGE))
        cfg_pub = camera.create_publisher(T.msg_class("std_msgs/msg/String"), T.RUN_CONFIG,
                                          T.qos_for(T.RUN_CONFIG))
        tracker = TrackerNode(calib, None, context=ctx)
        rec_node = Node("golden_recorder", context=ctx)
        # one big chunk: the static bed compresses across frames
        recorder = Recorder(rec_node, BagWriter(out, chunk_size=64 << 20, chunk_seconds=100.0),
                            topics=[T.RUN_CONFIG, T.CAMERA_IMAGE, T.TRACKING_HEAD,
                                    T.TRACKING_TAIL])
        nodes = [camera, tracker, rec_node]
        executor = SingleThreadedExecutor(context=ctx)
        for n in nodes:
            executor.add_node(n)
        cfg_pub.publish(mc.string_msg(cfg.to_yaml()))
        if not spin_until(executor, lambda: len(recorder.subscribed) == 4
                          and img_pub.get_subscription_count() >= 2
                          and tracker.cfg.wave.frequency == cfg.wave.frequency, 20.0):
            raise RuntimeError("tracker/recorder did not come up")
        stats = recorder.stats.topics
        for k in range(frames):
            img_pub.publish(mc.image_msg(ren.render(poses[k], times[k]), base + k * 10_000_000))
            if not spin_until(executor, lambda: tracker.frames > k
                              and stats[T.CAMERA_IMAGE].count > k, 5.0):
                raise RuntimeError(f"frame {k} was lost: record again")
        published = tracker.counts
        want = {n: published[n]["detected"] + published[n]["predicted"] for n in ("head", "tail")}
        spin_until(executor, lambda: stats[T.TRACKING_HEAD].count >= want["head"]
                   and stats[T.TRACKING_TAIL].count >= want["tail"], 5.0)
        recorder.close()
    finally:
        for n in nodes:
            n.destroy_node()
        close_context(ctx)


GOLDEN = {"controller_bridge": ("golden_controller_bridge.mcap", make_controller_bridge),
          "tracker": ("golden_tracker.mcap", make_tracker)}


def main(argv=None) -> int:
    from sandswim_ros.testing import apply_isolated_env

    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("names", nargs="*", choices=[*GOLDEN, []], default=[],
                        help="golden bags to regenerate (default: all)")
    parser.add_argument("--out-dir", type=Path, default=HERE, help="where to write (default: here)")
    args = parser.parse_args(argv)
    apply_isolated_env()
    from sandswim_ros.bag import BagReader

    for name in args.names or list(GOLDEN):
        filename, make = GOLDEN[name]
        out = args.out_dir / filename
        make(out)
        size = out.stat().st_size
        reader = BagReader(out)
        print(f"{out}: {size / 1e3:.1f} kB, {reader.duration_s:.2f} s")
        for topic, (type_name, count) in reader.topics().items():
            print(f"  {topic} [{type_name}]: {count}")
        if size > MAX_BYTES:
            print(f"error: {out} is over {MAX_BYTES / 1e3:.0f} kB: shorten it", file=sys.stderr)
            return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
