"""ROS 2 launch description of the sandswim graph, for labs with a system ROS 2 Jazzy install.

    ros2 launch sandswim_ros/launch/sandswim.launch.py robot:=sim
    ros2 launch $(python -m sandswim_ros.launch_file) \\
        robot:=serial port:=/dev/ttyUSB0 config:=run.yaml record:=out.mcap namespace:=robot1

Arguments (as ``sandswim run``): ``robot`` (sim | serial), ``port``, ``config``, ``record``,
``namespace``, ``direct`` / ``no_camera`` (true | false), ``image_size`` (WxH),
``calibration``, ``physics``, ``bed``. The nodes are exactly those of ``sandswim run``
(:func:`sandswim_ros.cli.run.build_nodes`, one list for both), each a ``sandswim <command>``
process, started in the same order, each once the one before reported ready
(:mod:`sandswim_ros.readiness`: kernels warm, first sample out, serial link up); a node that
fails or is not ready in time stops the launch with its reason. A
``publish-config`` node publishes ``/sandswim/run_config`` (``sandswim run`` does that itself).
"""
from __future__ import annotations

import shutil
import sys
from pathlib import Path

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, ExecuteProcess, OpaqueFunction, TimerAction
from launch.substitutions import LaunchConfiguration

from sandswim_ros import readiness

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
    "physics": ("", "robot:=sim: rft or dem (default: medium.model of the config); dem runs the "
                    "graph on simulated time"),
    "bed": ("", "physics:=dem: the prepared bed (python -m sim_node.dem.prepare)"),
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
                           physics=values["physics"] or None, bed=values["bed"] or None,
                           log_dir=None, ready_timeout=180.0, link_timeout=10.0)
    cfg = load_config(values["config"] or None)
    check_wave(cfg.wave, cfg.servo)
    if args.robot == "sim":
        args.physics = args.physics or cfg.medium.model
    workdir = Path(tempfile.mkdtemp(prefix="sandswim-launch-"))
    cfg_path = workdir / "run.yaml"
    cfg_path.write_text(cfg.to_yaml())
    graph = build_nodes(args, str(cfg_path), workdir)
    for node in graph:   # each reports its readiness into its own file (sandswim_ros.readiness)
        node.ready_path = workdir / f"{node.name}.ready"
    nodes = [NodeProcess("run_config", ["publish-config", "--config", str(cfg_path)]), *graph]
    for node in nodes:
        node.args += namespace_args(values["namespace"])
    return nodes


def _wait_over(node, waited_s: float) -> bool:
    """Whether the node started before may be followed: it reported ready (or reports
    nothing: the config publisher). Raises RuntimeError when it failed or timed out."""
    if node.ready_path is None:
        return True
    state = node.readiness()
    if state is not None and state.ready:
        return True
    if state is not None and state.state == "failed":
        raise RuntimeError(f"{node.name} failed: {state.detail}")
    if waited_s > node.ready_timeout:
        what = f"{state.state}: {state.detail}" if state else "no report"
        raise RuntimeError(f"{node.name} not ready after {node.ready_timeout:.0f} s ({what})")
    return False


def _start(nodes, i: int, waited_s: float = 0.0):
    """Start node ``i`` once node ``i - 1`` is ready, then go on with the rest."""
    def step(context):
        if i > 0 and not _wait_over(nodes[i - 1], waited_s):
            return [TimerAction(period=READY_POLL_S, actions=[
                OpaqueFunction(function=_start(nodes, i, waited_s + READY_POLL_S))])]
        node = nodes[i]
        env = {readiness.ENV: str(node.ready_path)} if node.ready_path else {}
        actions = [ExecuteProcess(cmd=[_sandswim(), *node.args], name=node.name, output="screen",
                                  additional_env=env, sigterm_timeout="5", sigkill_timeout="2")]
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
