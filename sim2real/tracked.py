"""Tracking from video for the diagnosis: run the project's tracker (``tracking.pipeline``) on
camera frames and return the marker tracks a :class:`sim2real.Recording` needs.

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
    from tracking.pipeline import track_frames  # noqa: PLC0415

    times, obs, tracker = track_frames(frames, calib, cfg)
    out = []
    for n in ("head", "tail"):
        px = np.array([[o.x, o.y] for o in obs[n]], float).reshape(-1, 2)
        st = np.array([o.status for o in obs[n]], dtype=object)
        world = np.full_like(px, np.nan)
        ok = np.all(np.isfinite(px), axis=1)
        if ok.any():
            world[ok] = calib.image_to_world(px[ok])
        world, st = link.fill_gaps(times, world, st, tracker.max_gap, tracker.max_predict)
        keep = np.all(np.isfinite(world), axis=1) & np.isin(st, (link.DETECTED,
                                                                  link.INTERPOLATED))
        out += [times[keep], world[keep]]
    return tuple(out)
