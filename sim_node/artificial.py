"""Synthetic overhead videos with known truth (in the spirit of ``trackpy.artificial``).

:func:`wave_poses` moves a travelling-wave chain (CONTRACT §2 / Eq. 3) forward at a chosen
speed; :func:`make_video` renders it with :mod:`sim_node.render` (hard cases included), encodes
it to a real MP4 file whose presentation timestamps carry the dropped frames, writes the
CONTRACT §7 calibration beside it and returns the ground truth.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np

from sandswim_core.kinematics import chain_vertices, segment_headings
from sandswim_core.wave import eq3, ramp_duration, smoothstep
from tracking.camera import Camera
from tracking.mp4times import set_frame_times

from .render import Renderer, RenderOptions


def wave_poses(cfg, times: np.ndarray, speed: float, heading: float | None = None,
               ramp: bool = False) -> np.ndarray:
    """Segment-centre poses (T x (N+1) x 3: x, y, heading; m, rad) of a swimming chain.

    The joint angles follow Eq. 3 with ``cfg.wave``; the body position (centroid of the segment
    centres) starts at ``cfg.robot.start`` and moves at ``speed`` m/s along ``heading`` (rad,
    default the start heading); the body heading (mean segment heading) stays constant. With
    ``ramp`` the amplitude ramps up over ``wave.ramp_cycles`` as the controller's does.
    """
    w, r = cfg.wave, cfg.robot
    heading = r.start.heading if heading is None else heading
    times = np.asarray(times, dtype=float)
    beta = eq3(times, w.motors, w.periods, w.frequency, w.amplitude)
    if ramp and w.ramp_cycles > 0:   # the controller's ramp (sandswim_core.wave)
        ramp_s = ramp_duration(w.frequency, w.ramp_cycles)
        beta = beta * np.array([smoothstep(t / ramp_s) for t in times])[:, None]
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
