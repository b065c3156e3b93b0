"""Real-time scheduling for the threads that keep 20 ms frame periods (controller, bridge)."""
from __future__ import annotations

import logging
import os

log = logging.getLogger(__name__)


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
