"""The servo bridge core: joint commands in, one FRAME every 20 ms out, MCU status back.

:class:`ServoBridge` holds the newest command (rad) as pulses (us) and, on every
:meth:`ServoBridge.tick`, sends one FRAME over the link: the *heartbeat*, which repeats the last
command when no new one came. If no new command arrived for ``stale_after_s`` (the controller
stopped or hangs), the host-side fail-safe takes over:

* ``hold``    keep sending the last pulses (no pulses at all if there never was a command),
* ``neutral`` send every servo's neutral pulse (``center_us + offset_us``),
* ``limp``    send FRAMEs with the LIMP flag: the MCU generates no pulses, the servos go limp,
  while the link (and the MCU watchdog) stays alive.

The MCU has its own watchdog (``watchdog_ms``, ``mcu_failsafe``, sent in CONFIG) for when the
host or the cable goes away. The bridge sends CONFIG after every (re)connection and again when a
STATUS says the MCU lost it (reboot). :class:`Heartbeat` calls ``tick`` every 20 ms from a thread,
on absolute deadlines so the period does not drift. No ROS here: ``servo_bridge/node.py`` is the
thin ROS shell.
"""
from __future__ import annotations

import collections
import logging
import threading
import time
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from sandswim_core.constants import FRAME_PERIOD_NS
from sandswim_core.realtime import DeadlineLoop, Overrun, set_realtime

from . import protocol as P
from .calibration import PulseResult, ServoCalibration
from .cd4017 import CounterLayout
from .link import SerialLink
from .worker import Worker

log = logging.getLogger(__name__)

CONFIG_RETRY_NS = 100_000_000


def make_config_msg(calibration: ServoCalibration, layout: CounterLayout, watchdog_ms: int,
                    failsafe) -> P.ConfigMsg:
    """The CONFIG message for a calibration, a counter layout and the MCU watchdog settings."""
    return P.ConfigMsg(
        watchdog_ms=int(watchdog_ms), failsafe=P.Failsafe.parse(failsafe), gap_us=layout.gap_us,
        min_us=int(calibration.min_us.min()), max_us=int(calibration.max_us.max()),
        counter_channels=layout.counter_channels,
        neutral_us=tuple(int(v) for v in calibration.neutral_us), frame_us=layout.frame_us)


@dataclass(frozen=True)
class TickResult:
    """What one heartbeat did."""

    t_ns: int
    sent: bool                        # a FRAME was written to an open link
    mode: str                         # "command" | "hold" | "neutral" | "limp"
    pulses_us: np.ndarray | None      # pulses in the FRAME (None: LIMP, no pulses)
    angles_rad: np.ndarray | None     # the angles those pulses stand for
    stale: bool                       # the host fail-safe is active
    new_command: bool                 # this FRAME carries a command not sent before
    latency_ns: int | None            # command() -> bytes written, for a new command
    seq: int | None
    sent_ns: int | None = None        # clock right after the FRAME was written (None: not sent)


@dataclass(frozen=True)
class BridgeStats:
    link_up: bool                     # port open and a STATUS within reply_timeout_s
    port_open: bool
    frames_sent: int
    frames_per_s: float               # FRAMEs written during the last second
    last_reply_age_s: float | None    # since the last STATUS (None: never)
    stale: bool
    mode: str
    mcu: P.StatusMsg | None           # the last STATUS
    reply_crc_errors: int             # corrupt replies seen by the host
    reply_framing_errors: int
    connects: int
    losses: int
    last_error: str

    def as_values(self) -> dict:
        """Flat key/values for /diagnostics."""
        m = self.mcu
        age = "never" if self.last_reply_age_s is None else f"{self.last_reply_age_s:.3f}"
        v = {"link": "up" if self.link_up else "down", "port_open": self.port_open,
             "frames_per_s": f"{self.frames_per_s:.1f}", "frames_sent": self.frames_sent,
             "last_reply_age_s": age, "mode": self.mode, "stale_command": self.stale,
             "reply_crc_errors": self.reply_crc_errors, "connects": self.connects,
             "link_losses": self.losses}
        if m is not None:
            v.update({"mcu_frames_ok": m.frames_ok, "crc_errors": m.crc_errors,
                      "mcu_framing_errors": m.framing_errors, "mcu_rejected": m.rejected,
                      "mcu_seq_gaps": m.seq_gaps, "mcu_watchdog": m.watchdog.name,
                      "mcu_failsafe": m.failsafe.name, "mcu_configured": m.configured,
                      "mcu_uptime_ms": m.uptime_ms})
        else:
            v["crc_errors"] = "unknown (no reply)"
        if self.last_error and not self.link_up:
            v["last_error"] = self.last_error
        return v


