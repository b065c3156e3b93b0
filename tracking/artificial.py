"""Synthetic overhead videos with known truth (in the spirit of ``trackpy.artificial``).

:func:`wave_poses` moves a travelling-wave chain (CONTRACT §2 / Eq. 3) forward at a chosen
speed; :func:`make_video` renders it with :mod:`sim_node.render` (hard cases included), encodes
it to a real MP4 file whose presentation timestamps carry the dropped frames, writes the
CONTRACT §7 calibration beside it and returns the ground truth.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np

from sandswim_core.kinematics import chain_vertices, segment_headings
from sim_node.render import Camera, Renderer, RenderOptions


def wave_poses(cfg, times: np.ndarray, speed: float, heading: float | None = None,
               ramp: bool = False) -> np.ndarray:
    """Segment-centre poses (T x (N+1) x 3: x, y, heading; m, rad) of a swimming chain.

    The joint angles follow Eq. 3 with ``cfg.wave``; the body position (centroid of the segment
    centres) starts at ``cfg.robot.start`` and moves at ``speed`` m/s along ``heading`` (rad,
    default the start heading); the body heading (mean segment heading) stays constant. With
    ``ramp`` the amplitude ramps up linearly over ``wave.ramp_cycles``.
    """
    w, r = cfg.wave, cfg.robot
    heading = r.start.heading if heading is None else heading
    times = np.asarray(times, dtype=float)
    i = np.arange(1, w.motors + 1)
    amp = np.full_like(times, w.amplitude)
    if ramp and w.ramp_cycles > 0:
        amp = w.amplitude * np.clip(times * w.frequency / w.ramp_cycles, 0.0, 1.0)
    beta = amp[:, None] * np.sin(2 * np.pi * w.periods * i[None, :] / w.motors
                                 - 2 * np.pi * w.frequency * times[:, None])
    verts = chain_vertices(beta, r.segment_length)                   # T x (N+2) x 2
    centres = 0.5 * (verts[:, 1:] + verts[:, :-1])                    # T x (N+1) x 2
    heads = segment_headings(beta)                                   # T x (N+1)
    mean_h = heads.mean(axis=1)
    out = np.empty(centres.shape[:2] + (3,))
    for k in range(len(times)):
        c = centres[k] - centres[k].mean(axis=0)
        rot = heading - mean_h[k]
        cr, sr = np.cos(rot), np.sin(rot)
        xy = c @ np.array([[cr, sr], [-sr, cr]])
        body = np.array([r.start.x, r.start.y]) + speed * times[k] * np.array(
            [np.cos(heading), np.sin(heading)])
        out[k, :, :2] = xy + body
        out[k, :, 2] = heads[k] + rot
    return out


@dataclass
class SyntheticVideo:
    """What :func:`make_video` made: files and the truth at every kept frame."""

    video: Path
    calibration: Path
    times: np.ndarray          # presentation times of the frames in the file (s)
    head: np.ndarray           # true head marker x, y (T x 2, m)
    tail: np.ndarray           # true tail marker x, y (T x 2, m)
    head_px: np.ndarray        # true head ball centre in the image (T x 2, px)
    tail_px: np.ndarray
    speed: float               # true body speed (m/s)
    dropped: np.ndarray        # indices of nominal frames left out


def make_video(path: str | Path, cfg, camera: Camera | None = None,
               options: RenderOptions | None = None, duration: float = 2.0,
               speed: float = 0.05, fps: float | None = None,
               drop: Sequence[int] = (), calibration_extra: dict | None = None,
               progress: bool = False) -> SyntheticVideo:
    """Render, encode (mp4v) and write ``path`` plus ``<path>.calib.yaml``; return the truth.

    ``drop`` lists nominal frame indices the "camera" drops (besides those the renderer's
    ``drop_probability`` drops): they are not written and the file's timestamps jump over
    them, as a real camera's do.
    """
    path = Path(path)
    fps = float(fps or cfg.camera.fps)
    camera = camera or Camera.default_for(cfg)
    options = options or RenderOptions()
    ren = Renderer(cfg, camera, options)
    n = int(round(duration * fps))
    t_all = np.arange(n) / fps
    drop = set(int(i) for i in drop) | {k for k in range(n) if ren.dropped(k)}
    dropped = np.array(sorted(i for i in drop if 0 <= i < n), dtype=int)
    keep = np.setdiff1d(np.arange(n), dropped)
    poses = wave_poses(cfg, t_all, speed)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps,
                             (camera.width, camera.height))
    if not writer.isOpened():
        raise RuntimeError(f"cannot open a video writer for {path}")
    writer.set(cv2.VIDEOWRITER_PROP_QUALITY, 100)
    blur_k = 7
    heads, tails, hpx, tpx = [], [], [], []
    it = keep
    if progress:
        from tqdm import tqdm
        it = tqdm(keep, desc="render", unit="frame")
    for k in it:
        t = t_all[k]
        exp = None
        if options.motion_blur > 0:
            # Exposure centred on the frame time, so the truth is the pose at t.
            ts = t + (np.linspace(-0.5, 0.5, blur_k) * options.motion_blur / fps)
            exp = wave_poses(cfg, ts, speed)
        img = ren.render(poses[k], t, exposure_poses=exp)
        writer.write(img)
        mw = ren.marker_world(poses[k])
        mp = ren.marker_pixels(poses[k])
        heads.append(mw[0, :2]), tails.append(mw[1, :2]), hpx.append(mp[0]), tpx.append(mp[1])
    writer.release()
    set_frame_times(path, t_all[keep], timescale=int(round(fps)) if float(fps).is_integer()
                    else 1000)
    calib = path.with_suffix(".calib.yaml")
    camera.write_calibration(calib, cfg.robot.mast_height,
                             extra={"marker_diameter": ren.marker_diameter,
                                    **(calibration_extra or {})})
    return SyntheticVideo(path, calib, t_all[keep], np.array(heads), np.array(tails),
                          np.array(hpx), np.array(tpx), speed, dropped)


# --------------------------------------------------------------------------------------------
# MP4 timestamps: OpenCV's writer is constant-rate, so the sample table is rewritten in place
# --------------------------------------------------------------------------------------------
def set_frame_times(path: str | Path, times: Sequence[float], timescale: int) -> None:
    """Rewrite the video track's time-to-sample table (``stts``) of an MP4 so that sample k is
    presented at ``times[k] - times[0]`` s (rounded to 1/``timescale`` s).

    OpenCV's MP4 writer puts ``moov`` after ``mdat``, so growing ``moov`` moves no sample
    data; the box sizes on the path to ``stts`` are fixed up.
    """
    path = Path(path)
    data = bytearray(path.read_bytes())
    times = np.asarray(times, dtype=float)
    ticks = np.round((times - times[0]) * timescale).astype(np.int64)
    deltas = np.diff(ticks)
    last = int(np.median(deltas)) if len(deltas) else 1
    deltas = np.append(deltas, last)
    # Run-length encode the deltas.
    entries: list[tuple[int, int]] = []
    for d in deltas:
        if entries and entries[-1][1] == d:
            entries[-1] = (entries[-1][0] + 1, int(d))
        else:
            entries.append((1, int(d)))
    chain = _find_path(data, 0, len(data), [b"moov", b"trak", b"mdia", b"minf", b"stbl", b"stts"])
    if chain is None:
        raise ValueError(f"{path}: no video sample table found")
    stts_off, stts_size = chain[-1]
    mdat = _find_path(data, 0, len(data), [b"mdat"])
    moov = chain[0]
    if mdat is not None and mdat[0][0] > moov[0]:
        raise ValueError(f"{path}: moov before mdat, cannot grow it in place")
    new = struct.pack(">I4sII", 0, b"stts", 0, len(entries)) + b"".join(
        struct.pack(">II", c, d) for c, d in entries)
    new = struct.pack(">I", len(new)) + new[4:]
    growth = len(new) - stts_size
    data[stts_off:stts_off + stts_size] = new
    for off, size in chain[:-1]:
        struct.pack_into(">I", data, off, size + growth)
    # Durations: the media header (track timescale) and, in the movie timescale, the movie and
    # track headers and the edit list, which would otherwise cut the presentation short.
    total = int(deltas.sum())
    _set_duration(data, [b"moov", b"trak", b"mdia", b"mdhd"], 24, timescale, total)
    mvhd = _find_path(data, 0, len(data), [b"moov", b"mvhd"])
    movie_scale = struct.unpack_from(">I", data, mvhd[-1][0] + 20)[0] if mvhd else 1000
    movie_total = int(round(total / timescale * movie_scale))
    _set_duration(data, [b"moov", b"mvhd"], 24, None, movie_total)
    _set_duration(data, [b"moov", b"trak", b"tkhd"], 28, None, movie_total)
    _set_duration(data, [b"moov", b"trak", b"edts", b"elst"], 16, None, movie_total)
    path.write_bytes(bytes(data))


def _set_duration(data: bytearray, names: list[bytes], offset: int, timescale: int | None,
                  duration: int) -> None:
    """Write a version-0 box's 32-bit duration at ``offset`` (and timescale just before it)."""
    found = _find_path(data, 0, len(data), names)
    if found is None:
        return
    off = found[-1][0]
    if data[off + 8] != 0:       # version 1 boxes (64-bit fields) are not written by OpenCV
        return
    if timescale is not None:
        struct.pack_into(">I", data, off + offset - 4, timescale)
    struct.pack_into(">I", data, off + offset, duration)


def _find_path(data: bytearray, start: int, end: int, names: list[bytes]):
    """Offsets and sizes of the boxes along ``names`` (first match at each level), or None."""
    out = []
    lo, hi = start, end
    for depth, name in enumerate(names):
        found = None
        pos = lo
        while pos + 8 <= hi:
            size, kind = struct.unpack_from(">I4s", data, pos)
            if size < 8:
                break
            if kind == name:
                found = (pos, size)
                break
            pos += size
        if found is None:
            return None
        out.append(found)
        lo, hi = found[0] + 8, found[0] + found[1]
    return out
