"""`sandswim run`: the whole graph in separate processes over DDS, stopped with Ctrl-C.

The controller and tracker code are the ones that drive the physical robot; here they drive the
simulated robot through the servo bridge, a pty and the emulated microcontroller (hardware in
the loop), and the recording must show the robot swimming forward and being tracked.
"""
from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytestmark = [pytest.mark.ros, pytest.mark.slow]
SANDSWIM = str(Path(sys.executable).with_name("sandswim"))


def _wait_for(path: Path, text: str, proc, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        if path.exists() and text in path.read_text():
            return True
        time.sleep(0.2)
    return False


def test_run_sim_graph_swims_is_tracked_and_stops_on_ctrl_c(tmp_path, ros_env):
    bag = tmp_path / "run.mcap"
    out = tmp_path / "stdout.txt"
    with open(out, "w") as fh:
        proc = subprocess.Popen([SANDSWIM, "run", "--robot", "sim", "--record", str(bag)],
                                env=ros_env, stdout=fh, stderr=subprocess.STDOUT)
    try:
        assert _wait_for(out, "graph up", proc, 60), out.read_text()
        time.sleep(8.0)
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=30) == 0, out.read_text()
    finally:
        if proc.poll() is None:
            proc.kill()
    assert "recorded" in out.read_text()

    from rosbags.highlevel import AnyReader

    from sandswim_ros.bag import BagReader

    topics = BagReader(bag).topics()
    for name in ("/sandswim/run_config", "/joint_commands", "/servo_frames", "/joint_states",
                 "/camera/image_raw", "/sim/body_pose", "/tracking/head", "/tracking/tail"):
        assert topics.get(name, (None, 0))[1] > 0, f"{name} missing from the recording: {topics}"
    with AnyReader([bag]) as reader:  # the independent reader opens it too
        assert reader.message_count == sum(c for _, c in topics.values())

    r = BagReader(bag)
    # one source of /joint_states: the simulated robot (angles, rates, torques as effort); the
    # bridge's "angles sent" would have no effort
    efforts = [len(m.effort) for _, m, _ in r.messages(["/joint_states"])]
    assert efforts and all(n == 6 for n in efforts), sorted(set(efforts))
    body = np.array([[m.pose.position.x, m.pose.position.y] for _, m, _ in r.messages(["/sim/body_pose"])])
    assert body[-1, 0] - body[0, 0] > 0.1, f"robot swam only {body[-1, 0] - body[0, 0]:.3f} m"
    def by_stamp(topic):
        return {(m.header.stamp.sec, m.header.stamp.nanosec): m.point.x
                for _, m, _ in r.messages([topic])}

    head, tail = by_stamp("/tracking/head"), by_stamp("/tracking/tail")
    both = sorted(set(head) & set(tail))  # frames where both markers were published
    assert len(both) > 50, f"only {len(both)} frames with both markers tracked"
    assert all(head[s] > tail[s] for s in both), "head must lead the tail along +x"
    # the tracked markers follow the simulated body: their midpoint stays within a body length
    last = both[-1]
    assert abs(0.5 * (head[last] + tail[last]) - body[-1, 0]) < 0.48
    # Ready means ready: the robot, the camera and the tracker were all up when the wave began,
    # so the recording holds them from its first frame (not after a compile stall).
    def times(topic):
        return np.array([m.log_time_ns for m in r.raw_messages([topic])], dtype=np.int64)

    t_cmd = times("/joint_commands")[0]
    for topic in ("/joint_states", "/camera/image_raw", "/tracking/head", "/tracking/tail"):
        ts = times(topic)
        assert (ts < t_cmd + 1_000_000_000).sum() > 20, f"{topic}: not within 1 s of the wave"
    stdout = out.read_text()
    if "waiting for" in stdout:     # (only printed when a node takes over a second)
        assert stdout.index("graph up") > stdout.rindex("waiting for"), stdout
    logs = tmp_path / "run-logs"
    # a watchdog trip in a healthy run is a defect: the 20 ms loops kept their frames
    trips = [ln for ln in (logs / "sim_robot.log").read_text().splitlines() if "watchdog" in ln]
    assert not trips, (f"{trips} (load average {__import__('os').getloadavg()}; "
                       f"{(logs / 'controller.log').read_text()[-300:]})")
    assert {p.name for p in logs.glob("*.log")} >= {"controller.log", "servo_bridge.log",
                                                  "sim_robot.log", "tracker.log", "recorder.log"}
    assert "Traceback" not in "".join(p.read_text() for p in logs.glob("*.log"))


def test_run_refuses_bad_input_clearly(tmp_path, ros_env):
    r = subprocess.run([SANDSWIM, "run", "--robot", "serial"], env=ros_env, capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 2 and "needs --port" in r.stderr and "Traceback" not in r.stderr
    cfg = tmp_path / "fast.yaml"
    cfg.write_text("wave: {frequency: 3.0}\n")
    r = subprocess.run([SANDSWIM, "run", "--robot", "sim", "--config", str(cfg)], env=ros_env,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "peak joint speed" in r.stderr