class ServoBridge:
    """Commands -> FRAMEs over ``link`` (a :class:`SerialLink` or anything with its methods)."""

    def __init__(self, calibration: ServoCalibration, layout: CounterLayout,
                 link: SerialLink | None = None, failsafe: str = "hold",
                 stale_after_s: float = 0.1, watchdog_ms: int = 100,
                 mcu_failsafe: str = "neutral", reply_timeout_s: float = 0.5,
                 clock: Callable[[], int] = time.monotonic_ns):
        if layout.n_channels != calibration.n:
            raise ValueError(f"layout has {layout.n_channels} channels, calibration {calibration.n}")
        self.calibration = calibration
        self.layout = layout
        self.link = link
        self.failsafe = P.Failsafe.parse(failsafe)
        self.stale_after_ns = int(stale_after_s * 1e9)
        self.reply_timeout_ns = int(reply_timeout_s * 1e9)
        self.config_msg = make_config_msg(calibration, layout, watchdog_ms, mcu_failsafe)
        self.clock = clock
        self._lock = threading.Lock()
        self._cmd_pulses: np.ndarray | None = None
        self._cmd_ns: int | None = None          # when the newest command arrived
        self._cmd_sent = True                    # the newest command went out already
        self._seq = P.SeqCounter()
        self._decoder = P.StreamDecoder()
        self._need_config = True
        self._config_sent_ns = -CONFIG_RETRY_NS
        self._was_open = False
        self._sends: collections.deque[int] = collections.deque(maxlen=500)
        self.frames_sent = 0
        self.last_status: P.StatusMsg | None = None
        self.last_reply_ns: int | None = None
        self.mode = "limp"
        self.stale = True

    # -- input -----------------------------------------------------------------------------
    def command(self, angles_rad: Sequence[float], t_ns: int | None = None) -> PulseResult:
        """Take a new joint command (rad, joint order); returns its pulses and clamps.

        NaN/inf angles keep that joint's previous pulse (neutral if none): see calibration.py.
        """
        t = self.clock() if t_ns is None else t_ns
        with self._lock:
            res = self.calibration.pulses(angles_rad, previous_us=self._cmd_pulses)
            self._cmd_pulses = res.pulses_us
            self._cmd_ns = t
            self._cmd_sent = False
        return res

    # -- the heartbeat ---------------------------------------------------------------------
    def _frame_now(self, t: int) -> tuple[str, np.ndarray | None, bool, int | None]:
        with self._lock:
            pulses, cmd_ns, new = self._cmd_pulses, self._cmd_ns, not self._cmd_sent
            self._cmd_sent = True
        stale = cmd_ns is None or t - cmd_ns > self.stale_after_ns
        if not stale:
            return "command", pulses, new, cmd_ns
        if self.failsafe == P.Failsafe.HOLD and pulses is not None:
            return "hold", pulses, False, None
        if self.failsafe == P.Failsafe.NEUTRAL:
            return "neutral", self.calibration.neutral_us, False, None
        return "limp", None, False, None

    def tick(self, t_ns: int | None = None) -> TickResult:
        """One heartbeat: (re)connect, send CONFIG if needed, send one FRAME, read replies.

        The FRAME goes out before the replies are read and decoded, so the variable work of
        decoding does not sit between the deadline and the write (period jitter).
        """
        t = self.clock() if t_ns is None else t_ns
        is_open = self._connect()
        mode, pulses, new, cmd_ns = self._frame_now(t)
        if self.stale != (mode != "command"):
            if mode == "command":
                log.info("joint commands arriving: sending them")
            else:
                log.warning("no joint command for %.3f s: fail-safe %s",
                            self.stale_after_ns / 1e9, mode)
        self.mode, self.stale = mode, mode != "command"
        sent, seq, sent_ns = False, None, None
        if is_open:
            if self._need_config and t - self._config_sent_ns >= CONFIG_RETRY_NS:
                self.link.write(P.encode_message(self.config_msg, self._seq.next()))
                self._config_sent_ns = t
            seq = self._seq.next()
            wire = (P.encode_frame(seq, pulses) if pulses is not None
                    else P.encode_frame(seq, self.calibration.neutral_us, limp=True))
            sent = self.link.write(wire)
            sent_ns = self.clock() if sent else None
        latency = None
        if sent:
            self.frames_sent += 1
            self._sends.append(t)
            if new and cmd_ns is not None:
                latency = sent_ns - cmd_ns
        elif new:
            with self._lock:                 # not delivered: still new for the next tick
                if self._cmd_ns == cmd_ns:
                    self._cmd_sent = False
        self._read_replies(t)
        angles = self.calibration.angles(pulses) if pulses is not None else None
        return TickResult(t, sent, mode, None if pulses is None else pulses.copy(), angles,
                          self.stale, new and sent, latency, seq if sent else None, sent_ns)

    def poll(self, t_ns: int | None = None) -> list[P.StatusMsg]:
        """Reconnect if needed and read the STATUS replies that have arrived."""
        self._connect()
        return self._read_replies(self.clock() if t_ns is None else t_ns)

    def _connect(self) -> bool:
        """Open the link if it is closed (rate-limited by the link); True when it is open. A new
        connection restarts the reply decoder and sends CONFIG again."""
        if self.link is None:
            return False
        is_open = self.link.ensure_open()
        if is_open and not self._was_open:
            self._decoder.reset()
            self._need_config = True
            self._config_sent_ns = -CONFIG_RETRY_NS
        self._was_open = is_open
        return is_open

    def _read_replies(self, t: int) -> list[P.StatusMsg]:
        """Decode the STATUS replies waiting on the link; ``t`` (ns) is their arrival time."""
        if self.link is None or not self.link.is_open:
            self._was_open = False
            return []
        replies = []
        while True:
            data = self.link.read()
            if not data:
                break
            for pkt in self._decoder.feed(data):
                try:
                    msg = P.parse_message(pkt)
                except P.ProtocolError:
                    continue
                if isinstance(msg, P.StatusMsg):
                    replies.append(msg)
        if not self.link.is_open:
            self._was_open = False
        for msg in replies:
            self.last_status = msg
            self.last_reply_ns = t
            self._need_config = not msg.configured
        return replies

    # -- reporting -------------------------------------------------------------------------
    def _rate(self, t: int) -> float:
        """FRAMEs per second over the last second: count / (span since the oldest + 1 period)."""
        if not self._sends:
            return 0.0
        return len(self._sends) * 1e9 / (t - self._sends[0] + FRAME_PERIOD_NS)

    def stats(self, t_ns: int | None = None) -> BridgeStats:
        t = self.clock() if t_ns is None else t_ns
        while self._sends and t - self._sends[0] > 1_000_000_000:
            self._sends.popleft()
        age = None if self.last_reply_ns is None else (t - self.last_reply_ns) / 1e9
        port_open = self.link is not None and self.link.is_open
        link_up = port_open and age is not None and age * 1e9 <= self.reply_timeout_ns
        ls = self.link.stats if self.link is not None else None
        return BridgeStats(
            link_up=link_up, port_open=port_open, frames_sent=self.frames_sent,
            frames_per_s=self._rate(t), last_reply_age_s=age, stale=self.stale,
            mode=self.mode, mcu=self.last_status, reply_crc_errors=self._decoder.crc_errors,
            reply_framing_errors=self._decoder.framing_errors,
            connects=ls.connects if ls else 0, losses=ls.losses if ls else 0,
            last_error=ls.last_error if ls else "")


