"""The offline tools work where no ROS is installed (a venv without the ``ros`` extra).

Each command runs in a child process whose Python cannot import any ROS package (``rclpy`` and
the message packages raise ModuleNotFoundError, as in a venv without the wheels; the blocker is
a ``sitecustomize`` on PYTHONPATH): ``sim-run`` writes bags, ``bag info`` and ``load_run`` read
them, ``diagnose`` names the effect in them, ``track`` tracks the images of a recorded bag.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

SANDSWIM = str(Path(sys.executable).with_name("sandswim"))
DATA = Path(__file__).resolve().parents[1] / "data"
ROS_PACKAGES = ("rclpy", "sensor_msgs", "std_msgs", "geometry_msgs", "builtin_interfaces",
                "rosgraph_msgs", "diagnostic_msgs", "rcl_interfaces", "std_srvs", "tf2_msgs")
BLOCKER = f"""\
import sys
BLOCK = {set(ROS_PACKAGES)!r}
class _NoRos:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCK:
            raise ModuleNotFoundError(f"No module named {{name!r}}")
        return None
sys.meta_path.insert(0, _NoRos())
"""


@pytest.fixture(scope="module")
def no_ros_env(tmp_path_factory):
    site = tmp_path_factory.mktemp("no_ros_site")
    (site / "sitecustomize.py").write_text(BLOCKER)
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(site), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    probe = subprocess.run([sys.executable, "-c", "import rclpy"], env=env, capture_output=True,
                           text=True)
    assert probe.returncode != 0 and "No module named 'rclpy'" in probe.stderr
    return env


def _run(env, *args, cwd):
    res = subprocess.run([SANDSWIM, *args], env=env, cwd=cwd, capture_output=True, text=True,
                         timeout=280)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "Traceback" not in res.stderr
    return res


@pytest.mark.slow
def test_sim_run_bag_info_load_run_and_diagnose_without_ros(no_ros_env, tmp_path):
    _run(no_ros_env, "sim-run", "--frequency", "0.75,1.25", "--cycles", "2", "--quiet",
         "--effect", "servo_speed_limit=4.0", "--out", "sim", cwd=tmp_path)
    bags = sorted((tmp_path / "sim").glob("*.mcap"))
    assert len(bags) == 2
    info = _run(no_ros_env, "bag", "info", str(bags[0]), cwd=tmp_path)
    assert "/tf" in info.stdout and "/tracking/head" in info.stdout
    code = ("from sandswim_ros.bag import load_run; r = load_run(%r); "
            "print(r.commands.shape[1], r.head.shape[0] > 100, r.config.wave.frequency)" % str(bags[0]))
    res = subprocess.run([sys.executable, "-c", code], env=no_ros_env, capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert res.stdout.split() == ["6", "True", "0.75"]
    _run(no_ros_env, "diagnose", *map(str, bags), "--out", "diag", "--quiet", cwd=tmp_path)
    rep = json.loads((tmp_path / "diag" / "report.json").read_text())
    assert [s["effect"] for s in rep["selected"]] == ["servo_speed_limit"]
    assert rep["selected"][0]["parameters"]["max_speed"] == pytest.approx(4.0, rel=0.2)


def test_track_bag_without_ros(no_ros_env, tmp_path):
    res = _run(no_ros_env, "track", str(DATA / "golden_tracker.mcap"), "--calibration",
               str(DATA / "golden_tracker_calibration.yaml"), "--out", "trk", cwd=tmp_path)
    assert "head 50 detected" in res.stdout
    rows = (tmp_path / "trk" / "tracks.csv").read_text().splitlines()
    assert rows[0].startswith("t,head_x,head_y,tail_x,tail_y") and len(rows) == 51
