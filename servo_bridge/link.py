"""Serial transport for the bridge: pyserial, non-blocking, reconnecting.

The device may disappear at any time (USB cable pulled, emulator closed). Any read/write error
(pyserial's SerialException, OSError; on a pseudo-terminal whose other end closed, reading
raises EIO) marks the link *lost*: the port is closed and reopened every ``reconnect_s`` by
:meth:`SerialLink.ensure_open`, which the bridge calls once per frame. Nothing here blocks for
longer than a system call: reads return what is buffered, writes are non-blocking (a partial
write is counted in ``short_writes``; the receiver's framing discards the broken packet).

A port that will not open says why, in words a lab user can act on (:func:`explain_open_error`:
no such device, permission denied and the ``dialout`` fix, busy, not a serial device); the first
failure, every change of reason and then one line every ``RETRY_LOG_S`` go to the log, so the
retries stay visible.
"""
from __future__ import annotations

import errno
import logging
import time
from dataclasses import dataclass, field
from typing import Callable

log = logging.getLogger(__name__)

#: While a port keeps failing to open, a "still retrying" line this often (s).
RETRY_LOG_S = 10.0


def explain_open_error(port: str, exc: BaseException) -> str:
    """One line saying why ``port`` did not open and what to do about it."""
    code = getattr(exc, "errno", None)
    text = str(exc)
    if code == errno.ENOENT or "No such file or directory" in text:
        return (f"{port}: no such device (is the microcontroller plugged in and the name right? "
                f"see ls /dev/serial/by-id/)")
    if code == errno.EACCES or "Permission denied" in text:
        return (f"{port}: permission denied: add yourself to the dialout group "
                f"(sudo usermod -aG dialout $USER) and log in again")
    if code in (errno.EBUSY, errno.EAGAIN, errno.EWOULDBLOCK) or "exclusively lock" in text \
            or "busy" in text.lower():
        return f"{port}: busy: another program holds it (find it with: fuser -v {port})"
    if code == errno.ENOTTY or "Inappropriate ioctl" in text:
        return f"{port}: not a serial device"
    return f"{port}: cannot open: {text}"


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
        self._failing_since: int | None = None   # first failed open of the present streak
        self._next_retry_log = 0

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
            self._open_failed(now, explain_open_error(self.port, exc))
            return False
        self._failing_since = None
        self._ser = ser
        self.stats.connects += 1
        self._event(True, f"opened {self.port} at {self.baud} baud")
        return True

    def _open_failed(self, now: int, why: str) -> None:
        """Count a failed open; log it when it is the first, a new reason, or a while since."""
        self.stats.open_failures += 1
        changed = why != self.stats.last_error
        self.stats.last_error = why
        if self._failing_since is None:
            self._failing_since = now
        if changed:
            log.error("serial link: %s; retrying every %.1f s", why, self.reconnect_ns / 1e9)
            self._next_retry_log = now + int(RETRY_LOG_S * 1e9)
        elif now >= self._next_retry_log:
            log.error("serial link: still retrying (%d attempts in %.0f s): %s",
                      self.stats.open_failures, (now - self._failing_since) / 1e9, why)
            self._next_retry_log = now + int(RETRY_LOG_S * 1e9)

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
