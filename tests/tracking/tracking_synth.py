"""Helpers for the tracking tests: synthetic overhead videos with known truth, rendered by sim_node.render and encoded to real
MP4 files (decoded again by OpenCV in the tests). Small (640 x 360), short (1.2 s at 100 fps),
at 2 Hz so two whole cycles fit; each case is rendered once per test session."""
from __future__ import annotations

import numpy as np
import pytest

from sandswim_core.config import default_config
from sim_node.render import Camera, HandPass, RenderOptions
from sim_node.artificial import make_video

DURATION = 1.2
SPEED = 0.06          # m/s, the truth's body speed
WIDTH, HEIGHT = 640, 360


def small_config(**changes):
    base = {"wave": {"frequency": 2.0, "ramp_cycles": 0.0}}
    for k, v in changes.items():
        base.setdefault(k, {}).update(v)
    return default_config().with_changes(**base)


def small_camera(cfg, dist=None):
    return Camera.default_for(cfg, dist_coeffs=dist).with_resolution(WIDTH, HEIGHT)


#: name -> (render options, camera distortion, dropped frame indices, calibration extra)
CASES = {
    "plain": (RenderOptions(seed=11), None, (), None),
    "same_colour": (RenderOptions(seed=12, same_color=True), None, (), None),
    "occlusion": (RenderOptions(seed=13, hands=(HandPass(0.35, 0.75, start=(0.14, 0.5),
                                                         end=(0.84, -0.2)),)), None, (), None),
    "dropped": (RenderOptions(seed=14), None, (15, 16, 17, 50, 80, 81), None),
    "distortion": (RenderOptions(seed=15), (-0.25, 0.08, 0.001, -0.001, 0.0), (), None),
    "light_blur_wire": (RenderOptions(seed=16, light_gradient=0.5, flicker=0.15, jpeg_quality=60,
                                      motion_blur=0.8, tether=True), None, (), None),
    # A hand resting over the head marker for 0.45 s: far longer than any gap that may be filled.
    "long_hidden": (RenderOptions(seed=17, hands=(HandPass(0.4, 0.85, start=(0.49, 0.12),
                                                           end=(0.49, 0.121), size=0.16),)),
                    None, (), None),
    # The same with markers of the bed's colour: re-acquisition must not grab a look-alike.
    "long_hidden_same_colour": (RenderOptions(seed=19, same_color=True, hands=(
        HandPass(0.4, 0.85, start=(0.49, 0.12), end=(0.49, 0.121), size=0.16),)), None, (), None),
    "colour_hint": (RenderOptions(seed=18, head_color=(40, 90, 235), tail_color=(220, 120, 30)),
                    None, (), {"marker_colors": {"head": "#eb5a28", "tail": [30, 120, 220]}}),
}


def position_errors(est: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Euclidean error per frame (m)."""
    return np.linalg.norm(np.asarray(est) - np.asarray(truth), axis=1)


def rms(e: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(e))))
