"""Servo bridge timing over a pseudo-terminal, with the other CPU core(s) loaded.

    .venv/bin/python bench/bridge_timing.py --duration 600 [--json out.json]

Runs the bridge core (ServoBridge + Heartbeat + SerialLink, as the node does) sending a 1 Hz
Eq. 3 wave, commanded from a separate 50 Hz thread as the controller would, to the MCU emulator
in its own process on a pty (the emulator stands for the microcontroller; it time-stamps every
FRAME it accepts). Busy-loop processes load every other core. Prints:

* frame period at the sender (time between heartbeat writes, stamped right after each write) and at the receiver (time between
  FRAME arrivals at the emulator): p50 / p99 / max, and the p99 / max of |period - 20 ms|
  (target: p99 error < 0.5 ms);
* command-to-bytes latency: from ``bridge.command()`` to the write of the FRAME carrying it.
  The heartbeat phase-locks onto the command stream (``--lock-lead-us``, default 3000), so this
  settles near 3 ms; a command delayed past its frame waits one more period (the p99 shows
  how often). ``--lock-lead-us 0`` gives the free-running heartbeat, where it is a constant
  but arbitrary 0..20 ms set by the two clocks' phase.
* frames lost / corrupted on the way (sequence gaps, CRC errors at the emulator);
* the bare pty transport's own jitter (``--floor-s``): a real-time writer and reader with no
  bridge at all. A pty delivers bytes through a kernel worker thread of normal priority, so on a
  heavily loaded machine the receiver side shows milliseconds of jitter that no sender can
  remove; a pipe under the same load stays near 0.1 ms. The floor's own writer is the
  machine's scheduling floor: on a virtual machine the hypervisor takes the CPUs away for the
  "steal" share (printed from /proc/stat), and then no guest priority keeps a 20 ms deadline.

The heartbeat thread and the emulator run SCHED_FIFO (``--realtime-priority``, needs root or
CAP_SYS_NICE), and so does every other thread of the bridge process: a real-time thread that
needs the GIL from a preempted normal thread waits for it (priority inversion).
"""
from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import select
import sys
import threading
import time

import numpy as np

FRAME_NS = 20_000_000


def cpu_steal() -> tuple[int, int]:
    """(steal, total) jiffies of all CPUs from /proc/stat: a virtual machine's CPUs are taken
    away by the hypervisor for the "steal" share, which no priority inside the guest can win
    back (a thread due to run simply does not, for milliseconds)."""
    try:
        with open("/proc/stat") as fh:
            fields = [int(v) for v in fh.readline().split()[1:]]
    except (OSError, ValueError):
        return 0, 0
    return (fields[7] if len(fields) > 7 else 0), sum(fields[:8])


def _steal_fraction(before: tuple[int, int], after: tuple[int, int]) -> float | None:
    total = after[1] - before[1]
    return (after[0] - before[0]) / total if total > 0 else None


def _burn() -> None:  # pragma: no cover - a load generator
    x = 0
    while True:
        x = (x * 1103515245 + 12345) & 0xFFFFFFFF


def _mcu(conn, priority: int) -> None:
    from sandswim_core.config import default_config
    from sandswim_core.realtime import set_realtime
    from servo_bridge.emulator import McuEmulator

    # The emulator stands for dedicated hardware: give it the CPU when bytes arrive, so its
    # arrival stamps measure the link, not this machine's scheduler.
    sys.setswitchinterval(0.0005)
    set_realtime(priority)          # inherited by the emulator thread started below

    emu = McuEmulator(None, default_config())
    emu.core.frame_log = []
    conn.send(emu.path)
    emu.start()
    conn.recv()                        # stop signal
    emu.stop()
    log = emu.core.frame_log
    st = emu.core.status()
    conn.send({"seq": [r[0] for r in log], "t_ns": [r[3] for r in log],
               "crc_errors": st.crc_errors, "framing_errors": st.framing_errors,
               "rejected": st.rejected, "seq_gaps": st.seq_gaps})
    emu.close()


