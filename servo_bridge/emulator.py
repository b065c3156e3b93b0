"""Microcontroller emulator: the firmware of docs/serial_protocol.md, in Python, on a pty.

:class:`McuCore` is the firmware's state machine with time passed in (no I/O, no threads):
``receive(bytes, t_ns)`` decodes the stream exactly as the firmware must (COBS, CRC, version,
length, content checks against the CONFIG) and returns the STATUS replies to send;
``period(t_ns)`` runs the start of one 20 ms output period (watchdog check, latch the newest
FRAME, build the CD4017 schedule) and reports it.

:class:`McuEmulator` runs a core on a pseudo-terminal (``pty.openpty`` in raw mode) with one
thread: it reads the host's bytes as they come and starts an output period every 20 ms on the
monotonic clock. Each period with pulses hands the joint targets (rad, from the inverse
calibration of the pulses actually produced) to ``on_targets(angles_rad, t_ns)``: the
hardware-in-the-loop path the simulated robot uses. ``unplug()``/``replug()`` close and recreate
the pty (as pulling and plugging a USB cable); ``link_path`` is a symlink that always points to
the current pty, like a udev by-id name, so the host can reconnect to the same path.
"""
from __future__ import annotations

import logging
import os
import pty
import select
import threading
import time
import tty
from dataclasses import dataclass
from typing import Callable

import numpy as np

from . import protocol as P
from .calibration import ServoCalibration
from .cd4017 import CounterLayout, FrameSchedule, frame_violation, schedule_frame
from sandswim_core.constants import FRAME_PERIOD_NS
from sandswim_core.realtime import DeadlineLoop, Overrun

from .worker import Worker

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class OutputFrame:
    """What the counters produced in one output period."""

    t_ns: int                          # period start
    index: int                         # period number since start
    pulses_us: tuple[int, ...] | None  # None: no pulses (limp, waiting, unconfigured)
    schedule: FrameSchedule | None
    watchdog: P.Watchdog
    reason: str                        # "frame" | "limp" | "waiting" | "hold" | "neutral" | "unconfigured"


