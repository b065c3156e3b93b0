"""The one frame clock: absolute deadlines, and the two overrun policies after a stall."""
from __future__ import annotations

import threading

from sandswim_core.realtime import DeadlineLoop, Overrun, periods_due


def test_periods_due_policies():
    assert periods_due(5, 5, Overrun.SKIP) == (5, 0)
    assert periods_due(5, 8, Overrun.SKIP) == (8, 3)           # only the present, 3 missed
    assert periods_due(5, 8, Overrun.CATCH_UP) == (5, 0)       # every missed one is run
    assert periods_due(5, 5 + 60, Overrun.CATCH_UP, max_catch_up=50) == (65, 60)


class FakeClock:
    """A nanosecond clock that only moves when read (1 ns) or when the loop idles."""

    def __init__(self):
        self.t = 1_000

    def __call__(self) -> int:
        self.t += 1          # every reading costs a nanosecond (the spin loop ends)
        return self.t


def _run(policy: Overrun, stall_after: int, stall_ns: int, n: int) -> tuple[list, DeadlineLoop]:
    clock = FakeClock()
    stop = threading.Event()
    idles = []

    def idle(s: float) -> None:          # sleeping = the clock moving on to the deadline
        idles.append(s)
        clock.t += int(s * 1e9)

    loop = DeadlineLoop(20_000_000, policy, spin_ns=1000, clock=clock, idle=idle)
    loop.start()
    got = []
    for k in loop.periods(stop):
        got.append((k, clock.t - loop.deadline(k)))
        if k == stall_after:
            clock.t += stall_ns
        if len(got) >= n:
            stop.set()
    return got, loop


def test_deadlines_are_absolute_and_skip_counts_overruns():
    got, loop = _run(Overrun.SKIP, stall_after=3, stall_ns=70_000_000, n=6)
    ks = [k for k, _ in got]
    assert ks == [0, 1, 2, 3, 6, 7]        # the stall ends at 130 ms: 4 and 5 passed
    assert loop.overruns == 2
    assert all(late < 1_000_000 for k, late in got if k != 6)   # on the 20 ms grid


def test_catch_up_runs_every_missed_period():
    got, loop = _run(Overrun.CATCH_UP, stall_after=3, stall_ns=70_000_000, n=9)
    assert [k for k, _ in got] == list(range(9))
    assert loop.overruns == 0
