"""The ``sandswim`` command line.

Each subcommand lives in its own module in this package and is discovered automatically: a
module defines ``register(subparsers)`` which adds its parser(s) and sets ``func`` (a callable
taking the parsed ``args`` and returning an exit status). Modules import heavy dependencies
(rclpy, numba, OpenCV) inside ``func`` so that ``sandswim --help`` stays fast.

Every command accepts the standard ROS arguments after ``--ros-args`` (remaps ``-r``, ``-p``,
``--params-file``; e.g. ``sandswim controller --ros-args -r __ns:=/robot1 -p frequency:=0.5``):
they are split off before argparse sees the command line and passed to ``rclpy.init``.

Bad input raises :class:`sandswim_core.errors.UserError`; it is printed as one line
``sandswim: error: ...`` with exit status 2, never as a traceback.
"""
from __future__ import annotations

import argparse
import importlib
import logging
import pkgutil
import sys

from sandswim_core.errors import UserError

DESCRIPTION = """\
sandswim: drive, simulate, track and diagnose an undulatory sand-swimming robot.

A 7-segment servo robot swims 4 cm deep in 6 mm plastic particles using the travelling wave
beta(i,t) = beta0*sin(2*pi*xi*i/N - 2*pi*f*t). The same ROS 2 topics carry the physical robot
(serial servo bridge) and the simulated one (RFT or DEM physics).
"""

EPILOG = """\
Run `sandswim COMMAND --help` for each command's options, units and ranges.
Configuration: every command that takes --config reads the YAML schema of CONTRACT §5
(`sandswim config --show-default` prints it).
"""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="sandswim", description=DESCRIPTION, epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("-v", "--verbose", action="count", default=0,
                        help="more log output (-vv for debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"{__name__}.{info.name}")
        register = getattr(module, "register", None)
        if register is not None:
            register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    from sandswim_ros import node_util

    parser = build_parser()
    own, node_util.ROS_ARGS[:] = node_util.split_ros_args(
        list(sys.argv[1:] if argv is None else argv))
    args = parser.parse_args(own)
    logging.basicConfig(
        level=[logging.WARNING, logging.INFO, logging.DEBUG][min(args.verbose, 2)],
        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        status = args.func(args)
    except UserError as exc:
        print(f"sandswim: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("sandswim: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `sandswim wave --csv | head`
        return 0
    return int(status or 0)


if __name__ == "__main__":
    sys.exit(main())
