"""The ROS 2 launch file starts the nodes of ``sandswim run`` (one list), in order and only
after each readiness condition holds.

The ``launch`` package comes with a system ROS 2 install, not with the PyPI wheels, so where it
is missing this test puts a minimal stand-in for the five ``launch`` names the file uses into
``sys.modules`` and steps the description's actions itself, as ``ros2 launch`` would; with a
real ``launch`` installed the real classes are used (their ``cmd`` / ``period`` attributes)."""
from __future__ import annotations

import importlib.util
import sys
import types
from types import SimpleNamespace

import pytest

from sandswim_ros.launch_file import PATH


class _Action:
    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


class _Config:
    values: dict = {}

    def __init__(self, name):
        self.name = name

    def perform(self, context):
        return self.values[self.name]


def _fake_launch():
    launch = types.ModuleType("launch")
    actions = types.ModuleType("launch.actions")
    subs = types.ModuleType("launch.substitutions")
    launch.LaunchDescription = lambda entities: list(entities)
    for name in ("DeclareLaunchArgument", "ExecuteProcess", "OpaqueFunction", "TimerAction"):
        setattr(actions, name, type(name, (_Action,), {}))
    subs.LaunchConfiguration = _Config
    return {"launch": launch, "launch.actions": actions, "launch.substitutions": subs}


@pytest.fixture
def launch_module(monkeypatch):
    if importlib.util.find_spec("launch") is None:
        for name, mod in _fake_launch().items():
            monkeypatch.setitem(sys.modules, name, mod)
    spec = importlib.util.spec_from_file_location("sandswim_launch", PATH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _report_ready(path) -> None:
    import json
    import time

    with open(path, "w") as fh:
        json.dump({"state": "ready", "detail": "test", "t": time.time()}, fh)


def _run(description, values, ready_after: dict):
    """Step the description as the launch service does; returns the commands started, and
    records how many times a readiness wait was polled. A started node reports ready (into the
    file the launch gave it) at once, or after ``ready_after[name]`` polls."""
    from sandswim_ros.readiness import ENV

    _Config.values = dict(values)
    started, queue = [], [a for a in description if type(a).__name__ == "OpaqueFunction"]
    polls, pending = 0, {}
    while queue:
        action = queue.pop(0)
        kind = type(action).__name__
        if kind == "OpaqueFunction":
            queue.extend(action.kwargs["function"](None))
        elif kind == "TimerAction":
            polls += 1
            for name in list(pending):   # time passes: the node gets ready
                ready_after[name] -= 1
                if ready_after[name] <= 0:
                    _report_ready(pending.pop(name))
            queue.extend(action.kwargs["actions"])
        elif kind == "ExecuteProcess":
            name = action.kwargs["name"]
            started.append((name, action.kwargs["cmd"][1:]))
            path = action.kwargs["additional_env"].get(ENV)
            if path and ready_after.get(name, 0) > 0:
                pending[name] = path
            elif path:
                _report_ready(path)
    return started, polls


def test_launch_starts_the_run_node_list_in_order(launch_module, tmp_path):
    from sandswim_ros.cli.run import build_nodes, namespace_args

    ready_after = {"sim_robot": 3}
    values = {k: d for k, (d, _) in launch_module.ARGUMENTS.items()}
    values.update(robot="sim", namespace="robot1", record=str(tmp_path / "r.mcap"))
    started, polls = _run(launch_module.generate_launch_description(), values, ready_after)
    names = [n for n, _ in started]
    assert names == ["run_config", "sim_robot", "servo_bridge", "tracker", "recorder", "controller"]
    assert polls == 3                       # the bridge waited for the simulator's readiness
    ns = namespace_args("robot1")
    assert all(cmd[-len(ns):] == ns for _, cmd in started)
    # the same commands sandswim run builds (paths in the launch's own work directory)
    cfg_path = started[0][1][started[0][1].index("--config") + 1]
    want = build_nodes(SimpleNamespace(robot="sim", port=None, record=values["record"], direct=False,
                                       no_camera=False, image_size="640x360", calibration=None,
                                       effect=[], physics="rft", bed=None, log_dir=None,
                                       ready_timeout=180.0, link_timeout=10.0),
                       cfg_path, str(tmp_path / "unused"))
    strip = lambda cmd: [a for a in cmd if "sandswim-launch-" not in a and "unused" not in a]  # noqa: E731
    assert [strip(c[:-len(ns)]) for _, c in started[1:]] == [strip(n.args) for n in want]


def test_launch_stops_on_a_node_that_failed(launch_module, tmp_path):
    """A node that reports ``failed`` (e.g. a serial port that does not exist) stops the launch
    with its reason, instead of starting the rest."""
    import json

    values = {k: d for k, (d, _) in launch_module.ARGUMENTS.items()}
    values.update(robot="sim")
    _Config.values = dict(values)
    queue = [a for a in launch_module.generate_launch_description()
             if type(a).__name__ == "OpaqueFunction"]
    from sandswim_ros.readiness import ENV

    with pytest.raises(RuntimeError, match="sim_robot failed: no kernels"):
        while queue:
            action = queue.pop(0)
            kind = type(action).__name__
            if kind == "OpaqueFunction":
                queue.extend(action.kwargs["function"](None))
            elif kind == "TimerAction":
                queue.extend(action.kwargs["actions"])
            elif kind == "ExecuteProcess" and action.kwargs["name"] == "sim_robot":
                with open(action.kwargs["additional_env"][ENV], "w") as fh:
                    json.dump({"state": "failed", "detail": "no kernels", "t": 0.0}, fh)


def test_launch_refuses_a_bad_flag(launch_module):
    values = {k: d for k, (d, _) in launch_module.ARGUMENTS.items()}
    values["direct"] = "maybe"
    with pytest.raises(ValueError, match="direct:='maybe': true or false"):
        launch_module.plan(values)
