"""``sandswim bag info|repair``: inspect a bag (CONTRACT §7) and recover one whose recorder died."""
from __future__ import annotations

import json
from datetime import datetime, timezone

INFO_HELP = """\
Print a bag's topics, message types, counts and duration (like `ros2 bag info`).
FILE is a rosbag2 MCAP file (or a rosbag2 directory holding one). A damaged, truncated, empty
or non-MCAP file gives a one-line error (exit status 2); a truncated one can be recovered with
`sandswim bag repair`."""

REPAIR_HELP = """\
Recover a bag whose recorder was killed (SIGKILL, power loss) before it wrote the summary:
every completed chunk is kept (sandswim record closes a chunk at least every second, so at most
the last second or so is lost), and the file is rewritten with a proper summary and index.
Without OUT the file is repaired in place and the original is kept as IN.orig."""


def register(sub) -> None:
    p = sub.add_parser("bag", help="inspect (info) or recover (repair) MCAP bags",
                       description="Bag tools for rosbag2-compatible MCAP files (CONTRACT §4).")
    bag_sub = p.add_subparsers(dest="bag_command", metavar="SUBCOMMAND")
    info = bag_sub.add_parser("info", help="topics, types, counts and duration of a bag",
                              description=INFO_HELP)
    info.add_argument("file", metavar="FILE", help="bag file (.mcap)")
    info.add_argument("--json", action="store_true", help="print JSON instead of a table")
    info.set_defaults(func=run_info)
    rep = bag_sub.add_parser("repair", help="recover a bag whose recorder was killed",
                             description=REPAIR_HELP)
    rep.add_argument("src", metavar="IN", help="damaged bag file (.mcap)")
    rep.add_argument("dst", metavar="OUT", nargs="?", default=None,
                     help="repaired file (default: repair IN in place, original kept as IN.orig)")
    rep.add_argument("--force", action="store_true", help="overwrite OUT if it exists")
    rep.set_defaults(func=run_repair)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def _size(n: int) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n} B"


def _stamp(ns: int) -> str:
    if ns > 10**17:  # wall-clock (epoch) times
        return datetime.fromtimestamp(ns / 1e9, tz=timezone.utc).isoformat(timespec="milliseconds")
    return f"{ns / 1e9:.3f} s (sim time)"


def _qos_text(profiles) -> str:
    if not profiles:
        return "-"
    return "; ".join(f"{p['reliability']}, {p['durability']}, depth {p['depth']}" for p in profiles)


def info_dict(reader) -> dict:
    return {
        "file": str(reader.path), "size_bytes": reader.size, "profile": reader.profile,
        "library": reader.library, "messages": reader.message_count, "chunks": reader.chunk_count,
        "start_ns": reader.start_ns, "end_ns": reader.end_ns, "duration_s": reader.duration_s,
        "topics": [{"name": t.name, "type": t.type_name, "count": t.count,
                    "serialization_format": t.encoding, "qos": t.qos}
                   for t in reader.topic_info().values()],
    }


def run_info(args) -> int:
    from sandswim_ros.bag import BagReader

    with BagReader(args.file) as reader:
        d = info_dict(reader)
    if args.json:
        print(json.dumps(d, indent=2))
        return 0
    lines = [
        f"File:        {d['file']}",
        f"Size:        {_size(d['size_bytes'])}",
        f"Storage:     mcap (profile {d['profile'] or '-'}, written by {d['library'] or '-'})",
        f"Duration:    {d['duration_s']:.3f} s",
        f"Start:       {_stamp(d['start_ns'])}" if d["messages"] else "Start:       -",
        f"End:         {_stamp(d['end_ns'])}" if d["messages"] else "End:         -",
        f"Messages:    {d['messages']}  in {d['chunks']} chunks",
        f"Topics:      {len(d['topics'])}",
    ]
    width = max([len(t["name"]) for t in d["topics"]] + [5])
    twidth = max([len(t["type"]) for t in d["topics"]] + [4])
    lines.append(f"  {'topic':<{width}}  {'type':<{twidth}}  {'count':>7}  qos")
    for t in d["topics"]:
        lines.append(f"  {t['name']:<{width}}  {t['type']:<{twidth}}  {t['count']:>7}  "
                     f"{_qos_text(t['qos'])}")
    print("\n".join(lines))
    return 0


def run_repair(args) -> int:
    from sandswim_ros.bag.repair import repair

    from pathlib import Path

    from sandswim_core.errors import UserError

    if args.dst is not None and Path(args.dst).exists() and not args.force:
        raise UserError(f"{args.dst} exists: choose another name or pass --force to overwrite it")
    report = repair(args.src, args.dst)
    state = ("file was complete, nothing lost" if report.complete else
             f"discarded the last {report.lost_bytes} bytes ({report.stop_reason})")
    print(f"repaired {args.src} -> {report.out}: {report.messages} messages from "
          f"{report.chunks} chunks; {state}")
    for topic, n in sorted(report.counts.items()):
        print(f"  {topic}: {n}")
    if report.backup is not None:
        print(f"original kept as {report.backup}")
    return 0