def phase_correction(latency_ns: int, lead_ns: int, period_ns: int = FRAME_PERIOD_NS,
                     gain: float = 0.2, slew_ns: int = 100_000) -> int:
    """How far (ns, + = later) to move the next heartbeat to lock onto the command stream.

    ``latency_ns`` is how long the command just sent had waited; the lock aims at ``lead_ns``.
    The error is wrapped into half a period either way (locking onto the *next* command may be
    the shorter way), scaled by ``gain`` (so arrival jitter is averaged out) and limited to
    ``slew_ns`` per period, which bounds the period error the lock itself causes.
    """
    err = (latency_ns - lead_ns + period_ns // 2) % period_ns - period_ns // 2
    return int(max(-slew_ns, min(slew_ns, -gain * err)))


class Heartbeat:
    """Calls ``bridge.tick()`` every ``period_ns`` on absolute deadlines, in a thread.

    ``on_tick(TickResult)`` runs after each tick (the node publishes from it). ``spin_us``: the
    last microseconds before a deadline are spent polling the clock instead of sleeping, which
    cuts the wake-up jitter of a loaded machine at a small CPU cost. Missed deadlines (the
    process was stopped) are skipped, not caught up, and counted in ``overruns``.

    Phase lock (``lock_lead_us`` > 0): a controller publishing every 20 ms on its own clock has
    an arbitrary phase against the heartbeat, so a command would wait 0..20 ms (a random, per-run
    latency). The heartbeat instead slews its phase, at most ``lock_slew_us`` per period, until
    each frame leaves ``lock_lead_us`` after its command arrived; without commands it keeps its
    period.
    """

    def __init__(self, bridge: ServoBridge, on_tick: Callable[[TickResult], None] | None = None,
                 period_ns: int = FRAME_PERIOD_NS, spin_us: int = 300, realtime_priority: int = 0,
                 lock_lead_us: int = 3000, lock_slew_us: int = 100):
        self.lock_lead_ns = int(lock_lead_us) * 1000
        self.lock_slew_ns = int(lock_slew_us) * 1000
        self.realtime_priority = int(realtime_priority)
        self.realtime = False
        self.bridge = bridge
        self.on_tick = on_tick
        self.period_ns = int(period_ns)
        self.spin_ns = int(spin_us) * 1000
        self.ticks = 0
        #: Missed deadlines are skipped, not caught up: a burst of stale frames helps no servo.
        self.loop = DeadlineLoop(self.period_ns, Overrun.SKIP, spin_ns=self.spin_ns,
                                 clock=bridge.clock)
        self._worker = Worker(self._run, "servo-heartbeat")
        self._stop = self._worker.stopping

    @property
    def overruns(self) -> int:
        """Heartbeat periods skipped because the thread woke up over a period late."""
        return self.loop.overruns

    def start(self) -> "Heartbeat":
        self._worker.start()
        return self

    def stop(self) -> None:
        self._worker.stop()

    def _run(self) -> None:
        self.realtime = set_realtime(self.realtime_priority)
        self.loop.start()
        for _ in self.loop.periods(self._stop):
            try:
                res = self.bridge.tick()
                if self.lock_lead_ns > 0 and res.latency_ns is not None:
                    self.loop.shift(phase_correction(res.latency_ns, self.lock_lead_ns,
                                                     self.period_ns, slew_ns=self.lock_slew_ns))
                if self.on_tick is not None:
                    self.on_tick(res)
            except Exception:  # a publishing error must not stop the heartbeat
                log.exception("servo bridge tick failed")
            self.ticks += 1
