"""Build the servo-bridge firmware, run it in simavr with the harness, decode what came out.

The harness (servo_bridge/firmware/hil/hil.c) takes the host's writes as ``(t_us, bytes)`` and
records every change of the CD4017 clock/reset pins and every UART byte with its CPU cycle
(62.5 ns at 16 MHz). :func:`counter_pulses` replays the pin changes through a model of a CD4017
(rising CLOCK advances Q0 -> Q1 -> ..., RESET high forces Q0 and blocks the clock), so the pulse
widths come from what a real counter would output, not from the firmware's own idea of it.
"""
from __future__ import annotations

import csv
import shutil
import subprocess
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

from servo_bridge import protocol as P

REPO = Path(__file__).resolve().parents[2]
FW_DIR = REPO / "servo_bridge" / "firmware"
F_CPU = 16_000_000
CYCLES_PER_US = F_CPU // 1_000_000
#: Timer wrap (where the firmware latches the newest FRAME and checks the watchdog) precedes
#: clock edge 0 by this much (START_US in servo_bridge/firmware/src/board.h).
LATCH_BEFORE_EDGE0_US = 100

#: (what is needed, how to check, the Debian package that provides it)
TOOLS = [
    ("avr-gcc", lambda: shutil.which("avr-gcc"), "gcc-avr"),
    ("avr-objcopy", lambda: shutil.which("avr-objcopy"), "binutils-avr"),
    ("avr-libc headers (util/crc16.h)",
     lambda: any(Path(p).exists() for p in ("/usr/lib/avr/include/util/crc16.h",
                                            "/usr/avr/include/util/crc16.h")), "avr-libc"),
    ("simavr headers (simavr/sim_avr.h)", lambda: Path("/usr/include/simavr/sim_avr.h").exists(),
     "libsimavr-dev"),
    ("libelf headers (libelf.h)", lambda: Path("/usr/include/libelf.h").exists(), "libelf-dev"),
    ("a C compiler (cc)", lambda: shutil.which("cc"), "gcc"),
    ("make", lambda: shutil.which("make"), "make"),
]


def missing_tools() -> list[str]:
    """Human-readable names of the missing build tools, with their Debian packages."""
    return [f"{name} (Debian package {pkg})" for name, ok, pkg in TOOLS if not ok()]


#: Arduino pins of each counter's CLOCK and RESET line (servo_bridge/firmware/src/board.h)
CLOCK_PINS = ("D9", "D6", "D4", "D8")
RESET_PINS = ("D10", "D7", "D5", "D11")
#: Direct build: servo j (0-based) on D(4 + j)
DIRECT_PINS = tuple(f"D{4 + j}" for j in range(8))


@dataclass(frozen=True)
class Build:
    elf: Path
    hil: Path
    elf_direct: Path | None = None

    def direct(self) -> "Build":
        """The same harness with the one-pin-per-servo firmware."""
        return Build(self.elf_direct, self.hil)


def build(build_dir: Path) -> Build:
    """``make -C servo_bridge/firmware BUILD=build_dir all direct hil``; raises with make's output."""
    res = subprocess.run(["make", "-C", str(FW_DIR), f"BUILD={build_dir}", "all", "direct", "hil"],
                         capture_output=True, text=True)
    if res.returncode != 0:
        raise RuntimeError(f"firmware build failed:\n{res.stdout}\n{res.stderr}")
    return Build(build_dir / "servo_bridge.elf", build_dir / "hil",
                 build_dir / "servo_bridge_direct.elf")


@dataclass
class HilRun:
    """What the simulated MCU did: pin changes and UART bytes, by CPU cycle."""

    pins: dict[str, list[tuple[int, int]]]       # signal -> [(cycle, level)], in time order
    tx: list[tuple[int, int]]                    # bytes the MCU sent
    rx: list[tuple[int, int]]                    # bytes the MCU was given
    summary: str
    statuses: list[tuple[int, P.StatusMsg]] = field(default_factory=list)


def _read_pairs(path: Path) -> list[tuple[int, int]]:
    with open(path) as f:
        rows = csv.reader(f)
        next(rows)
        return [(int(a), int(b)) for a, b in rows]


