"""Live recording and replay over real Fast DDS (isolated localhost domain).

* record -> play -> record: the second recording holds the same messages (identical CDR bytes,
  same order, same header stamps) with the same log-time spacing within scheduling jitter.
  Timing error of message i: e_i = (t_B,i - t_A,i) - median_j(t_B,j - t_A,j) (the constant
  offset between the two recordings removed). Tolerance, on a shared 2-core machine under load:
  median |e| <= 5 ms, 90th percentile <= 25 ms, every message <= 100 ms. Measured: median
  < 0.5 ms and max about 6 ms at load average 4-5; at load average 10 (other test suites on the
  same 2 cores) single messages up to about 36 ms late, p95 up to 25 ms. A player that drifted
  (wrong rate, accumulated sleep error) fails the median bound within the 1.2 s run.
* SIGKILL of the recorder: the file is truncated (clear error), ``bag repair`` recovers every
  message except at most those of the chunk in progress (--chunk-seconds of data).
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from sandswim_core.config import DEFAULT_CONFIG_YAML
from sandswim_ros import msgconv as mc
from sandswim_ros import topics as T
from sandswim_ros.bag import BagReader, BagTruncatedError

pytestmark = pytest.mark.ros
SANDSWIM = str(Path(sys.executable).with_name("sandswim"))
JITTER_MEDIAN_S = 0.005   # see the module docstring
JITTER_P90_S = 0.025
JITTER_MAX_S = 0.100
RATE_HZ = 50
TOPICS = [T.RUN_CONFIG, T.JOINT_COMMANDS, T.TRACKING_HEAD, T.CAMERA_IMAGE]


class Publishers:
    """The contract publishers (their own QoS) on a node of the test's private context."""

    def __init__(self, ctx):
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node

        self.node = Node("bag_test_publisher", context=ctx)
        self.executor = SingleThreadedExecutor(context=ctx)
        self.executor.add_node(self.node)
        self.pubs = {t: self.node.create_publisher(T.msg_class(T.TOPICS[t].type), t, T.qos_for(t))
                     for t in TOPICS}
        # published at once, before any recorder subscribed: only transient-local QoS on both
        # sides gets it into the bag
        self.pubs[T.RUN_CONFIG].publish(mc.string_msg(DEFAULT_CONFIG_YAML))

    def wait_matched(self, timeout: float = 30.0) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if all(p.get_subscription_count() > 0 for p in self.pubs.values()):
                return
            self.executor.spin_once(timeout_sec=0.05)
        raise AssertionError("recorder never subscribed to all topics")

    def publish_run(self, frames: int, stop: threading.Event | None = None) -> int:
        """Commands + head at RATE_HZ and a small image every 5th frame."""
        rng = np.random.default_rng(3)
        t0 = time.perf_counter()
        k = 0
        while k < frames and not (stop and stop.is_set()):
            stamp = 1_000_000_000 + k * 20_000_000
            self.pubs[T.JOINT_COMMANDS].publish(
                mc.joint_state(T.joint_names(6), np.sin(np.arange(6) + 0.1 * k), stamp))
            self.pubs[T.TRACKING_HEAD].publish(mc.point_stamped(0.3 + 1e-3 * k, 0.18, 0.08, stamp))
            if k % 5 == 0:
                img = rng.integers(0, 255, (24, 32, 3), dtype=np.uint8)
                self.pubs[T.CAMERA_IMAGE].publish(mc.image_msg(img, stamp))
            k += 1
            delay = t0 + k / RATE_HZ - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
        from rclpy.duration import Duration

        for topic in (T.JOINT_COMMANDS, T.TRACKING_HEAD, T.RUN_CONFIG):
            self.pubs[topic].wait_for_all_acked(Duration(seconds=5))
        return k

    def close(self) -> None:
        self.node.destroy_node()


def _start(args, env, **kw) -> subprocess.Popen:
    return subprocess.Popen([SANDSWIM, *args], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, **kw)


def _stop(proc: subprocess.Popen, sig=signal.SIGINT, timeout: float = 30.0) -> str:
    if proc.poll() is None:
        proc.send_signal(sig)
    out, _ = proc.communicate(timeout=timeout)
    return out


def _by_topic(path: Path) -> dict[str, list]:
    out: dict[str, list] = {}
    for raw in BagReader(path).raw_messages():
        out.setdefault(raw.topic, []).append(raw)
    return out


