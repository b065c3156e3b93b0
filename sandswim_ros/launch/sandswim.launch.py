"""ROS 2 launch description of the sandswim graph, for labs with a system ROS 2 Jazzy install.

    ros2 launch sandswim_ros/launch/sandswim.launch.py robot:=sim
    ros2 launch $(python -m sandswim_ros.launch_file) \\
        robot:=serial port:=/dev/ttyUSB0 config:=run.yaml record:=out.mcap namespace:=robot1

Arguments (as ``sandswim run``): ``robot`` (sim | serial), ``port``, ``config``, ``record``,
``namespace``, ``direct`` / ``no_camera`` (true | false), ``image_size`` (WxH),
``calibration``. The nodes are exactly those of ``sandswim run``
(:func:`sandswim_ros.cli.run.build_nodes`, one list for both), each a ``sandswim <command>``
process, started in the same order: a node with a readiness condition (the simulator's serial
link, the rendered camera's calibration file) is up before the next one starts. A
``publish-config`` node publishes ``/sandswim/run_config`` (``sandswim run`` does that itself).
"""
from __future__ import annotations

import shutil
import sys
from pathlib import Path

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, ExecuteProcess, OpaqueFunction, TimerAction
from launch.substitutions import LaunchConfiguration

ARGUMENTS = {  # name: (default, description)
    "robot": ("sim", "sim: the simulated robot; serial: the physical robot on port"),
    "port": ("", "serial device of the microcontroller (robot:=serial)"),
    "config": ("", "run configuration YAML (default: the embedded seed robot)"),
    "record": ("", "record every topic into this bag"),
    "namespace": ("", "ROS namespace of the whole graph, e.g. robot1"),
    "direct": ("false", "robot:=sim: the simulator takes /joint_commands itself (no bridge)"),
    "no_camera": ("false", "robot:=sim: no rendered camera and no tracker"),
    "image_size": ("640x360", "rendered camera size in pixels"),
    "calibration": ("", "robot:=serial: tracking calibration; starts the tracker"),
}
#: How often a readiness condition is looked at (s).
READY_POLL_S = 0.05


def _sandswim() -> str:
    return shutil.which("sandswim") or str(Path(sys.executable).with_name("sandswim"))


def plan(values: dict[str, str]):
    """The graph's :class:`sandswim_ros.graph.NodeProcess` list for launch ``values`` (strings),
    built by ``sandswim run``'s own :func:`build_nodes`."""
    import tempfile
    from types import SimpleNamespace

    from controller.safety import check_wave
    from sandswim_core.config import load_config
    from sandswim_ros.cli.run import build_nodes, namespace_args
    from sandswim_ros.graph import NodeProcess

    flag = {"true": True, "false": False}
    for key in ("direct", "no_camera"):
        if values[key].lower() not in flag:
            raise ValueError(f"{key}:={values[key]!r}: true or false")
    args = SimpleNamespace(robot=values["robot"], port=values["port"] or None,
                           record=values["record"] or None, direct=flag[values["direct"].lower()],
                           no_camera=flag[values["no_camera"].lower()],
                           image_size=values["image_size"],
                           calibration=values["calibration"] or None, effect=[],
                           log_dir=None, ready_timeout=180.0, link_timeout=10.0)
    cfg = load_config(values["config"] or None)
    check_wave(cfg.wave, cfg.servo)
    workdir = Path(tempfile.mkdtemp(prefix="sandswim-launch-"))
    cfg_path = workdir / "run.yaml"
    cfg_path.write_text(cfg.to_yaml())
    nodes = [NodeProcess("run_config", ["publish-config", "--config", str(cfg_path)]),
             *build_nodes(args, str(cfg_path), workdir)]
    for node in nodes:
        node.args += namespace_args(values["namespace"])
    return nodes


def _start(nodes, i: int):
    """Start node ``i`` once node ``i - 1`` is ready, then go on with the rest."""
    def step(context):
        ready = getattr(nodes[i - 1], "ready", None) if i > 0 else None
        if callable(ready) and not ready():
            return [TimerAction(period=READY_POLL_S, actions=[OpaqueFunction(function=step)])]
        node = nodes[i]
        actions = [ExecuteProcess(cmd=[_sandswim(), *node.args], name=node.name, output="screen",
                                  sigterm_timeout="5", sigkill_timeout="2")]
        if i + 1 < len(nodes):
            actions.append(OpaqueFunction(function=_start(nodes, i + 1)))
        return actions
    return step


def _graph(context):
    values = {k: LaunchConfiguration(k).perform(context) for k in ARGUMENTS}
    return [OpaqueFunction(function=_start(plan(values), 0))]


def generate_launch_description() -> LaunchDescription:
    return LaunchDescription(
        [DeclareLaunchArgument(k, default_value=d, description=text)
         for k, (d, text) in ARGUMENTS.items()] + [OpaqueFunction(function=_graph)])
