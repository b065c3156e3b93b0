"""``sandswim emulate-mcu``: the servo microcontroller, emulated on a pseudo-terminal."""
from __future__ import annotations

import argparse
import json
import sys
import time

from ._common import add_config_arg, finite_float

DESCRIPTION = """\
Emulate the servo microcontroller of docs/serial_protocol.md on a pseudo-terminal: it decodes
the host's byte stream exactly as the firmware must (COBS, CRC-16, sequence numbers, CONFIG,
watchdog with hold/neutral/limp), produces the CD4017 clock/reset timing every 20 ms and answers
with STATUS. Point the servo bridge at the printed pty path (or at --link, a symlink that stays
valid). The first line on stdout is the pty path.

Once a second a status line goes to stderr (frames accepted, CRC errors, watchdog state, the
last pulses); with --jsonl every output period is printed as one JSON line on stdout
(t_ns, pulses_us, clock_edges_us, reset_us, watchdog, reason).
"""


def register(sub) -> None:
    p = sub.add_parser("emulate-mcu", help="emulate the servo microcontroller on a pty",
                       description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_config_arg(p)
    p.add_argument("--link", metavar="PATH", default=None,
                   help="also create a symlink PATH -> the pty (like a udev by-id name)")
    p.add_argument("--duration", type=finite_float, default=None, metavar="S",
                   help="stop after S seconds (default: run until Ctrl-C)")
    p.add_argument("--jsonl", action="store_true",
                   help="print every 20 ms output period as a JSON line on stdout")
    p.add_argument("--quiet", action="store_true", help="no status lines on stderr")
    p.set_defaults(func=run)


def run(args) -> int:
    from servo_bridge.emulator import McuEmulator
    from sandswim_core.config import load_config
    from sandswim_core.errors import UserError

    cfg = load_config(args.config)
    if args.duration is not None and args.duration <= 0:
        raise UserError(f"--duration = {args.duration}: must be > 0 s")

    def on_output(out) -> None:
        if not args.jsonl:
            return
        rec = {"t_ns": out.t_ns, "period": out.index, "pulses_us": list(out.pulses_us or []),
               "watchdog": out.watchdog.name, "reason": out.reason}
        if out.schedule is not None:
            d = out.schedule.to_json_dict()
            rec.update(clock_edges_us=d["clock_edges_us"], reset_us=d["reset_us"])
        print(json.dumps(rec), flush=True)

    import signal
    import threading

    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda signum, frame: stop.set())   # clean exit, link removed
    emu = McuEmulator(None, cfg, on_output=on_output, link_path=args.link)
    print(emu.path, flush=True)
    if args.link:
        print(f"sandswim emulate-mcu: {args.link} -> {emu.path}", file=sys.stderr, flush=True)
    emu.start()
    t_end = None if args.duration is None else time.monotonic() + args.duration
    try:
        while (t_end is None or time.monotonic() < t_end) and not stop.is_set():
            stop.wait(min(1.0, max(0.0, (t_end or float("inf")) - time.monotonic())))
            if not args.quiet:
                st = emu.core.status()
                last = emu.core.latest_frame
                print(f"emulate-mcu: frames_ok={st.frames_ok} crc_errors={st.crc_errors} "
                      f"framing_errors={st.framing_errors} rejected={st.rejected} "
                      f"seq_gaps={st.seq_gaps} watchdog={st.watchdog.name} "
                      f"pulses_us={list(last.pulses_us) if last and not last.limp else 'none'}",
                      file=sys.stderr, flush=True)
    finally:
        emu.close()
    return 0
