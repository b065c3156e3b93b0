"""``sandswim controller``: run the travelling-wave controller node on its own."""
from __future__ import annotations

import argparse
import sys

from ._common import add_config_arg, finite_float

DESCRIPTION = """\
Run the controller node: publishes Eq. 3 on /joint_commands (sensor_msgs/JointState, one per
20 ms frame). Standard ROS arguments follow --ros-args (e.g. `-r __ns:=/robot1`,
`-p frequency:=0.5`, `--params-file p.yaml`). Change the wave live with ROS parameters `frequency` (Hz) and `amplitude` (rad);
services ~/start, ~/pause, ~/resume, ~/stop (std_srvs/Trigger). Ctrl-C stops cleanly.
"""


def register(sub) -> None:
    p = sub.add_parser("controller", help="run the travelling-wave controller node",
                       description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_config_arg(p)
    p.add_argument("--frequency", type=finite_float, help="override wave.frequency (Hz)")
    p.add_argument("--amplitude", type=finite_float, help="override wave.amplitude (rad)")
    p.add_argument("--ramp-cycles", type=finite_float, help="override wave.ramp_cycles (cycles)")
    p.add_argument("--no-autostart", action="store_true",
                   help="publish a straight body until ~/start is called")
    p.add_argument("--allow-saturation", action="store_true",
                   help="allow a peak joint speed above the servo's rated speed")
    p.add_argument("--wait-for-subscribers", type=int, default=0, metavar="K",
                   help="start the wave only once K subscribers listen (tests, recordings)")
    p.add_argument("--frames", type=int, default=None, metavar="K",
                   help="stop publishing after K frames and exit")
    p.add_argument("--use-sim-time", action="store_true", help="follow /clock")
    p.add_argument("--realtime-priority", type=int, default=0, metavar="P",
                   help="SCHED_FIFO priority 1..99 for the process (frame thread and DDS threads; "
                        "needs CAP_SYS_NICE, e.g. root or `setcap`; 0 = off)")
    p.set_defaults(func=run)


def run(args) -> int:
    import rclpy
    from rclpy.parameter import Parameter

    from controller.safety import check_wave
    from sandswim_core.config import load_config

    cfg = load_config(args.config)
    overrides = {k: v for k, v in (("frequency", args.frequency), ("amplitude", args.amplitude),
                                   ("ramp_cycles", args.ramp_cycles)) if v is not None}
    if overrides:
        cfg = cfg.with_changes(wave=overrides)
    check_wave(cfg.wave, cfg.servo, args.allow_saturation)  # refuse before touching ROS

    from controller.node import ControllerNode
    from sandswim_ros.node_util import init_ros, run_nodes

    # The frame thread must get the GIL back promptly when its deadline comes.
    sys.setswitchinterval(0.0005)
    if args.realtime_priority > 0:
        # Before rclpy.init, so Fast DDS's threads inherit it too: on a loaded machine the frame
        # thread can otherwise wait for a preempted thread holding the GIL or a DDS lock.
        from sandswim_core.realtime import set_realtime

        set_realtime(args.realtime_priority)
    init_ros()
    node = ControllerNode(cfg, autostart=not args.no_autostart,
                          allow_saturation=args.allow_saturation,
                          wait_for_subscribers=args.wait_for_subscribers, max_frames=args.frames,
                          realtime_priority=args.realtime_priority,
                          # only when asked: else `--ros-args -p use_sim_time:=true` decides
                          parameter_overrides=([Parameter("use_sim_time", value=True)]
                                               if args.use_sim_time else None))
    if args.frames is not None:
        try:
            while rclpy.ok() and not node.done.is_set():
                rclpy.spin_once(node, timeout_sec=0.1)
        except KeyboardInterrupt:
            pass
        finally:
            node.destroy_node()
            rclpy.try_shutdown()
        return 0
    run_nodes([node])
    return 0
