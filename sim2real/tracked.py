"""Tracking from video for the diagnosis: the tracker's own pipeline
(:func:`tracking.pipeline.track_sequence`: world mapping, gap filling, head/tail identity check)
on camera frames, reduced to the marker tracks a :class:`sim2real.Recording` needs, so that
``diagnose --calibration`` tracks a video exactly as ``sandswim track`` does.

Only detected and interpolated samples are kept (the tracker's predicted and lost points are not
measurements).
"""
from __future__ import annotations

from typing import Iterable

import numpy as np


def track_images(frames: Iterable[tuple[float, np.ndarray]], calib, cfg=None):
    """``frames``: (t s, BGR image) pairs; ``calib``: ``tracking.calibration.Calibration``.
    Returns (head_t, head (H, 2) m, tail_t, tail (H', 2) m) in the container frame."""
    from tracking import link  # noqa: PLC0415 - OpenCV, only when video must be tracked
    from tracking.pipeline import track_sequence  # noqa: PLC0415

    res = track_sequence(frames, calib, cfg, source="camera frames")
    out = []
    for world, st in ((res.head, res.head_status), (res.tail, res.tail_status)):
        keep = np.all(np.isfinite(world), axis=1) & np.isin(st, (link.DETECTED,
                                                                  link.INTERPOLATED))
        out += [res.times[keep], world[keep]]
    return tuple(out)
