"""``sandswim sim-run`` end to end: bags read back by rosbags, summary, clear refusals."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

SANDSWIM = str(Path(sys.executable).with_name("sandswim"))


def _sandswim(*args, cwd=None):
    return subprocess.run([SANDSWIM, *args], capture_output=True, text=True, timeout=240, cwd=cwd)


def test_sim_run_writes_bags_and_summary(tmp_path):
    out = tmp_path / "out"
    r = _sandswim("sim-run", "--frequency", "0.5,1", "--cycles", "1", "--quiet",
                  "--effect", "command_latency=0.02", "--out", str(out))
    assert r.returncode == 0, r.stderr
    summary = json.loads((out / "summary.json").read_text())
    runs = summary["runs"]
    assert [x["frequency"] for x in runs] == [0.5, 1.0]
    for x in runs:
        for key in ("speed", "eta", "wavelength", "torque_amplitude", "wall_time_s", "sim_time_s"):
            assert key in x
        assert len(x["torque_amplitude"]) == 6
        assert 0.2 < x["eta"] < 0.5 and x["speed"] > 0
    # speed doubles with frequency (eta constant)
    assert runs[1]["speed"] == pytest.approx(2 * runs[0]["speed"], rel=0.05)
    assert summary["effects"] == [{"effect": "command_latency", "parameters": {"delay": 0.02}}]

    from rosbags.highlevel import AnyReader

    bag = out / runs[1]["bag"]
    with AnyReader([bag]) as reader:
        topics = {c.topic: c.msgtype for c in reader.connections}
        for t in ("/sandswim/run_config", "/joint_commands", "/joint_states", "/tracking/head",
                  "/tracking/tail", "/sim/segment_poses", "/sim/joint_torques", "/sim/body_pose",
                  "/clock"):
            assert t in topics, t
        head, cmds, cfg_text = [], [], None
        for conn, t_ns, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic == "/tracking/head":
                head.append((msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9,
                             msg.point.x, msg.point.y, msg.point.z))
                assert msg.header.frame_id == "container"
            elif conn.topic == "/joint_commands":
                cmds.append(list(msg.position))
                assert list(msg.name) == [f"joint_{i}" for i in range(1, 7)]
            elif conn.topic == "/sandswim/run_config":
                cfg_text = msg.data
    head = np.array(head)
    assert np.allclose(np.diff(head[:, 0]), 0.01, atol=1e-6)     # camera fps 100
    assert np.allclose(head[:, 3], 0.08)                           # marker height
    assert head[-1, 1] - head[0, 1] > 0.05                          # swam forward in x
    assert len(cmds) == round(runs[1]["sim_time_s"] / 0.02)
    cfg = yaml.safe_load(cfg_text)
    assert cfg["wave"]["frequency"] == 1.0 and cfg["sim_run"]["physics"] == "rft"

    info = _sandswim("bag", "info", str(bag))
    assert info.returncode == 0 and "/tracking/head" in info.stdout


@pytest.mark.parametrize("config, words", [
    ({"robot": {"segments": 1}, "wave": {"motors": 0}}, "robot.segments = 1"),
    ({"robot": {"length": -0.48}}, "robot.length = -0.48"),
    ({"robot": {"depth": -0.01}}, "robot.depth = -0.01"),
    ({"robot": {"segments": 5}}, "wave.motors = 6: must be robot.segments - 1"),
])
def test_bad_configurations_are_refused(tmp_path, config, words):
    path = tmp_path / "run.yaml"
    path.write_text(yaml.safe_dump(config))
    r = _sandswim("sim-run", "--config", str(path), "--out", str(tmp_path / "o"), "--quiet")
    assert r.returncode == 2
    assert words in r.stderr, r.stderr
    assert "Traceback" not in r.stderr
    assert not (tmp_path / "o" / "summary.json").exists()


@pytest.mark.parametrize("args, words", [
    (["--effect", "gravity_off=1"], "unknown effect 'gravity_off'"),
    (["--effect", "servo_speed_limit.speed=3"], "unknown parameter 'speed'"),
    (["--frequency", "-1"], "--frequency -1"),
    (["--cycles", "0"], "--cycles 0"),
])
def test_bad_arguments_are_refused(tmp_path, args, words):
    r = _sandswim("sim-run", *args, "--out", str(tmp_path / "o"), "--quiet")
    assert r.returncode == 2
    assert words in r.stderr, r.stderr
    assert "Traceback" not in r.stderr


def test_unknown_physics_is_refused():
    from sandswim_core.config import default_config
    from sandswim_core.errors import UserError
    from sim_node.simulate import simulate

    with pytest.raises(UserError, match="physics = 'fem': must be one of rft, dem"):
        simulate(default_config(), [0.0], np.zeros((1, 6)), physics="fem")


def test_demo_writes_report_plots_and_readable_bags(tmp_path):
    out = tmp_path / "demo"
    r = _sandswim("demo", "--frequency", "0.5,1", "--cycles", "1", "--quiet", "--out", str(out),
                  "--hil-duration", "0", "--diagnosis-cycles", "0")   # (tests/reports runs all)
    assert r.returncode == 0, r.stderr
    page = (out / "report.html").read_text()
    for png in ("trajectories.png", "speed_vs_frequency.png", "torque_amplitude.png",
                "torque_and_angle.png"):
        assert (out / png).stat().st_size > 10_000
        assert png in page
    assert "0.7 N m" in page and "eta" in page
    assert "NO" not in page.split("<h2>Bags</h2>")[1]        # both readers agree on every bag
    bags = sorted(out.glob("*.mcap"))
    assert len(bags) == 2
    info = _sandswim("bag", "info", str(bags[0]))
    assert info.returncode == 0, info.stderr
