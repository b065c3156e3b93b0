"""Simulated video: the tracker, run on the rendered overhead camera, recovers the simulated
masts and the simulated swimming (the same code path as a real video)."""
from __future__ import annotations

import numpy as np

from sandswim_core.config import default_config
from sim_node.render import Camera, Renderer
from sim_node.runs import run_wave
from tracking.calibration import from_mapping
from tracking.pipeline import track_sequence


def test_tracker_recovers_the_simulated_markers_from_rendered_frames():
    cfg = default_config()
    res, m = run_wave(cfg, 1.0, cycles=2)                   # 100 fps samples
    cam = Camera.default_for(cfg, width=960, height=400)
    ren = Renderer(cfg, cam)
    calib = from_mapping(cam.calibration_dict(cfg.robot.mast_height))
    frames = [(float(t), ren.render(p, float(t))) for t, p in zip(res.t, res.segment_pose)]
    tr = track_sequence(frames, calib, cfg)
    ok = (tr.head_status == "detected") & (tr.tail_status == "detected")
    assert ok.mean() > 0.95
    err_h = np.linalg.norm(tr.head[ok] - res.head_xy[ok], axis=1)
    err_t = np.linalg.norm(tr.tail[ok] - res.tail_xy[ok], axis=1)
    assert np.median(err_h) < 0.003 and np.median(err_t) < 0.003     # m
    assert err_h.max() < 0.01 and err_t.max() < 0.01
    # the forward speed from the tracked head over whole cycles matches the simulated body's
    t0, t1 = m.window_s
    i0, i1 = np.searchsorted(res.t, [t0, t1])
    v_tracked = (tr.head[i1, 0] - tr.head[i0, 0]) / (res.t[i1] - res.t[i0])
    assert abs(v_tracked - m.speed) < 0.05 * m.speed