class McuCore:
    """The firmware's behaviour, time injected (``t_ns``: any monotonic nanosecond clock)."""

    def __init__(self, boot_ns: int = 0):
        self.decoder = P.StreamDecoder()
        self.config: P.ConfigMsg | None = None
        self.layout: CounterLayout | None = None
        self.watchdog = P.Watchdog.WAITING
        self.boot_ns = boot_ns
        self._seq_out = P.SeqCounter()
        self._last_seq: int | None = None
        self._ack_seq = 0
        self._latest: P.FrameMsg | None = None        # newest accepted FRAME
        self._held: tuple[int, ...] | None = None     # newest accepted FRAME without LIMP
        self._last_frame_ns: int | None = None
        self._output = False
        self.frames_ok = 0
        self.rejected = 0
        self.seq_gaps = 0
        self.output_frames = 0
        self.periods = 0
        self._now = boot_ns
        #: Set to a list to record every accepted FRAME as (seq, pulses_us, limp, t_ns).
        self.frame_log: list | None = None

    @property
    def latest_frame(self) -> P.FrameMsg | None:
        """The newest accepted FRAME (None before the first one)."""
        return self._latest

    # -- receiving -------------------------------------------------------------------------
    def receive(self, data: bytes, t_ns: int) -> bytes:
        """Process bytes from the host; return the bytes to send back (STATUS replies)."""
        self._now = t_ns
        out = bytearray()
        for pkt in self.decoder.feed(data):
            self._ack_seq = pkt.seq
            self._handle(pkt, t_ns)
            out += self.status_bytes()
        return bytes(out)

    def _handle(self, pkt: P.Packet, t_ns: int) -> None:
        try:
            msg = P.parse_message(pkt)
        except P.ProtocolError as exc:
            log.debug("rejected packet seq %d: %s", pkt.seq, exc)
            self.rejected += 1
            return
        if isinstance(msg, P.ConfigMsg):
            self._configure(msg)
        elif isinstance(msg, P.FrameMsg):
            self._frame(msg, pkt.seq, t_ns)
        elif isinstance(msg, P.PingMsg):
            pass
        else:  # a STATUS sent to the MCU: not a host message
            self.rejected += 1

    def _configure(self, cfg: P.ConfigMsg) -> None:
        layout = CounterLayout(cfg.counter_channels, cfg.max_us, cfg.gap_us, cfg.frame_us)
        if (not 0 < cfg.gap_us < cfg.frame_us or cfg.max_us >= cfg.frame_us
                or any(p < cfg.min_us or p > cfg.max_us for p in cfg.neutral_us)
                or frame_violation(cfg.neutral_us, layout) is not None):
            self.rejected += 1
            return
        self.config = cfg
        self.layout = layout
        self.watchdog = P.Watchdog.WAITING
        self._latest = self._held = None
        self._last_frame_ns = None
        self._last_seq = None          # the next FRAME is not a sequence gap

    def _frame(self, msg: P.FrameMsg, seq: int, t_ns: int) -> None:
        cfg = self.config
        if cfg is None or len(msg.pulses_us) != cfg.n_channels:
            self.rejected += 1
            return
        if not msg.limp:
            if any(p < cfg.min_us or p > cfg.max_us for p in msg.pulses_us) or \
                    frame_violation(msg.pulses_us, self.layout) is not None:
                self.rejected += 1
                return
            self._held = tuple(msg.pulses_us)
        self.seq_gaps += P.seq_gap(self._last_seq, seq)
        self._last_seq = seq
        self._latest = msg
        self._last_frame_ns = t_ns
        self.watchdog = P.Watchdog.OK
        self.frames_ok += 1
        if self.frame_log is not None:
            self.frame_log.append((seq, tuple(msg.pulses_us), msg.limp, t_ns))

    # -- output periods --------------------------------------------------------------------
    def period(self, t_ns: int) -> tuple[OutputFrame, bytes]:
        """Start an output period at ``t_ns``: returns what it outputs, and any STATUS to send."""
        self._now = t_ns
        send = b""
        cfg = self.config
        if (self.watchdog == P.Watchdog.OK and cfg is not None
                and t_ns - self._last_frame_ns > cfg.watchdog_ms * 1_000_000):
            self.watchdog = P.Watchdog.TRIPPED
            log.warning("watchdog tripped: no frame for %d ms, fail-safe %s",
                        (t_ns - self._last_frame_ns) // 1_000_000, cfg.failsafe.name)
            send = b"pending"
        pulses, reason = self._select_output()
        self._output = pulses is not None
        sched = schedule_frame(pulses, self.layout) if pulses is not None else None
        if pulses is not None:
            self.output_frames += 1
        out = OutputFrame(t_ns, self.periods, pulses, sched, self.watchdog, reason)
        self.periods += 1
        if send:
            send = self.status_bytes()     # after the output decision: reports the new state
        return out, send

    def _select_output(self) -> tuple[tuple[int, ...] | None, str]:
        cfg = self.config
        if cfg is None:
            return None, "unconfigured"
        if self.watchdog == P.Watchdog.WAITING:
            return None, "waiting"
        if self.watchdog == P.Watchdog.OK:
            if self._latest.limp:
                return None, "limp"
            return tuple(self._latest.pulses_us), "frame"
        if cfg.failsafe == P.Failsafe.HOLD:
            return self._held, "hold"
        if cfg.failsafe == P.Failsafe.NEUTRAL:
            return tuple(cfg.neutral_us), "neutral"
        return None, "limp"

    # -- status ----------------------------------------------------------------------------
    def status(self) -> P.StatusMsg:
        d = self.decoder
        flags = ((P.STATUS_FLAG_CONFIGURED if self.config is not None else 0)
                 | (P.STATUS_FLAG_OUTPUT if self._output else 0)
                 | (P.STATUS_FLAG_LAST_LIMP if self._latest is not None and self._latest.limp else 0))
        return P.StatusMsg(
            ack_seq=self._ack_seq, frames_ok=self.frames_ok, crc_errors=d.crc_errors,
            framing_errors=d.framing_errors + d.overflows, rejected=self.rejected,
            seq_gaps=self.seq_gaps, output_frames=self.output_frames,
            uptime_ms=max(0, (self._now - self.boot_ns) // 1_000_000), watchdog=self.watchdog,
            failsafe=self.config.failsafe if self.config is not None else P.Failsafe.LIMP,
            flags=flags)

    def status_bytes(self) -> bytes:
        return P.encode_message(self.status(), self._seq_out.next())


TargetsCallback = Callable[[np.ndarray, int], None]
OutputCallback = Callable[[OutputFrame], None]


def _as_calibration(cal) -> ServoCalibration | None:
    if cal is None or isinstance(cal, ServoCalibration):
        return cal
    if hasattr(cal, "servo"):                       # a RunConfig
        return ServoCalibration.from_config(cal)
    return ServoCalibration(cal)                    # a sequence of Calibration


class McuEmulator:
    """The emulated microcontroller on a pty (or any fd), or fed in-process with :meth:`feed`.

    ``McuEmulator(None, cal)`` creates a pty pair; the host opens :attr:`path` (or
    :attr:`link_path` when given, a symlink kept pointing at the current pty). ``fd_or_path``
    may also be an open file descriptor or a device path to use instead. ``calibration``
    (ServoCalibration, RunConfig or list of Calibration) maps output pulses back to joint angles
    for ``on_targets(angles_rad, t_ns)``; ``on_output(OutputFrame)`` sees every period.
    """

    def __init__(self, fd_or_path: int | str | None = None, calibration=None,
                 on_targets: TargetsCallback | None = None,
                 on_output: OutputCallback | None = None, link_path: str | None = None,
                 clock: Callable[[], int] = time.monotonic_ns, frame_ns: int = FRAME_PERIOD_NS):
        self.calibration = _as_calibration(calibration)
        self.on_targets = on_targets
        self.on_output = on_output
        self.link_path = link_path
        self.clock = clock
        self.frame_ns = int(frame_ns)
        self.core = McuCore(boot_ns=clock())
        self._lock = threading.RLock()
        self._worker = Worker(self.run, "mcu-emulator")
        self._stop = self._worker.stopping
        self._fd: int | None = None
        self._slave_fd: int | None = None
        self.path: str | None = None
        self.outputs_seen = 0
        self.bytes_in = 0
        self.frame_loop: DeadlineLoop | None = None
        self._own_pty = fd_or_path is None
        self._open(fd_or_path)

    # -- device ----------------------------------------------------------------------------
    def _open(self, fd_or_path) -> None:
        if fd_or_path is None:
            master, slave = pty.openpty()
            tty.setraw(slave)               # the slave's line discipline: raw bytes both ways
            os.set_blocking(master, False)
            self._fd, self._slave_fd = master, slave   # keep the slave open: no EIO on master
            self.path = os.ttyname(slave)
        elif isinstance(fd_or_path, int):
            self._fd = fd_or_path
            os.set_blocking(self._fd, False)
        else:
            self._fd = os.open(fd_or_path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
            if os.isatty(self._fd):
                tty.setraw(self._fd)
            self.path = fd_or_path
        if self.link_path and self.path:
            tmp = f"{self.link_path}.tmp{os.getpid()}"
            try:
                os.unlink(tmp)
            except FileNotFoundError:
                pass
            os.symlink(self.path, tmp)
            os.replace(tmp, self.link_path)       # atomic: the host never sees a missing link

    @property
    def plugged(self) -> bool:
        return self._fd is not None

    def unplug(self) -> None:
        """Close the pty, as pulling the USB cable: the host's reads fail with EIO.

        The emulated MCU keeps running (it is powered separately), so its watchdog trips.
        """
        with self._lock:
            for fd in (self._fd, self._slave_fd):
                if fd is not None:
                    try:
                        os.close(fd)
                    except OSError:
                        pass
            self._fd = self._slave_fd = None
            if self.link_path:
                try:
                    os.unlink(self.link_path)
                except FileNotFoundError:
                    pass

    def replug(self) -> str:
        """Create a fresh pty (and repoint ``link_path``); returns the new pty path."""
        with self._lock:
            if self._fd is None:
                if not self._own_pty:
                    raise RuntimeError("replug() needs an emulator that created its own pty")
                self._open(None)
                self.core.decoder.reset()
            return self.path

    # -- in-process use --------------------------------------------------------------------
    def feed(self, data: bytes, t_ns: int | None = None) -> bytes:
        """Process host bytes; return the reply bytes (also written to the pty if open)."""
        with self._lock:
            t = self.clock() if t_ns is None else t_ns
            self.bytes_in += len(data)
            reply = self.core.receive(data, t)
            self._write(reply)
            return reply

    def tick(self, t_ns: int | None = None) -> OutputFrame:
        """Run one output period now (or at ``t_ns``) and deliver it to the callbacks."""
        with self._lock:
            t = self.clock() if t_ns is None else t_ns
            out, send = self.core.period(t)
            self._write(send)
        self._deliver(out)
        return out

    def _deliver(self, out: OutputFrame) -> None:
        self.outputs_seen += 1
        if self.on_output is not None:
            self.on_output(out)
        if out.pulses_us is not None and self.on_targets is not None and self.calibration:
            self.on_targets(self.calibration.angles(out.pulses_us), out.t_ns)

    def _write(self, data: bytes) -> None:
        if not data or self._fd is None:
            return
        try:
            os.write(self._fd, data)
        except (BlockingIOError, OSError):
            pass   # host not reading (buffer full) or gone: a UART would drop the bytes too

    # -- the loop --------------------------------------------------------------------------
    def start(self) -> "McuEmulator":
        """Run the emulator in a background thread (reads the pty, periods every 20 ms)."""
        self._worker.start()
        return self

    def stop(self) -> None:
        self._worker.stop()

    def close(self) -> None:
        self.stop()
        self.unplug()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def run(self, duration_s: float | None = None) -> None:
        """Read host bytes and run output periods until :meth:`stop` (or ``duration_s``).

        Periods start on the frame clock; a period whose deadline passed while the process was
        suspended is skipped, as the firmware's timer interrupt would not queue it either.
        """
        loop = DeadlineLoop(self.frame_ns, Overrun.SKIP, spin_ns=0, clock=self.clock,
                            idle=self._serve_input)
        loop.start()
        self.frame_loop = loop
        end = None if duration_s is None else loop.t0_ns + int(duration_s * 1e9)
        for k in loop.periods(self._stop):
            if end is not None and self.clock() >= end:
                return
            # The firmware receives by interrupt: bytes that came while this process was not
            # running arrived before the period starts, so they count for its watchdog check.
            while self._serve_input(0.0):
                pass
            try:
                self.tick(loop.deadline(k))
            except Exception:  # a callback's error must not stop the emulated MCU
                log.exception("emulator period failed")

    @property
    def overruns(self) -> int:
        """Output periods skipped because the loop woke up over a period late."""
        return self.frame_loop.overruns if self.frame_loop is not None else 0

    def _serve_input(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` (at most 5 ms) for host bytes and process what came; True
        if bytes came."""
        fd = self._fd
        if fd is None:
            if timeout_s > 0:
                time.sleep(min(timeout_s, 0.005))
            return False
        try:
            ready, _, _ = select.select([fd], [], [], min(timeout_s, 0.005))
        except (OSError, ValueError):
            return False                       # fd closed under us by unplug()
        if not ready:
            return False
        try:
            data = os.read(fd, 4096)
        except BlockingIOError:
            return False
        except OSError:
            # EIO: nobody has the slave open (cannot happen while we hold it) or the fd was
            # closed by unplug(): wait for replug.
            time.sleep(0.002)
            return False
        if data:
            try:
                self.feed(data, self.clock())
            except Exception:  # pragma: no cover - the core never raises on input
                log.exception("emulator receive failed")
        return bool(data)


class EmulatorProcess:
    """A :class:`McuEmulator` on its own pty in a child process, its joint targets sent back.

    The emulated microcontroller keeps its 20 ms output periods only if nothing can hold it up;
    in the simulator's process it shares the interpreter lock with the physics and the camera
    renderer, and on a two-core machine a long kernel call or an image publish delayed it past
    its own watchdog. In a process of its own (higher priority where permitted) it runs like the
    separate chip it stands for. ``on_targets(angles_rad, t_ns)`` is called in this process (a
    reader thread) with the monotonic time of the output period (the clock is system-wide).
    """

    def __init__(self, calibration: ServoCalibration, on_targets: TargetsCallback,
                 link_path: str, nice: int = -5, start_timeout_s: float = 30.0):
        import multiprocessing as mp

        ctx = mp.get_context("spawn")      # never fork a process that runs DDS threads
        self._conn, child = ctx.Pipe(duplex=True)
        self._proc = ctx.Process(target=_emulator_child,
                                 args=(child, list(calibration.calibrations), link_path, nice),
                                 name="mcu-emulator", daemon=True)
        self._proc.start()
        child.close()
        if not self._conn.poll(start_timeout_s):
            self.close()
            raise RuntimeError("the microcontroller emulator process did not start")
        kind, self.path = self._conn.recv()
        self.link_path = link_path
        self.on_targets = on_targets
        self._reader = threading.Thread(target=self._read, name="mcu-emulator-targets",
                                        daemon=True)
        self._reader.start()

    def _read(self) -> None:
        while True:
            try:
                msg = self._conn.recv()
            except (EOFError, OSError):
                return
            if msg[0] == "targets":
                try:
                    self.on_targets(np.asarray(msg[1], dtype=float), msg[2])
                except Exception:  # the receiver's error must not end the link
                    log.exception("emulator targets callback failed")

    def close(self) -> None:
        try:
            self._conn.send(("stop", None))
        except (OSError, ValueError):
            pass
        self._proc.join(timeout=3.0)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(timeout=2.0)
        self._conn.close()


def _emulator_child(conn, calibrations, link_path: str, nice: int) -> None:
    """The child process of :class:`EmulatorProcess`."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)   # the parent stops it (Ctrl-C reaches both)
    logging.basicConfig(format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        os.nice(nice)
    except OSError:
        pass                                       # not permitted: normal priority
    emu = McuEmulator(None, ServoCalibration(calibrations), link_path=link_path,
                      on_targets=lambda a, t: conn.send(("targets", a.tolist(), int(t))))
    emu.start()
    conn.send(("path", emu.path))
    try:
        while True:
            try:
                msg = conn.recv()
            except (EOFError, OSError):
                break                              # the parent is gone
            if msg[0] == "stop":
                break
    finally:
        emu.close()
