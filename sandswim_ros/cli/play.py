"""``sandswim play``: replay an MCAP bag onto live topics."""
from __future__ import annotations

import argparse

from ._common import add_default_dds_arg, finite_float

DESCRIPTION = """\
Republish the messages of IN.mcap with their recorded timing (log-time spacing / --rate) and the
QoS their recorded publishers offered (the transient-local run config stays available to late
subscribers while playing). Messages are sent raw, never decoded.
With --clock the bag time is published on /clock (--clock-hz, default 100 Hz) so nodes started
with use_sim_time follow the replay; a recorded /clock is then not replayed.
"""


def register(sub) -> None:
    p = sub.add_parser("play", help="replay an MCAP bag onto live topics",
                       description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("bag", metavar="IN.mcap", help="bag file to replay")
    p.add_argument("--rate", type=finite_float, default=1.0, metavar="R",
                   help="playback speed factor (0.01-100, default 1 = real time)")
    p.add_argument("--clock", action="store_true", help="publish bag time on /clock")
    p.add_argument("--clock-hz", type=finite_float, default=100.0, metavar="HZ",
                   help="/clock rate with --clock (1-1000 Hz, default 100)")
    p.add_argument("--topics", nargs="+", metavar="TOPIC", default=None,
                   help="replay only these topics (default: all in the bag)")
    p.add_argument("--loop", action="store_true", help="start again at the end (until Ctrl-C)")
    p.add_argument("--start-offset", type=finite_float, default=0.0, metavar="S",
                   help="skip the first S seconds of the bag")
    p.add_argument("--delay", type=finite_float, default=0.0, metavar="S",
                   help="wait S seconds after creating the publishers (discovery) before playing")
    p.add_argument("--wait-for-subscribers", type=finite_float, default=None, metavar="S",
                   help="wait up to S seconds until every topic has a subscriber (so nothing "
                        "is lost at the start)")
    add_default_dds_arg(p)
    p.set_defaults(func=run)


def run(args) -> int:
    import signal
    import threading

    import rclpy

    from sandswim_core.errors import UserError
    from sandswim_ros.bag import BagReader
    from sandswim_ros.bag.play import Player

    if not 0.01 <= args.rate <= 100:
        raise UserError(f"--rate {args.rate}: must be in [0.01, 100]")
    if not 1 <= args.clock_hz <= 1000:
        raise UserError(f"--clock-hz {args.clock_hz}: must be in [1, 1000] Hz")
    reader = BagReader(args.bag)  # damaged file -> one-line error before touching ROS
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    if not args.default_dds:
        from sandswim_ros.bag.dds import apply_large_sample_profile

        apply_large_sample_profile()
    from sandswim_ros.node_util import init_ros

    init_ros()
    node = rclpy.create_node("sandswim_player")
    try:
        player = Player(node, reader, args.topics, clock=args.clock)
        if args.wait_for_subscribers is not None:
            player.wait_for_subscribers(args.wait_for_subscribers, stop)
        if args.delay > 0:
            stop.wait(args.delay)
        print(f"playing {args.bag}: {len(player.topics)} topics, {reader.duration_s:.2f} s "
              f"at rate {args.rate:g}{' (loop)' if args.loop else ''}", flush=True)
        stats = player.play(rate=args.rate, loop=args.loop, clock_hz=args.clock_hz, stop=stop,
                            start_offset_s=args.start_offset)
        if not stop.is_set():
            player.wait_for_acks(2.0)
        print(f"played {stats.messages} messages ({stats.bytes / 1e6:.1f} MB) in "
              f"{stats.wall_s:.2f} s; worst lateness {stats.max_lateness_s * 1e3:.1f} ms")
        player.close()
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        reader.close()
    return 0
