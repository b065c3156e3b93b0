"""Video reading: real presentation timestamps, partial and damaged files, clear errors."""
from __future__ import annotations

import logging

import cv2
import numpy as np
import pytest

from tracking import pipeline
from tracking.mp4times import set_frame_times
from tracking.calibration import load_calibration
from tracking.video import VideoError, VideoReader, frame_gaps
from tracking_synth import small_config


def _write(path, fourcc="mp4v", n=40, size=(160, 96)):
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), 100, size)
    assert w.isOpened()
    for i in range(n):
        img = np.full((size[1], size[0], 3), 60, np.uint8)
        cv2.circle(img, (8 + 3 * i, size[1] // 2), 6, (0, 0, 255), -1)
        w.write(img)
    w.release()
    return path


def test_timestamps_are_the_files_not_index_times_rate(tmp_path):
    path = _write(tmp_path / "v.mp4", n=10)
    times = [0.0, 0.01, 0.02, 0.05, 0.06, 0.07, 0.08, 0.13, 0.14, 0.15]
    set_frame_times(path, times, timescale=100)
    with VideoReader(path) as r:
        got = [f.t for f in r]
        assert r.nominal_fps > 0
    assert np.allclose(got, times, atol=1e-9)
    gaps = frame_gaps(np.array(got))
    assert [g["missing_frames"] for g in gaps] == [2, 4]


def test_truncated_avi_yields_the_frames_it_has(tmp_path, caplog):
    full = _write(tmp_path / "full.avi", "MJPG")
    data = full.read_bytes()
    part = tmp_path / "part.avi"
    part.write_bytes(data[: len(data) * 6 // 10])
    with caplog.at_level(logging.WARNING, logger="tracking.video"):
        with VideoReader(part) as r:
            frames = list(r)
    assert 10 < len(frames) < 40
    assert np.allclose([f.t for f in frames], np.arange(len(frames)) * 0.01)
    assert any("truncated or corrupt" in w for w in r.warnings)
    assert "tracking the frames it has" in caplog.text


def test_partial_synthetic_video_is_tracked_up_to_the_cut(synthetic, tmp_path):
    """Re-encode the plain case as AVI, cut it in half: the pipeline tracks what is there."""
    sv = synthetic("plain")
    cap = cv2.VideoCapture(str(sv.video))
    avi = tmp_path / "plain.avi"
    w = None
    while True:
        ok, img = cap.read()
        if not ok:
            break
        if w is None:
            w = cv2.VideoWriter(str(avi), cv2.VideoWriter_fourcc(*"MJPG"), 100,
                                (img.shape[1], img.shape[0]))
        w.write(img)
    w.release()
    data = avi.read_bytes()
    cut = tmp_path / "cut.avi"
    cut.write_bytes(data[: len(data) // 2])
    res = pipeline.track_video(cut, load_calibration(sv.calibration), small_config())
    n = len(res.times)
    assert 30 < n < len(sv.times)
    assert any("truncated" in w for w in res.warnings)
    err = np.linalg.norm(res.head - sv.head[:n], axis=1)
    assert np.sqrt(np.mean(err ** 2)) < 1e-3


def test_corrupt_middle_stops_with_a_warning(tmp_path):
    full = _write(tmp_path / "c.avi", "MJPG")
    bad = bytearray(full.read_bytes())
    mid = len(bad) // 2
    bad[mid:mid + 3000] = np.random.default_rng(0).integers(0, 256, 3000, dtype=np.uint8).tobytes()
    path = tmp_path / "bad.avi"
    path.write_bytes(bytes(bad))
    with VideoReader(path) as r:
        frames = list(r)
    assert 0 < len(frames) < 40
    assert r.warnings


@pytest.mark.parametrize("content, message", [
    (None, "does not exist"),
    (b"not a video at all " * 50, "cannot read video"),
])
def test_unreadable_files_give_one_clear_error(tmp_path, content, message):
    path = tmp_path / "x.mp4"
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(VideoError, match=message):
        VideoReader(path)


def test_mp4_cut_before_its_index_is_a_clear_error(tmp_path):
    full = _write(tmp_path / "f.mp4")
    data = full.read_bytes()
    path = tmp_path / "cut.mp4"
    path.write_bytes(data[: len(data) // 2])    # OpenCV writes the index (moov) at the end
    with pytest.raises(VideoError, match="truncated"):
        list(VideoReader(path))
