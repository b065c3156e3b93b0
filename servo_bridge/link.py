"""Serial transport for the bridge: pyserial, non-blocking, reconnecting.

The device may disappear at any time (USB cable pulled, emulator closed). Any read/write error
(pyserial's SerialException, OSError; on a pseudo-terminal whose other end closed, reading
raises EIO) marks the link *lost*: the port is closed and reopened every ``reconnect_s`` by
:meth:`SerialLink.ensure_open`, which the bridge calls once per frame. Nothing here blocks for
longer than a system call: reads return what is buffered, writes are non-blocking (a partial
write is counted in ``short_writes``; the receiver's framing discards the broken packet).
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Callable

log = logging.getLogger(__name__)


@dataclass
class LinkStats:
    connects: int = 0            # successful opens
    losses: int = 0              # times an open link failed
    open_failures: int = 0       # failed open attempts
    bytes_out: int = 0
    bytes_in: int = 0
    short_writes: int = 0
    last_error: str = ""
    events: list = field(default_factory=list)   # (monotonic ns, "up" | "down", detail)


class SerialLink:
    """A serial port that reopens itself. ``port`` may be a symlink (udev by-id, emulator link)."""

    def __init__(self, port: str, baud: int = 115200, reconnect_s: float = 0.5,
                 clock: Callable[[], int] = time.monotonic_ns, on_change: Callable | None = None):
        self.port = port
        self.baud = int(baud)
        self.reconnect_ns = int(reconnect_s * 1e9)
        self._clock = clock
        self._ser = None
        self._next_try = 0
        self.stats = LinkStats()
        self.on_change = on_change       # called with (up: bool, detail: str)

    @property
    def is_open(self) -> bool:
        return self._ser is not None

    def ensure_open(self) -> bool:
        """Open the port if it is closed and the retry interval has passed; True if open."""
        if self._ser is not None:
            return True
        now = self._clock()
        if now < self._next_try:
            return False
        self._next_try = now + self.reconnect_ns
        import serial  # pyserial

        try:
            ser = serial.Serial(self.port, self.baud, timeout=0, write_timeout=0,
                                exclusive=True)
            ser.reset_input_buffer()
            ser.write(b"\x00")           # ends whatever half packet the receiver holds
        except (serial.SerialException, OSError, ValueError) as exc:
            self.stats.open_failures += 1
            self.stats.last_error = f"open {self.port}: {exc}"
            return False
        self._ser = ser
        self.stats.connects += 1
        self._event(True, f"opened {self.port} at {self.baud} baud")
        return True

    def _event(self, up: bool, detail: str) -> None:
        self.stats.events.append((self._clock(), "up" if up else "down", detail))
        del self.stats.events[:-50]
        (log.info if up else log.warning)("serial link %s: %s", "up" if up else "down", detail)
        if self.on_change is not None:
            self.on_change(up, detail)

    def _lost(self, exc: BaseException) -> None:
        self.stats.losses += 1
        self.stats.last_error = f"{self.port}: {exc}"
        self.close()
        self._next_try = self._clock()          # try to reopen at once (then every reconnect_s)
        self._event(False, f"lost {self.port}: {exc}")

    def write(self, data: bytes) -> bool:
        """Write ``data`` without blocking; False (and link lost) on a device error."""
        if self._ser is None:
            return False
        try:
            n = self._ser.write(data)
        except Exception as exc:  # SerialException, OSError (EIO), termios errors
            self._lost(exc)
            return False
        n = len(data) if n is None else n
        self.stats.bytes_out += n
        if n < len(data):
            self.stats.short_writes += 1
        return True

    def read(self, max_bytes: int = 4096) -> bytes:
        """The bytes buffered now (possibly none); b"" and link lost on a device error."""
        if self._ser is None:
            return b""
        try:
            data = self._ser.read(max_bytes)
        except Exception as exc:
            self._lost(exc)
            return b""
        self.stats.bytes_in += len(data)
        return data

    def close(self) -> None:
        ser, self._ser = self._ser, None
        if ser is not None:
            try:
                ser.close()
            except Exception:  # closing a vanished device may fail; it is closed either way
                pass
