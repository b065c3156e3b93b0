"""``sandswim run``: the whole graph with one command (controller, bridge, robot, tracker, recorder)."""
from __future__ import annotations

import argparse

from ._common import add_config_arg, finite_float

DESCRIPTION = """\
Start the whole graph, each node in its own process over ROS 2 (Fast DDS), and stop it cleanly
on Ctrl-C (or after --duration):

  --robot sim     controller -> servo bridge -> serial bytes -> microcontroller emulator on a pty
                  -> simulated robot (RFT) -> rendered overhead camera -> tracker  [-> recorder]
                  (hardware in the loop: the same bytes a real microcontroller gets); with
                  --direct the simulated robot takes /joint_commands itself (no bridge).
                  With --physics dem --bed BED.npz the robot swims in the DEM bed, slower than
                  real time: the graph runs on simulated time (/clock, lock step), the same
                  topics as with RFT.
  --robot serial  controller -> servo bridge -> --port (the physical robot's microcontroller)
                  [-> tracker on /camera/image_raw when --calibration is given] [-> recorder]

The launcher publishes the run configuration on /sandswim/run_config (transient-local) and
starts the nodes one by one, each once the one before is ready: the simulator with its kernels
compiled and its first sample out, the bridge with its serial link up (the microcontroller
answers), the tracker warm, the recorder receiving. While it waits it says for what; "graph up"
comes once every node is ready, and the controller (started last) begins the wave only then,
so a recording holds the run from its first frame. A node not ready in time (e.g. a serial port
that does not exist, is not permitted or is busy, or a microcontroller that does not answer)
stops the graph with the reason and exit status 1. Node logs go to LOGDIR (default: a folder
beside the recording, or ./out/run-logs).
"""


#: Niceness of the heavy nodes (tracker, recorder; the simulator lowers its own physics and
#: renderer thread, not its microcontroller emulator): on a small machine the CPU goes first
#: to the 20 ms loops of the controller, the bridge and the emulator.
HEAVY_NICE = 5
#: Niceness of the controller and the bridge where the user may raise priorities (CAP_SYS_NICE,
#: e.g. root or a limits.conf rtprio/nice entry); elsewhere they run at normal priority.
FRAME_NICE = -5


def register(sub) -> None:
    p = sub.add_parser("run", help="the whole graph: controller, bridge, robot, tracker, recorder",
                       description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--robot", choices=("sim", "serial"), required=True,
                   help="sim: the simulated robot; serial: the physical robot on --port")
    p.add_argument("--port", help="serial device of the microcontroller (with --robot serial)")
    add_config_arg(p)
    p.add_argument("--record", metavar="OUT.mcap", help="record every topic into this bag")
    p.add_argument("--duration", type=finite_float, default=None, metavar="S",
                   help="stop after S seconds (default: until Ctrl-C)")
    p.add_argument("--direct", action="store_true",
                   help="with --robot sim: feed /joint_commands to the simulator, no bridge")
    p.add_argument("--no-camera", action="store_true",
                   help="with --robot sim: no rendered camera and no tracker")
    p.add_argument("--image-size", default="640x360", metavar="WxH",
                   help="rendered camera size in pixels (default 640x360)")
    p.add_argument("--calibration", metavar="CALIB.yaml",
                   help="with --robot serial: tracking calibration; starts the tracker")
    p.add_argument("--effect", action="append", default=[], metavar="NAME=VALUE,...",
                   help="with --robot sim: physics effect(s) of sim-run")
    p.add_argument("--log-dir", metavar="LOGDIR", help="where node logs go")
    p.add_argument("--namespace", metavar="NS", default="",
                   help="run the whole graph in ROS namespace NS (e.g. robot1: "
                        "/robot1/joint_commands, ...), so a second graph can run beside it; "
                        "the recording stores the contract names")
    p.add_argument("--physics", choices=("rft", "dem"), default=None,
                   help="with --robot sim: the physics backend (default: medium.model of the "
                        "config). dem runs the whole graph on simulated time (/clock): the "
                        "simulator, controller and tracker follow it, the bridge and emulator "
                        "keep their 20 ms wall-clock frames")
    p.add_argument("--bed", metavar="BED.npz", default=None,
                   help="with --physics dem: the prepared bed (python -m sim_node.dem.prepare)")
    p.add_argument("--link-timeout", type=finite_float, default=10.0, metavar="S",
                   help="give up when the serial link is not up after S s (default 10)")
    p.add_argument("--ready-timeout", type=finite_float, default=180.0, metavar="S",
                   help="give up when another node is not ready after S s (default 180: a "
                        "first run compiles the simulator)")
    p.set_defaults(func=run)


def namespace_args(namespace: str) -> list[str]:
    """The ``--ros-args`` that put a node into ``namespace`` (nothing for the root)."""
    from sandswim_core.errors import UserError

    ns = "/" + namespace.strip("/")
    if ns == "/":
        return []
    import re

    if not re.fullmatch(r"(/[A-Za-z_][A-Za-z0-9_]*)+", ns):
        raise UserError(f"--namespace {namespace!r}: a ROS namespace is names of letters, digits "
                        "and underscores (not starting with a digit) joined by '/'")
    return ["--ros-args", "-r", f"__ns:={ns}", "--"]