def test_record_play_record_same_messages_and_times(tmp_path, ros_context, ros_env):
    bag_a, bag_b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    pubs = Publishers(ros_context)  # publishes the (latched) run config now
    recorder = _start(["record", str(bag_a), *TOPICS], ros_env)
    try:
        pubs.wait_matched()
        frames = pubs.publish_run(60)
    finally:
        pubs.close()
        out_a = _stop(recorder)
    assert recorder.returncode == 0, out_a
    a = _by_topic(bag_a)
    assert len(a[T.JOINT_COMMANDS]) == frames, out_a
    # the config was published before the recorder existed: received through transient local
    assert len(a[T.RUN_CONFIG]) == 1 and len(a[T.CAMERA_IMAGE]) == frames // 5

    # a recorded transient-local topic is replayed transient-local, etc.
    assert BagReader(bag_a).qos(T.RUN_CONFIG)[0]["durability"] == "transient_local"
    assert BagReader(bag_a).qos(T.CAMERA_IMAGE)[0]["reliability"] == "best_effort"

    recorder_b = _start(["record", str(bag_b), *TOPICS], ros_env)
    player = _start(["play", str(bag_a), "--wait-for-subscribers", "30"], ros_env)
    out_p = player.communicate(timeout=90)[0]
    out_b = _stop(recorder_b)
    assert player.returncode == 0, out_p
    assert recorder_b.returncode == 0, out_b
    b = _by_topic(bag_b)

    assert set(b) == set(a)
    for topic in a:
        assert [m.data for m in b[topic]] == [m.data for m in a[topic]], topic
        # header stamps travel inside the data; publish time is taken from them
        assert [m.publish_time_ns for m in b[topic] if topic != T.RUN_CONFIG] == \
            [m.publish_time_ns for m in a[topic] if topic != T.RUN_CONFIG]
    for topic in (T.JOINT_COMMANDS, T.TRACKING_HEAD, T.CAMERA_IMAGE):
        ta = np.array([m.log_time_ns for m in a[topic]], dtype=np.int64)
        tb = np.array([m.log_time_ns for m in b[topic]], dtype=np.int64)
        offset = np.median(tb - ta)
        err = np.abs((tb - ta) - offset) / 1e9
        print(f"{topic}: replay timing error median {np.median(err) * 1e3:.2f} ms, p95 "
              f"{np.percentile(err, 95) * 1e3:.2f} ms, max {err.max() * 1e3:.2f} ms over "
              f"{len(err)} messages")
        assert np.median(err) <= JITTER_MEDIAN_S, (topic, np.median(err))
        assert np.percentile(err, 90) <= JITTER_P90_S, (topic, np.percentile(err, 90))
        assert err.max() <= JITTER_MAX_S, (topic, err.max())


def test_sigkill_loses_at_most_the_last_chunk(tmp_path, ros_context, ros_env):
    from sandswim_ros.bag.repair import repair

    chunk_s = 0.2
    bag = tmp_path / "killed.mcap"
    # no topic list: record everything that appears (minus /rosout, /parameter_events)
    recorder = _start(["record", "--chunk-seconds", str(chunk_s), str(bag)], ros_env)
    pubs = Publishers(ros_context)
    stop = threading.Event()
    try:
        pubs.wait_matched()
        sent: list[int] = []
        publisher = threading.Thread(target=lambda: sent.append(pubs.publish_run(10_000, stop)))
        publisher.start()
        time.sleep(2.0)
        recorder.send_signal(signal.SIGKILL)
        kill_wall = time.time_ns()
        recorder.wait(timeout=10)
        stop.set()
        publisher.join(timeout=30)
    finally:
        pubs.close()
    with pytest.raises(BagTruncatedError, match="sandswim bag repair"):
        BagReader(bag)
    info = subprocess.run([SANDSWIM, "bag", "info", str(bag)], capture_output=True, text=True,
                          env=ros_env)
    assert info.returncode == 2 and "truncated" in info.stderr and "Traceback" not in info.stderr

    report = repair(bag, tmp_path / "fixed.mcap")
    assert not report.complete and report.chunks >= 5
    fixed = _by_topic(tmp_path / "fixed.mcap")
    cmds = fixed[T.JOINT_COMMANDS]
    stamps = [mc_stamp for mc_stamp in (m.publish_time_ns for m in cmds)]
    # a contiguous run of frames from the start: nothing lost in the middle
    assert stamps == [1_000_000_000 + k * 20_000_000 for k in range(len(stamps))]
    assert len(fixed[T.RUN_CONFIG]) == 1
    assert set(fixed) == set(TOPICS)  # everything published, nothing of /rosout
    # only the tail is lost, and no more than one chunk's worth of time (+ the 0.2 s timer tick
    # that closes a stale chunk, + 0.6 s of scheduling slack on a loaded 2-core machine;
    # measured 70-180 ms)
    lost_s = (kill_wall - cmds[-1].log_time_ns) / 1e9
    print(f"SIGKILL after {len(cmds)} recovered frames; tail lost {lost_s * 1e3:.0f} ms, "
          f"{report.lost_bytes} bytes discarded ({report.stop_reason})")
    assert lost_s <= chunk_s + 0.2 + 0.6
