"""The tracker on footage it was not built with: videos from the independent generator
(``independent_synth.py``: its own camera, image model, kinematics and H.264 encoder), given
only the CONTRACT §7 calibration (no marker size or colour hints). A handful of the
``bench/tracking_corpus.py`` variants, small (640 x 360, 1.2 s)."""
from __future__ import annotations

import numpy as np
import pytest

import independent_synth as synth
from sandswim_core.config import default_config
from tracking import link, pipeline
from tracking.calibration import load_calibration

WIDTH, HEIGHT, DURATION = 640, 360, 1.2


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    root = tmp_path_factory.mktemp("independent")
    cache = {}

    def get(seed, **changes):
        key = (seed, tuple(sorted(changes.items())))
        if key not in cache:
            v = synth.random_variant(seed, WIDTH, HEIGHT, DURATION)
            for k, val in changes.items():
                setattr(v, k, val)
            cache[key] = synth.make(v, root / f"v{seed}_{len(cache)}.mp4")
        return cache[key]

    return get


def _track(truth):
    cfg = default_config().with_changes(**synth.run_config_mapping(truth.variant))
    return pipeline.track_video(truth.video, load_calibration(truth.calibration), cfg)


def test_generator_calibration_is_exact(corpus):
    """The generator's own camera (tilt, distortion written out by hand) and the calibration
    file it writes agree with the tracker's calibration code to well under a millimetre."""
    truth = corpus(1)
    cal = load_calibration(truth.calibration)
    for px, world in ((truth.head_px, truth.head), (truth.tail_px, truth.tail)):
        err = np.linalg.norm(cal.image_to_world(px) - world, axis=1)
        assert err.max() < 2e-4


def test_timestamps_keep_the_dropped_frames(corpus):
    truth = corpus(2, drops=(20, 21, 22, 60))
    res = _track(truth)
    assert np.allclose(res.times - res.times[0], truth.times - truth.times[0], atol=2e-3)
    assert res.summary()["dropped_frames"]["missing_frames"] == 4


def _score(truth, res):
    out = {}
    for j, (name, est, st) in enumerate((("head", res.head, res.head_status),
                                         ("tail", res.tail, res.tail_status))):
        true = (truth.head, truth.tail)[j]
        vis = truth.visible[:, j]
        det = st == link.DETECTED
        err = np.linalg.norm(est - true, axis=1)
        good = det & vis & (err < 0.005)
        out[name] = (good.sum() / vis.sum(), float(np.sqrt(np.mean(err[det & vis] ** 2))))
    return out


# Darker than a bright bed with the tether wire and the walls in view; two hues of balls
# smaller than the 20 mm default; the plain case: nothing of them is hinted.
@pytest.mark.parametrize("seed, changes", [
    (1, {}),                                                       # 21 mm, tether
    (4, {"drops": ()}),                                            # 17 mm, darker than bed, tether
    (7, {"ball": 0.012, "head_colour": (40, 110, 230), "tail_colour": (200, 120, 40),
         "bed_colour": (200, 215, 225), "hand": None}),            # 12 mm, orange and blue
])
def test_tracked_without_priors(corpus, seed, changes):
    truth = corpus(seed, **changes)
    res = _track(truth)
    scores = _score(truth, res)
    for name, (rate, rms) in scores.items():
        assert rate >= 0.95, (name, rate, res.warnings)
        # the 1.5 mm target, here at 640 x 360 (1.9 mm per pixel)
        assert rms < 1.5e-3, (name, rms)
    assert abs(res.kinematics["speed"] / truth.speed - 1) < 0.03


def test_what_it_cannot_track_it_says(corpus):
    """A bed-coloured ball under a hand: whatever is not tracked ends with a warning that
    names a cause (never a silent "detected" of a wrong object with warnings: [])."""
    truth = corpus(5, hand=(0.3, 0.8))
    res = _track(truth)
    scores = _score(truth, res)
    bad = [n for n, (rate, rms) in scores.items() if rate < 0.95 or rms > 1.5e-3]
    if bad:
        assert res.warnings, scores
        assert any(n in w for n in bad for w in res.warnings)


def test_bed_without_robot_is_lost_with_a_reason(corpus, tmp_path):
    """No marker in view: every point lost, and the warning says why."""
    truth = corpus(8, start=(-2.0, -2.0))
    res = _track(truth)
    assert np.all(res.head_status == link.LOST) and np.all(res.tail_status == link.LOST)
    assert any(w.startswith("no head marker found") and "blob" in w for w in res.warnings)