def build_nodes(args, cfg_path: str, workdir):
    """The node processes of the graph, in start order (the controller last)."""
    from pathlib import Path

    from sandswim_core.errors import UserError
    from sandswim_ros.graph import NodeProcess

    cfg_args = ["--config", cfg_path]
    nodes: list[NodeProcess] = []
    listeners = 0  # subscribers of /joint_commands the controller waits for
    calibration = args.calibration
    wait = args.ready_timeout
    sim_time = args.robot == "sim" and args.physics == "dem"
    clock_args = ["--use-sim-time"] if sim_time else []
    if args.robot == "sim":
        link = Path(workdir) / "mcu"
        sim_args = ["sim-robot", *cfg_args, "--mode", "fast" if sim_time else "realtime"]
        if args.physics:
            sim_args += ["--physics", args.physics]
        if args.bed:
            sim_args += ["--bed", args.bed]
        for e in args.effect:
            sim_args += ["--effect", e]
        if not args.no_camera:
            calibration = str(Path(workdir) / "camera_calibration.yaml")
            sim_args += ["--render", "--image-size", args.image_size, "--calibration-out", calibration]
        if args.direct:
            nodes.append(NodeProcess("sim_robot", sim_args, wait))
        else:
            sim_args += ["--input", "serial", "--serial-link", str(link)]
            nodes.append(NodeProcess("sim_robot", sim_args, wait))
            # the simulator is the robot here: it alone publishes /joint_states (CONTRACT §3)
            # On simulated time a frame of DEM takes seconds of wall time: the commands are not
            # stale then, so the bridge's wall-clock staleness check is off (its heartbeat
            # keeps the emulator's watchdog fed).
            stale = ["--stale-after", "60"] if sim_time else []
            nodes.append(NodeProcess("servo_bridge", ["bridge", *cfg_args, "--port", str(link),
                                                      "--no-joint-states", *stale],
                                     args.link_timeout, nice=FRAME_NICE))
        listeners += 1
    else:
        if not args.port:
            raise UserError("--robot serial needs --port DEV (the microcontroller's serial device)")
        nodes.append(NodeProcess("servo_bridge", ["bridge", *cfg_args, "--port", args.port],
                                 args.link_timeout, nice=FRAME_NICE))
        listeners += 1
    if calibration:
        nodes.append(NodeProcess("tracker", ["track-live", "--calibration", calibration, *cfg_args,
                                             *clock_args], wait, nice=HEAVY_NICE))
    if args.record:
        nodes.append(NodeProcess("recorder", ["record", "--force", args.record], wait,
                                 nice=HEAVY_NICE))
        listeners += 1
    nodes.append(NodeProcess("controller", ["controller", *cfg_args, *clock_args,
                                            "--wait-for-subscribers", str(listeners)], wait,
                                 nice=FRAME_NICE))
    return nodes


def run(args) -> int:
    import logging
    import os
    import signal
    import sys
    import tempfile
    from pathlib import Path

    from controller.safety import check_wave
    from sandswim_core.config import load_config
    from sandswim_core.errors import UserError
    from sandswim_ros.bag.dds import apply_large_sample_profile
    from sandswim_ros.graph import Graph, GraphError, publish_run_config

    log = logging.getLogger("sandswim.run")
    cfg = load_config(args.config)
    check_wave(cfg.wave, cfg.servo)          # refuse before starting anything
    if args.robot == "serial" and (args.direct or args.effect or args.physics or args.bed):
        raise UserError("--direct, --effect, --physics and --bed apply to --robot sim only")
    if args.bed and args.physics != "dem":
        raise UserError("--bed applies to --physics dem only")
    if args.physics == "dem" and args.effect:
        raise UserError("effects are not modelled with --physics dem (use --physics rft)")
    if args.robot == "sim":
        args.physics = args.physics or cfg.medium.model
    ns_args = namespace_args(args.namespace)
    if args.record and Path(args.record).exists():
        raise UserError(f"{args.record} exists: choose another name (nothing was overwritten)")
    workdir = Path(tempfile.mkdtemp(prefix="sandswim-run-"))
    cfg_path = workdir / "run.yaml"
    cfg_path.write_text(cfg.to_yaml())
    log_dir = Path(args.log_dir) if args.log_dir else (
        Path(args.record).with_suffix("").parent / (Path(args.record).stem + "-logs")
        if args.record else Path("out/run-logs"))
    env = dict(os.environ)
    apply_large_sample_profile(env)          # camera images unfragmented in every process
    os.environ.update({k: v for k, v in env.items() if k.startswith("FASTRTPS")})

    import rclpy

    from sandswim_ros.node_util import init_ros

    init_ros()  # the graph's own SIGINT/SIGTERM handlers stop it in order
    config_node = publish_run_config(cfg.to_yaml(), namespace=args.namespace.strip("/"))
    nodes = build_nodes(args, str(cfg_path), workdir)
    for node in nodes:
        node.args += ns_args
    graph = Graph(nodes, cfg.to_yaml(), log_dir, env=env)
    signal.signal(signal.SIGINT, graph.request_stop)
    signal.signal(signal.SIGTERM, graph.request_stop)
    where = f" in namespace /{args.namespace.strip('/')}" if ns_args else ""
    print(f"sandswim run: {args.robot} robot{where}; node logs in {log_dir}", flush=True)
    try:
        graph.start(progress=lambda line: print(line, flush=True))
        print("sandswim run: graph up (" + ", ".join(n.name for n in graph.nodes) + "); Ctrl-C stops",
              flush=True)
        status = graph.supervise(args.duration)
    except GraphError as exc:
        print(f"sandswim run: error: {exc}", file=sys.stderr, flush=True)
        return 1
    finally:
        graph.stop()
        config_node.destroy_node()
        rclpy.try_shutdown()
    if graph.failed is not None:
        print(f"sandswim run: {graph.failed.name} stopped unexpectedly; see {graph.failed.log_path}")
        return 1
    if args.record:
        print(f"sandswim run: recorded {args.record}")
    log.info("graph stopped")
    return status
