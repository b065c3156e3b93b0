"""``sandswim bridge``: run the servo bridge node (/joint_commands -> serial frames)."""
from __future__ import annotations

import argparse

from ._common import add_config_arg, finite_float

DESCRIPTION = """\
Run the servo bridge: subscribes /joint_commands, sends one frame every 20 ms over the serial
link (docs/serial_protocol.md) repeating the last command as a heartbeat, and publishes
/servo_frames (pulse widths sent, us), /joint_states (the angles those pulses stand for) and
/diagnostics (link up/down, frames/s, CRC errors, last reply age). It survives the serial
device disappearing and reappearing. Point --port at the microcontroller (e.g.
/dev/serial/by-id/...) or at the pty of `sandswim emulate-mcu`.
"""


def register(sub) -> None:
    p = sub.add_parser("bridge", help="run the servo bridge node (serial link to the servos)",
                       description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_config_arg(p)
    p.add_argument("--port", required=True, help="serial device or symlink (reconnects when it reappears)")
    p.add_argument("--baud", type=int, default=115200, help="baud rate (default 115200)")
    p.add_argument("--failsafe", choices=("hold", "neutral", "limp"), default="hold",
                   help="host fail-safe when commands go stale (default hold)")
    p.add_argument("--stale-after", type=finite_float, default=0.1, metavar="S",
                   help="seconds without a command before the fail-safe (0.02-60, default 0.1)")
    p.add_argument("--mcu-failsafe", choices=("hold", "neutral", "limp"), default="neutral",
                   help="the microcontroller's fail-safe when frames stop (default neutral)")
    p.add_argument("--watchdog-ms", type=int, default=100,
                   help="microcontroller watchdog (20-60000 ms, default 100)")
    p.add_argument("--realtime-priority", type=int, default=0, metavar="P",
                   help="SCHED_FIFO priority of the heartbeat thread (needs CAP_SYS_NICE; 0 = off)")
    p.add_argument("--no-joint-states", action="store_true",
                   help="do not publish /joint_states (a simulated robot behind the serial link "
                        "publishes its own; `sandswim run --robot sim` sets this)")
    p.set_defaults(func=run)


def run(args) -> int:
    import rclpy
    from rclpy.exceptions import ParameterException

    from sandswim_core.config import load_config
    from sandswim_core.errors import UserError

    cfg = load_config(args.config)
    from sandswim_ros.node_util import init_ros, run_nodes

    init_ros()
    from servo_bridge.node import ServoBridgeNode

    try:
        node = ServoBridgeNode(cfg, port=args.port, baud=args.baud, failsafe=args.failsafe,
                               stale_after_s=args.stale_after, watchdog_ms=args.watchdog_ms,
                               mcu_failsafe=args.mcu_failsafe,
                               realtime_priority=args.realtime_priority,
                               publish_joint_states=not args.no_joint_states)
    except (ValueError, ParameterException) as exc:  # a parameter out of its declared range
        rclpy.try_shutdown()
        raise UserError(str(exc).splitlines()[0]) from None
    run_nodes([node])
    return 0