def _raw_reader(fd: int, n_bytes: int, frame_bytes: int, priority: int, conn) -> None:
    """Stamp every arrival; a read holding several writes stamps each with the read's time."""
    from sandswim_core.realtime import set_realtime

    set_realtime(priority)
    ts, got = [], 0
    while got < n_bytes:
        ready, _, _ = select.select([fd], [], [], 2.0)
        if not ready:
            break                                   # the writer is gone: report what came
        data = os.read(fd, 65536)
        now = time.monotonic_ns()
        got += len(data)
        ts += [now] * (len(data) // frame_bytes)
    conn.send(ts)


def transport_floor(seconds: float, priority: int, ctx) -> dict:
    """The pty alone: a real-time writer every 20 ms -> a real-time reader in another process.

    What the pty path itself adds under the same load (its bytes pass through a kernel worker
    thread at normal priority), to tell the bridge's jitter from the transport's.
    """
    import pty
    import tty

    from sandswim_core.realtime import set_realtime

    master, slave = pty.openpty()
    tty.setraw(slave)
    n = max(10, int(seconds * 50))
    parent, child = ctx.Pipe()
    msg = b"\x01" * 23 + b"\x00"
    reader = ctx.Process(target=_raw_reader, args=(master, n * len(msg), len(msg), priority, child),
                         daemon=True)
    reader.start()
    set_realtime(priority)
    steal0 = cpu_steal()
    t0 = time.monotonic_ns() + 100_000_000
    written = np.zeros(n, dtype=np.int64)
    for k in range(n):
        deadline = t0 + k * FRAME_NS
        while deadline - time.monotonic_ns() > 300_000:
            time.sleep(0.0002)
        while time.monotonic_ns() < deadline:
            pass
        os.write(slave, msg)
        written[k] = time.monotonic_ns()
    ts = np.array(parent.recv(), dtype=np.int64)
    reader.join(timeout=5)
    os.close(master)
    os.close(slave)
    return {"writer": _period_stats(written), "receiver": _period_stats(ts),
            "cpu_steal_fraction": _steal_fraction(steal0, cpu_steal())}


def _pct(a: np.ndarray) -> dict:
    if a.size == 0:
        return {"n": 0}
    return {"n": int(a.size), "p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)),
            "max": float(a.max()), "min": float(a.min()), "mean": float(a.mean())}


def _period_stats(t_ns: np.ndarray) -> dict:
    periods_ms = np.diff(np.sort(t_ns)) / 1e6
    err = np.abs(periods_ms - FRAME_NS / 1e6)
    out = {"period_ms": _pct(periods_ms), "abs_error_ms": _pct(err)}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=600.0, help="seconds to run (default 600)")
    ap.add_argument("--load", type=int, default=None,
                    help="busy-loop processes (default: CPU count - 1, at least 1; 0 = none)")
    ap.add_argument("--spin-us", type=int, default=300,
                    help="heartbeat busy-waits this long before each deadline (us), default 300")
    ap.add_argument("--realtime-priority", type=int, default=50, metavar="P",
                    help="SCHED_FIFO priority of the heartbeat thread and the emulator process "
                         "(1..99, needs root/CAP_SYS_NICE; 0 = normal scheduling); default 50")
    ap.add_argument("--lock-lead-us", type=int, default=3000, metavar="US",
                    help="heartbeat phase lock: send each frame this long after its command "
                         "arrived (0 = free-running heartbeat), default 3000")
    ap.add_argument("--floor-s", type=float, default=20.0, metavar="S",
                    help="first measure the bare pty transport for S seconds (0 = skip), default 20")
    ap.add_argument("--json", metavar="FILE", help="also write the figures as JSON")
    args = ap.parse_args(argv)
    if not args.duration > 0:
        ap.error("--duration must be > 0 s")

    from tqdm import tqdm

    from sandswim_core.wave import eq3
    from sandswim_core.config import default_config
    from servo_bridge.bridge import Heartbeat, ServoBridge
    from servo_bridge.calibration import ServoCalibration
    from servo_bridge.cd4017 import layout_from_config
    from servo_bridge.link import SerialLink

    sys.setswitchinterval(0.0005)      # the heartbeat thread gets the GIL back promptly
    ctx = mp.get_context("spawn")
    n_load = max(1, (os.cpu_count() or 2) - 1) if args.load is None else args.load
    burners = [ctx.Process(target=_burn, daemon=True) for _ in range(n_load)]
    for b in burners:
        b.start()
    # fork: the reader must inherit the pty's file descriptor
    floor = (transport_floor(args.floor_s, args.realtime_priority, mp.get_context("fork"))
             if args.floor_s > 0 else None)
    parent, child = ctx.Pipe()
    mcu = ctx.Process(target=_mcu, args=(child, args.realtime_priority), daemon=True)
    mcu.start()
    path = parent.recv()

    cfg = default_config()
    cal = ServoCalibration.from_config(cfg)
    bridge = ServoBridge(cal, layout_from_config(cfg), SerialLink(path), stale_after_s=0.5)
    writes, latencies, lock = [], [], threading.Lock()

    def on_tick(r) -> None:
        if r.sent:
            with lock:
                writes.append(r.sent_ns)
                if r.latency_ns is not None:
                    latencies.append(r.latency_ns)

    stop = threading.Event()

    def commander() -> None:          # the controller's 50 Hz stream, its own clock and phase
        t0 = time.monotonic_ns() + 7_000_000
        k = 0
        while not stop.is_set():
            deadline = t0 + k * FRAME_NS
            delay = (deadline - time.monotonic_ns()) / 1e9
            if delay > 0:
                time.sleep(delay)
            bridge.command(eq3(k * 0.02, 6, 1.0, 1.0, 0.8))
            k += 1

    load_avg = os.getloadavg()
    steal_start = cpu_steal()
    # Every thread of this process that can hold the GIL must be real-time too, or the heartbeat
    # waits for a preempted normal-priority GIL holder (priority inversion): set it on the main
    # thread before the others start, they inherit it.
    from sandswim_core.realtime import set_realtime

    set_realtime(args.realtime_priority - 1 if args.realtime_priority > 1 else 0)
    hb = Heartbeat(bridge, on_tick=on_tick, spin_us=args.spin_us,
                   realtime_priority=args.realtime_priority, lock_lead_us=args.lock_lead_us)
    cmd = threading.Thread(target=commander, daemon=True)
    cmd.start()
    hb.start()
    t_start = time.monotonic()
    with tqdm(total=int(args.duration), unit="s", desc="bridge timing", file=sys.stderr) as bar:
        while (el := time.monotonic() - t_start) < args.duration:
            time.sleep(min(1.0, args.duration - el))
            bar.n = int(time.monotonic() - t_start)
            bar.refresh()
    hb.stop()
    steal = _steal_fraction(steal_start, cpu_steal())
    stop.set()
    parent.send("stop")
    rx = parent.recv()
    mcu.join(timeout=5)
    for b in burners:
        b.terminate()
    bridge.link.close()

    sent = np.array(writes, dtype=np.int64)
    arrive = np.array(rx["t_ns"], dtype=np.int64)
    lat_ms = np.array(latencies, dtype=float) / 1e6
    result = {
        "duration_s": args.duration, "load_processes": n_load,
        "realtime_priority": args.realtime_priority if hb.realtime else 0,
        "lock_lead_us": args.lock_lead_us, "cpu_count": os.cpu_count(),
        "loadavg_at_start": load_avg, "cpu_steal_fraction": steal, "frames_sent": int(sent.size),
        "frames_received": int(arrive.size), "heartbeat_overruns": hb.overruns,
        "sender": _period_stats(sent), "receiver": _period_stats(arrive),
        "command_to_bytes_ms": _pct(lat_ms), "pty_transport_floor": floor,
        "link_errors": {k: rx[k] for k in ("crc_errors", "framing_errors", "rejected", "seq_gaps")},
    }
    s, r = result["sender"], result["receiver"]
    print(f"bridge timing over a pty, {args.duration:g} s, {n_load} busy process(es), "
          f"heartbeat {'SCHED_FIFO ' + str(args.realtime_priority) if hb.realtime else 'normal priority'}, "
          f"{os.cpu_count()} CPUs, load average at start {load_avg[0]:.2f}, "
          f"CPU steal {'n/a' if steal is None else f'{100 * steal:.1f} %'} (hypervisor)")
    print(f"frames sent {sent.size}, received {arrive.size}, heartbeat overruns {hb.overruns}, "
          f"link errors {result['link_errors']}")
    for name, st in (("sender  ", s), ("receiver", r)):
        p, e = st["period_ms"], st["abs_error_ms"]
        print(f"{name} period ms: p50 {p['p50']:.3f}  p99 {p['p99']:.3f}  max {p['max']:.3f}  "
              f"min {p['min']:.3f} | |error| p99 {e['p99']:.3f}  max {e['max']:.3f}")
    c = result["command_to_bytes_ms"]
    print(f"command-to-bytes latency ms: p50 {c['p50']:.3f}  p99 {c['p99']:.3f}  max {c['max']:.3f}")
    if floor is not None:
        w, e = floor["writer"]["abs_error_ms"], floor["receiver"]["abs_error_ms"]
        fs = floor["cpu_steal_fraction"]
        print(f"bare pty transport (real-time C-speed writer -> reader, {args.floor_s:g} s, same load, "
              f"CPU steal {'n/a' if fs is None else f'{100 * fs:.1f} %'}): |period error| writer "
              f"p99 {w['p99']:.3f} max {w['max']:.3f} ms, reader p99 {e['p99']:.3f} max {e['max']:.3f} ms")
    ok_s = s["abs_error_ms"]["p99"] < 0.5
    ok_r = r["abs_error_ms"]["p99"] < 0.5
    print(f"target p99 period error < 0.5 ms: sender (bridge writes) "
          f"{'met' if ok_s else 'NOT met'}, receiver (after the pty) {'met' if ok_r else 'NOT met'}")
    result["target_met"] = {"sender": ok_s, "receiver": ok_r}
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(result, fh, indent=2)
    return 0 if ok_s else 1


if __name__ == "__main__":
    sys.exit(main())
