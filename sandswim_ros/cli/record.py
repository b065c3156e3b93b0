"""``sandswim record``: record live topics into a rosbag2-compatible MCAP bag."""
from __future__ import annotations

import argparse

from ._common import add_default_dds_arg, finite_float

DESCRIPTION = """\
Record live ROS 2 topics into OUT.mcap (rosbag2 layout, CONTRACT §4; readable by `ros2 bag` and
the rosbags library). Messages are stored raw (CDR as received) with the QoS their publishers
offer (the transient-local /sandswim/run_config is received even if published before recording
started). Log time = reception time; publish time = header.stamp when the message has one.

Without TOPICS every topic that appears is recorded (except /rosout and /parameter_events);
topics that appear later are picked up within 0.2 s. Ctrl-C (SIGINT) or SIGTERM closes the file
cleanly; if the recorder is killed (SIGKILL, power loss) at most the last chunk
(--chunk-seconds of data) is lost: recover the rest with `sandswim bag repair OUT.mcap`.
"""


def register(sub) -> None:
    p = sub.add_parser("record", help="record live topics into an MCAP bag",
                       description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("out", metavar="OUT.mcap",
                   help="bag file to write (must not exist, see --force); with --max-bag-size "
                        "or --max-bag-duration a rosbag2 directory OUT/ of split files")
    p.add_argument("topics", metavar="TOPICS", nargs="*",
                   help="topics to record (default: all)")
    p.add_argument("--duration", type=finite_float, default=None, metavar="S",
                   help="stop after S seconds (default: until Ctrl-C)")
    p.add_argument("--force", action="store_true",
                   help="overwrite OUT.mcap if it exists (default: refuse, nothing is lost)")
    p.add_argument("--chunk-seconds", type=finite_float, default=0.5, metavar="S",
                   help="close a chunk at least every S seconds, bounding the loss if the "
                        "recorder is killed (0.05-10 s, default 0.5)")
    p.add_argument("--compression", choices=("zstd", "lz4", "none"), default="zstd",
                   help="chunk compression (default zstd; lz4 is faster for camera images)")
    p.add_argument("-b", "--max-bag-size", type=int, default=0, metavar="BYTES",
                   help="split: start a new file once one reaches BYTES on disk (as ros2 bag "
                        "record -b; within one chunk of it); OUT becomes a rosbag2 directory "
                        "(OUT/OUT_0.mcap, ... + metadata.yaml)")
    p.add_argument("-d", "--max-bag-duration", type=finite_float, default=0.0, metavar="S",
                   help="split: start a new file every S seconds of recording (as ros2 bag "
                        "record -d)")
    add_default_dds_arg(p)
    p.set_defaults(func=run)


def run(args) -> int:
    import logging
    import signal
    import threading

    import rclpy

    from sandswim_core.errors import UserError
    from sandswim_ros.bag.record import record

    from pathlib import Path

    split = bool(args.max_bag_size or args.max_bag_duration)
    if args.max_bag_size < 0 or args.max_bag_duration < 0:
        raise UserError("--max-bag-size and --max-bag-duration must be >= 0 (0 = no split)")
    out = Path(args.out)
    if out.exists() and not args.force:
        raise UserError(f"{args.out} exists: choose another name or pass --force to overwrite it")
    if out.exists() and split:
        _remove_bag_dir(out)
    if not 0.05 <= args.chunk_seconds <= 10:
        raise UserError(f"--chunk-seconds {args.chunk_seconds}: must be in [0.05, 10] s")
    if args.duration is not None and args.duration <= 0:
        raise UserError(f"--duration {args.duration}: must be > 0 s")
    log = logging.getLogger("sandswim.record")
    stop = threading.Event()
    def status(stats, elapsed):
        import sys

        print(f"record: {elapsed:.0f} s, {stats.messages} messages ({stats.bytes / 1e6:.1f} MB) "
              f"on {len(stats.topics)} topics", file=sys.stderr, flush=True)

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    if not args.default_dds:
        from sandswim_ros.bag.dds import apply_large_sample_profile

        apply_large_sample_profile()
    from sandswim_ros import readiness
    from sandswim_ros.node_util import init_ros

    def on_start(recorder) -> None:
        print(f"recording to {args.out} "
              f"({'all topics' if not args.topics else ' '.join(args.topics)}); Ctrl-C to stop",
              flush=True)
        readiness.report("waiting", "for the first live message")

        def ready_when_receiving() -> None:
            # ready once messages flow (a live topic matched), not just the latched run config
            from sandswim_ros.topics import RUN_CONFIG

            while not stop.is_set():
                live = [t for t, s in recorder.stats.topics.items()
                        if s.count and t != RUN_CONFIG]
                if live:
                    readiness.report("ready", f"receiving {len(live)} topic(s)")
                    return
                stop.wait(0.05)

        threading.Thread(target=ready_when_receiving, daemon=True).start()

    init_ros()
    try:
        stats = record(args.out, args.topics or None, duration=args.duration, stop=stop,
                       chunk_seconds=args.chunk_seconds, compression=args.compression,
                       on_start=on_start, on_status=status, max_bytes=args.max_bag_size,
                       max_duration_s=args.max_bag_duration)
    finally:
        rclpy.try_shutdown()
    print(f"wrote {args.out}: {stats.messages} messages, {stats.bytes / 1e6:.1f} MB")
    for topic, t in sorted(stats.topics.items()):
        print(f"  {topic} [{t.type_name}]: {t.count}")
    for topic in args.topics:
        name = topic if topic.startswith("/") else "/" + topic
        if name not in stats.topics:
            print(f"  {name}: no publisher seen, not recorded")
    log.info("largest writer backlog: %d messages", stats.queued_max)
    return 0


def _remove_bag_dir(path) -> None:
    """``--force`` over an earlier split bag: remove it, but only if it is one (nothing else)."""
    from sandswim_core.errors import UserError

    if not path.is_dir():
        path.unlink()
        return
    entries = list(path.iterdir())
    if any(not (e.is_file() and (e.suffix == ".mcap" or e.name == "metadata.yaml"))
           for e in entries):
        raise UserError(f"{path} holds more than a bag (.mcap files and metadata.yaml): "
                        "not removed; choose another name")
    for e in entries:
        e.unlink()
