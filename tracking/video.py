"""Reading video frames in order with their real presentation timestamps.

Frame times come from the container's presentation timestamps (OpenCV/FFmpeg
``CAP_PROP_POS_MSEC`` after each decoded frame), never from frame index x nominal rate, so a
camera that dropped frames leaves gaps. A truncated or corrupt file yields the frames that
decode, then a warning (logged and kept in :attr:`VideoReader.warnings`); a file that cannot be
opened at all raises :class:`VideoError` with one clear line.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np

from sandswim_core.errors import UserError

log = logging.getLogger(__name__)

#: Consecutive undecodable frames tried past a failure before the reader gives up (s).
MAX_SKIPPED = 5


class VideoError(UserError):
    """A video file is missing or cannot be decoded."""


@dataclass
class Frame:
    """One decoded frame: ``index`` in decode order, presentation time ``t`` (s), BGR image."""

    index: int
    t: float
    image: np.ndarray


class VideoReader:
    """Iterate the frames of a video file in presentation order with real timestamps (s)."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        if not self.path.is_file():
            raise VideoError(f"video {self.path} does not exist")
        self._cap = cv2.VideoCapture(str(self.path), cv2.CAP_FFMPEG)
        if not self._cap.isOpened():
            raise VideoError(f"cannot read video {self.path}: not a video FFmpeg can decode, or "
                             "damaged/truncated before its index")
        self.width = int(self._cap.get(cv2.CAP_PROP_FRAME_WIDTH))
        self.height = int(self._cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        self.nominal_fps = float(self._cap.get(cv2.CAP_PROP_FPS) or 0.0)
        #: Frame count the container claims (may be 0 or wrong for damaged files).
        self.frame_count = max(int(self._cap.get(cv2.CAP_PROP_FRAME_COUNT)), 0)
        self.warnings: list[str] = []
        self.frames_read = 0
        self.skipped = 0

    def __enter__(self) -> "VideoReader":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self._cap.release()

    def _warn(self, msg: str) -> None:
        self.warnings.append(msg)
        log.warning("%s", msg)

    def __iter__(self) -> Iterator[Frame]:
        last_t = -np.inf
        failures = 0
        while True:
            ok, img = self._cap.read()
            if not ok or img is None:
                # Past a corrupt frame FFmpeg may recover at the next key frame; try a few.
                if self.frame_count and self.frames_read + self.skipped < self.frame_count \
                        and failures < MAX_SKIPPED:
                    failures += 1
                    self.skipped += 1
                    continue
                break
            failures = 0
            t = float(self._cap.get(cv2.CAP_PROP_POS_MSEC)) / 1000.0
            if not np.isfinite(t) or t <= last_t:
                if self.frames_read > 0:
                    self._warn(f"{self.path}: frame {self.frames_read} has timestamp {t:.6f} s "
                               f"not after the previous {last_t:.6f} s; frame dropped")
                    continue
            last_t = t
            yield Frame(self.frames_read, t, img)
            self.frames_read += 1
        if self.frames_read == 0:
            raise VideoError(f"cannot read video {self.path}: no frame could be decoded "
                             "(corrupt or truncated file)")
        if self.frame_count and self.frames_read < self.frame_count:
            self._warn(f"{self.path}: video ended after {self.frames_read} of "
                       f"{self.frame_count} frames: the file is truncated or corrupt; "
                       "tracking the frames it has")


def frame_gaps(times: np.ndarray, factor: float = 1.5) -> list[dict]:
    """Gaps in presentation times longer than ``factor`` x the median frame interval.

    Returns ``[{"t": start_s, "duration": s, "missing_frames": n}, ...]`` (dropped frames).
    """
    times = np.asarray(times, dtype=float)
    if len(times) < 3:
        return []
    dt = np.diff(times)
    med = float(np.median(dt))
    out = []
    for i in np.nonzero(dt > factor * med)[0]:
        out.append({"t": float(times[i]), "duration": float(dt[i]),
                    "missing_frames": int(round(dt[i] / med)) - 1})
    return out
