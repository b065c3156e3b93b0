"""One daemon thread with start/stop, shared by the heartbeat and the MCU emulator."""
from __future__ import annotations

import threading
from typing import Callable


class Worker:
    """Runs ``target()`` in a daemon thread named ``name``; ``stopping`` is the Event the target
    loop watches (``stopping.wait(s)`` doubles as an interruptible sleep)."""

    def __init__(self, target: Callable[[], None], name: str):
        self.target = target
        self.name = name
        self.stopping = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        self.stopping.clear()
        self._thread = threading.Thread(target=self.target, name=self.name, daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 2.0) -> None:
        """Ask the loop to end and wait for it (at most ``timeout_s``)."""
        self.stopping.set()
        if self._thread is not None:
            self._thread.join(timeout=timeout_s)
            self._thread = None
