"""The 20 ms frame clock and real-time scheduling, shared by every loop that keeps frame periods
(controller, servo bridge heartbeat, microcontroller emulator).

:class:`DeadlineLoop` runs periods on absolute deadlines ``t0 + k * period`` of a monotonic
clock, so the period never drifts with the work done in it; the last ``spin_ns`` before a
deadline are spent polling the clock instead of sleeping (the wake-up jitter of a loaded machine
is that of the scheduler, not of the sleep). What happens when the loop wakes up late by more
than a period (the process was stopped, or the machine overloaded) is a parameter: the
:class:`Overrun` policy, applied by :func:`periods_due` (one definition, also used by the
controller's sim-time timer).
"""
from __future__ import annotations

import enum
import logging
import os
import threading
import time
from collections import deque
from typing import Callable, Iterator

from .constants import FRAME_PERIOD_NS

log = logging.getLogger(__name__)

#: The last part (ns) before a deadline that a loop busy-waits instead of sleeping.
SPIN_NS = 300_000
#: Periods a CATCH_UP loop runs at once after a stall (1 s of frames); beyond that it skips ahead.
MAX_CATCH_UP = 50


class Overrun(enum.Enum):
    """What a loop that woke up late does with the periods whose deadlines passed."""

    #: Run every missed period (e.g. publish each 20 ms frame a recorder and a simulator under
    #: sim time need), at most MAX_CATCH_UP of them; after a longer stall resume at the present.
    CATCH_UP = "catch_up"
    #: Run only the present period and count the missed ones (a heartbeat: stale frames are
    #: worthless, and a burst would only confuse the receiver).
    SKIP = "skip"


def periods_due(next_index: int, due_index: int, policy: Overrun,
                max_catch_up: int = MAX_CATCH_UP) -> tuple[int, int]:
    """The first period index to run now and how many were missed (skipped, not run).

    ``next_index``: the first period not run yet; ``due_index``: the newest period whose
    deadline has passed. Periods ``first .. due_index`` are to be run.
    """
    behind = due_index - next_index
    if behind <= 0:
        return next_index, 0
    if policy is Overrun.CATCH_UP and behind < max_catch_up:
        return next_index, 0
    return due_index, behind


class DeadlineLoop:
    """Periods every ``period_ns`` on absolute deadlines, with an :class:`Overrun` policy.

    ``for k in loop.periods(stop): ...`` yields the index of each period to run (0 at
    :meth:`start`'s time); :meth:`deadline` gives its deadline (ns). ``idle(timeout_s)`` is what
    the loop does while it waits (default: sleep on ``stop``); a loop that also serves I/O (the
    emulator reads its serial port) passes its own. :meth:`shift` moves the phase (the
    bridge's phase lock). ``overruns`` counts the periods skipped; ``lateness_ns`` holds the
    wake-up lateness of the last ~20 s of periods.
    """

    def __init__(self, period_ns: int = FRAME_PERIOD_NS, overrun: Overrun = Overrun.SKIP,
                 spin_ns: int = SPIN_NS, max_catch_up: int = MAX_CATCH_UP,
                 clock: Callable[[], int] = time.monotonic_ns,
                 idle: Callable[[float], object] | None = None):
        self.period_ns = int(period_ns)
        self.overrun = Overrun(overrun)
        self.spin_ns = int(spin_ns)
        self.max_catch_up = int(max_catch_up)
        self.clock = clock
        self.idle = idle
        self.t0_ns: int | None = None
        self.next_index = 0
        self.overruns = 0
        self.lateness_ns: deque[int] = deque(maxlen=1000)

    def start(self, t0_ns: int | None = None) -> None:
        """Period 0's deadline is ``t0_ns`` (default: now)."""
        self.t0_ns = self.clock() if t0_ns is None else int(t0_ns)
        self.next_index = 0

    def deadline(self, k: int) -> int:
        return self.t0_ns + k * self.period_ns

    def shift(self, ns: int) -> None:
        """Move every following deadline by ``ns`` (+ = later)."""
        self.t0_ns += int(ns)

    def periods(self, stop: threading.Event) -> Iterator[int]:
        """Yield the index of each period when its deadline comes, until ``stop`` is set."""
        if self.t0_ns is None:
            self.start()
        idle = self.idle or stop.wait
        while not stop.is_set():
            deadline = self.deadline(self.next_index)
            remaining = deadline - self.clock()
            if remaining > self.spin_ns:
                idle((remaining - self.spin_ns) / 1e9)
                continue
            while self.clock() < deadline:      # the last fraction of a ms: no oversleep
                pass
            woke = self.clock()
            self.lateness_ns.append(woke - deadline)
            due = (woke - self.t0_ns) // self.period_ns
            first, missed = periods_due(self.next_index, due, self.overrun, self.max_catch_up)
            self.overruns += missed
            for k in range(first, due + 1):     # SKIP: just the present period
                self.next_index = k + 1
                yield k
                if stop.is_set():
                    return

    def lateness_summary(self) -> dict[str, str]:
        """p50 / p99 / max wake-up lateness (ms) for /diagnostics; empty before the first period."""
        if not self.lateness_ns:
            return {}
        late = sorted(self.lateness_ns)
        return {"lateness_p50_ms": f"{late[len(late) // 2] / 1e6:.3f}",
                "lateness_p99_ms": f"{late[int(0.99 * (len(late) - 1))] / 1e6:.3f}",
                "lateness_max_ms": f"{late[-1] / 1e6:.3f}"}


def set_realtime(priority: int) -> bool:
    """Put the calling thread under SCHED_FIFO ``priority`` (1..99; needs CAP_SYS_NICE).

    On a loaded machine this is what keeps a 20 ms period within a fraction of a millisecond:
    the thread then preempts every normal process when its deadline comes. Returns False (and
    logs why) if refused; 0 does nothing.
    """
    if priority <= 0:
        return False
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(priority)))
    except (OSError, AttributeError) as exc:
        log.warning("real-time priority %d refused (%s); running at normal priority", priority, exc)
        return False
    return True