def run(b: Build, writes: Sequence[tuple[float, bytes]], ms: float, workdir: Path,
        timeout_s: float = 120) -> HilRun:
    """Run the firmware for ``ms`` simulated milliseconds, the host writing ``writes``."""
    workdir.mkdir(parents=True, exist_ok=True)
    sched = workdir / "schedule.txt"
    with open(sched, "w") as f:
        f.write("# t_us bytes (host writes onto the serial line)\n")
        for t_us, data in writes:
            if data:
                f.write(f"{t_us:.3f} {bytes(data).hex()}\n")
    pins_csv, tx_csv, rx_csv = workdir / "pins.csv", workdir / "tx.csv", workdir / "rx.csv"
    res = subprocess.run([str(b.hil), str(b.elf), "--schedule", str(sched), "--ms", str(ms),
                          "--pins", str(pins_csv), "--tx", str(tx_csv), "--rx", str(rx_csv)],
                         capture_output=True, text=True, timeout=timeout_s)
    if res.returncode != 0:
        raise RuntimeError(f"hil failed ({res.returncode}):\n{res.stdout}\n{res.stderr}")
    pins: dict[str, list[tuple[int, int]]] = {}
    with open(pins_csv) as f:
        rows = csv.reader(f)
        next(rows)
        for cyc, sig, val in rows:
            pins.setdefault(sig, []).append((int(cyc), int(val)))
    for c in range(4):                      # aliases: CLK0/RST0 = counter 0's lines, ...
        pins[f"CLK{c}"] = pins.get(CLOCK_PINS[c], [])
        pins[f"RST{c}"] = pins.get(RESET_PINS[c], [])
    tx = _read_pairs(tx_csv)
    out = HilRun(pins, tx, _read_pairs(rx_csv), res.stdout.strip().splitlines()[-1])
    out.statuses = decode_statuses(tx)
    return out


def decode_statuses(tx: Sequence[tuple[int, int]]) -> list[tuple[int, P.StatusMsg]]:
    """STATUS packets in the MCU's output, each with the cycle of its final delimiter."""
    dec = P.StreamDecoder()
    out = []
    for cyc, byte in tx:
        for pkt in dec.feed(bytes([byte])):
            msg = P.parse_message(pkt)
            assert isinstance(msg, P.StatusMsg), msg
            out.append((cyc, msg))
    assert dec.crc_errors == 0 and dec.framing_errors == 0 and dec.overflows == 0
    return out


@dataclass(frozen=True)
class Period:
    """One output period of one counter: channel 1 starts at ``start``; widths in cycles."""

    start: int
    widths: tuple[int, ...]
    ends: tuple[int, ...]


def counter_pulses(run_: HilRun, counter: int = 0) -> list[Period]:
    """Replay CLK/RST of one counter through a CD4017 model; group Q1..Qk into periods.

    Q0 is idle; a period is the run of outputs Q1, Q2, ... that follows a rising clock out of
    Q0 and ends with the reset (or a further clock into an unconnected output).
    """
    events = [(c, 0, v) for c, v in run_.pins.get(f"CLK{counter}", [])]
    events += [(c, 1, v) for c, v in run_.pins.get(f"RST{counter}", [])]
    events.sort(key=lambda e: (e[0], e[1]))
    clk, rst, q, since = 0, 1, 0, 0
    periods: list[Period] = []
    cur: list[tuple[int, int]] = []              # (start, end) of Q1.. in this period
    start = None

    def close(at: int):
        nonlocal cur, start
        if q >= 1:
            cur.append((since, at))

    def flush():
        nonlocal cur, start
        if cur:
            periods.append(Period(cur[0][0], tuple(e - s for s, e in cur), tuple(e for _, e in cur)))
        cur, start = [], None

    for cyc, kind, v in events:
        if kind == 1:
            if v and not rst:
                close(cyc)
                q = 0
                flush()
            rst = v
        else:
            if v and not clk and not rst:
                close(cyc)
                q = (q + 1) % 10
                since = cyc
                if q == 1:
                    flush()
                    start = cyc
            clk = v
    return periods


def high_pulses(run_: HilRun, signal: str) -> list[tuple[int, int]]:
    """(rise, fall) cycles of every high pulse on one pin."""
    out, rise = [], None
    for cyc, v in run_.pins.get(signal, []):
        if v and rise is None:
            rise = cyc
        elif not v and rise is not None:
            out.append((rise, cyc))
            rise = None
    return out


def us(cycles: float) -> float:
    return cycles / CYCLES_PER_US


def frame_end_cycles(run_: HilRun) -> list[int]:
    """Cycle at which each 0x00 delimiter was handed to the MCU (packet boundaries)."""
    return [c for c, b in run_.rx if b == 0]
