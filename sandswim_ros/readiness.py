"""Readiness of a node process, for the graph launcher (``sandswim run``).

A node is *ready* when it does its job at full rate: its compiled kernels are warm, its first
sample is out, its serial link is up. Until then it says what it is waiting for. The launcher
(:mod:`sandswim_ros.graph`) starts each node with ``SANDSWIM_READY_FILE`` set to a path of its
own; :func:`report` writes the node's state there as one JSON object (replaced atomically, so
the launcher never reads half a file), in the way ``sd_notify`` tells systemd. A node started
by hand (no such variable) reports nothing and runs the same.

States: ``starting`` (set up), ``waiting`` (for something outside: the serial link, a first
image), ``compiling`` (numba kernels), ``ready``, ``failed`` (will not become ready; the
detail says why).
"""
from __future__ import annotations

import json
import os
import threading
import time
from dataclasses import dataclass

ENV = "SANDSWIM_READY_FILE"
STATES = ("starting", "waiting", "compiling", "ready", "failed")

_lock = threading.Lock()
_last: tuple[str, str] | None = None


@dataclass(frozen=True)
class Readiness:
    state: str
    detail: str
    t: float                   # wall time (s) of the report

    @property
    def ready(self) -> bool:
        return self.state == "ready"


def report(state: str, detail: str = "") -> None:
    """Tell the launcher this process's ``state`` (one of STATES) and what it waits for."""
    global _last
    if state not in STATES:
        raise ValueError(f"readiness state {state!r}: one of {', '.join(STATES)}")
    path = os.environ.get(ENV)
    if not path:
        return
    with _lock:
        if _last == (state, detail):
            return
        _last = (state, detail)
        tmp = f"{path}.tmp{os.getpid()}"
        with open(tmp, "w") as fh:
            json.dump({"state": state, "detail": detail, "t": time.time()}, fh)
        os.replace(tmp, path)


def read(path) -> Readiness | None:
    """The state a node last reported in ``path`` (None: nothing yet)."""
    try:
        with open(path) as fh:
            d = json.load(fh)
    except (FileNotFoundError, ValueError):
        return None
    return Readiness(str(d.get("state", "")), str(d.get("detail", "")), float(d.get("t", 0.0)))
