"""Fixtures for the tracking tests (helpers in tracking_synth.py)."""
from __future__ import annotations

import pytest

from sim_node.artificial import make_video
from tracking_synth import CASES, DURATION, SPEED, small_camera, small_config


@pytest.fixture(scope="session")
def synthetic(tmp_path_factory):
    """``synthetic(name)`` -> SyntheticVideo for one of :data:`CASES` (rendered once)."""
    cache = {}
    root = tmp_path_factory.mktemp("videos")

    def get(name):
        if name not in cache:
            opts, dist, drop, extra = CASES[name]
            cfg = small_config()
            cache[name] = make_video(root / f"{name}.mp4", cfg, small_camera(cfg, dist), opts,
                                     duration=DURATION, speed=SPEED, drop=drop,
                                     calibration_extra=extra)
        return cache[name]

    return get


