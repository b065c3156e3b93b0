"""End-to-end tracking on synthetic videos with known truth (real MP4 files, decoded by OpenCV).

Plain case: RMS < 1 mm, no identity swap. Hard cases (same-colour markers, a hand crossing,
dropped frames, lens distortion, uneven/flickering light + JPEG + motion blur + tether wire):
the status says what happened, RMS < 2 mm on detected points, speed within 2 %.
"""
from __future__ import annotations

import numpy as np
import pytest

from tracking import link, pipeline
from tracking.calibration import load_calibration
from tracking_synth import SPEED, position_errors, rms, small_config


def _track(sv, **kw):
    return pipeline.track_video(sv.video, load_calibration(sv.calibration), small_config(), **kw)


def _check_common(sv, res, rms_limit):
    assert len(res.times) == len(sv.times)
    # Real presentation timestamps, gaps included (never index x nominal rate).
    assert np.allclose(res.times - res.times[0], sv.times - sv.times[0], atol=1e-6)
    for est, truth, st in ((res.head, sv.head, res.head_status), (res.tail, sv.tail, res.tail_status)):
        det = st == link.DETECTED
        assert det.sum() > 0.5 * len(st)
        assert rms(position_errors(est[det], truth[det])) < rms_limit
        # Lost points carry no position; every other point has one.
        assert np.all(np.isnan(est[st == link.LOST]))
        assert np.all(np.isfinite(est[st != link.LOST]))
    assert abs(res.kinematics["speed"] / SPEED - 1) < 0.02
    assert res.kinematics["speed_err"] < 0.02 * SPEED


def test_plain_case_sub_millimetre_and_no_swaps(synthetic):
    sv = synthetic("plain")
    res = _track(sv)
    _check_common(sv, res, 1e-3)
    assert np.all(res.head_status == link.DETECTED) and np.all(res.tail_status == link.DETECTED)
    assert res.swaps == []
    # The labels are right, not just consistent: the head track follows the true head.
    assert np.max(position_errors(res.head, sv.head)) < 3e-3
    assert res.summary()["dropped_frames"]["missing_frames"] == 0
    kin = res.kinematics
    assert kin["cycles_used"] == 2 and len(kin["per_cycle"]) == 2
    assert kin["eta"] == pytest.approx(SPEED / (kin["frequency"] * kin["wavelength"]), rel=0.02)
    assert kin["eta_err"] > 0


@pytest.mark.parametrize("case", ["same_colour", "distortion", "light_blur_wire", "colour_hint"])
def test_hard_cases_within_two_millimetres(synthetic, case):
    sv = synthetic(case)
    res = _track(sv)
    _check_common(sv, res, 2e-3)
    assert res.swaps == []


def test_dropped_frames_show_as_timestamp_gaps(synthetic):
    sv = synthetic("dropped")
    res = _track(sv)
    _check_common(sv, res, 2e-3)
    gaps = res.summary()["dropped_frames"]
    assert gaps["missing_frames"] == len(sv.dropped) == 6
    assert [round(g["t"], 3) for g in gaps["gaps"]] == [0.14, 0.49, 0.79]
    # Dropped frames are absent, not invented: no row at their times.
    assert not np.any(np.isclose(res.times[:, None], sv.dropped[None, :] / 100.0).any(axis=1))


def test_occlusion_by_a_hand_is_reported(synthetic):
    sv = synthetic("occlusion")
    res = _track(sv)
    _check_common(sv, res, 2e-3)
    hidden = np.concatenate([res.head_status, res.tail_status])
    assert np.any(hidden != link.DETECTED), "the hand covered a marker: some point must say so"
    during = (res.times >= 0.35) & (res.times <= 0.75)
    not_det = (res.head_status != link.DETECTED) | (res.tail_status != link.DETECTED)
    assert np.all(during[not_det])             # only while the hand was there
    assert res.swaps == []


@pytest.mark.parametrize("case", ["long_hidden", "long_hidden_same_colour"])
def test_long_invisibility_is_lost_not_invented(synthetic, case):
    sv = synthetic(case)
    res = _track(sv)
    st = res.head_status
    lost = st == link.LOST
    assert lost.sum() >= 20                                      # >= 0.2 s without a position
    assert np.all(np.isnan(res.head[lost]))
    # The long gap is not bridged (a one-frame miss elsewhere may be interpolated).
    hidden = (res.times >= 0.38) & (res.times <= 0.87)       # the hand passes 0.4-0.85 s
    assert not np.any(st[hidden] == link.INTERPOLATED), "a long gap must not be bridged"
    assert np.mean(st[~hidden] == link.DETECTED) > 0.9
    # The marker is found again after the hand leaves, with the right identity.
    after = res.times > 0.9
    assert np.all(st[after] == link.DETECTED)
    assert rms(position_errors(res.head[after], sv.head[after])) < 2e-3
    assert rms(position_errors(res.head[st == link.DETECTED], sv.head[st == link.DETECTED])) < 2e-3
    assert np.all(res.tail_status == link.DETECTED)
    # The speed still comes out from the cycle ends that were seen.
    assert abs(res.kinematics["speed"] / SPEED - 1) < 0.02


def test_wrong_start_heading_is_fixed_by_direction_of_travel(synthetic):
    """A config claiming the robot faces -x: the tracker labels by that first, then the body's
    travel (towards +x) shows head and tail were swapped; the swap is reported and undone."""
    sv = synthetic("plain")
    cfg = small_config(robot={"start": {"x": 0.30, "y": 0.18, "heading": 3.14159}})
    res = pipeline.track_video(sv.video, load_calibration(sv.calibration), cfg)
    assert len(res.swaps) == 1 and "whole run" in res.swaps[0].reason
    assert rms(position_errors(res.head, sv.head)) < 1e-3
    assert rms(position_errors(res.tail, sv.tail)) < 1e-3


def test_short_gap_interpolated_long_gap_lost():
    t = np.arange(40) * 0.01
    xy = np.column_stack([np.sin(t * 6.0), np.cos(t * 6.0)])
    st = np.array([link.DETECTED] * 40, dtype=object)
    st[5:8] = link.PREDICTED          # 0.04 s between detections: interpolated
    st[15:35] = link.PREDICTED        # 0.21 s: lost
    st[37:] = link.PREDICTED          # at the end, within the prediction horizon: kept
    noisy = xy.copy()
    noisy[st != link.DETECTED] += 0.5  # what an online prediction might have guessed
    out, status = link.fill_gaps(t, noisy, st, max_gap_s=0.1, max_predict_s=0.05)
    assert list(status[5:8]) == [link.INTERPOLATED] * 3
    assert np.max(np.abs(out[5:8] - xy[5:8])) < 1e-4
    assert list(status[15:35]) == [link.LOST] * 20 and np.all(np.isnan(out[15:35]))
    assert list(status[37:]) == [link.PREDICTED] * 3


def test_summary_lists_what_happened_when(synthetic):
    sv = synthetic("long_hidden")
    events = _track(sv).summary()["events"]
    lost = [e for e in events if e["marker"] == "head" and e["status"] == "lost"]
    assert lost and lost[0]["frames"] >= 20
    assert 0.38 <= lost[0]["t_start"] <= 0.6 and lost[0]["t_end"] <= 0.9


def test_video_without_markers_reports_lost_everywhere(tmp_path):
    """A bed with no robot in view (the renderer with the masts far outside the image): the
    tracker must not invent markers from look-alike particles."""
    from sim_node.render import Renderer, RenderOptions
    from sim_node.artificial import wave_poses
    from tracking_synth import small_camera
    import cv2

    cfg = small_config()
    cam = small_camera(cfg)
    ren = Renderer(cfg, cam, RenderOptions(seed=31))
    poses = wave_poses(cfg, np.zeros(1), 0.0)[0].copy()
    poses[:, 0] += 5.0                                   # robot 5 m away: only the bed is seen
    path = tmp_path / "bed.mp4"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 100, (cam.width, cam.height))
    for k in range(30):
        w.write(ren.render(poses, k * 0.01))
    w.release()
    calib = tmp_path / "c.yaml"
    cam.write_calibration(calib, cfg.robot.mast_height)
    res = pipeline.track_video(path, load_calibration(calib), cfg)
    assert np.all(res.head_status == link.LOST) and np.all(res.tail_status == link.LOST)
    assert np.all(np.isnan(res.head)) and res.kinematics["speed"] is None


def test_calibration_for_another_image_size_is_refused(synthetic, tmp_path):
    import yaml

    from sandswim_core.errors import UserError

    sv = synthetic("plain")
    raw = yaml.safe_load(sv.calibration.read_text())
    raw["image_size"] = [1280, 720]
    other = tmp_path / "c.yaml"
    other.write_text(yaml.safe_dump(raw))
    with pytest.raises(UserError, match="calibrated for 1280x720 px images but video"):
        pipeline.track_video(sv.video, load_calibration(other), small_config())


def test_lateral_amplitudes_match_the_truth(synthetic):
    """Per-cycle lateral amplitudes from the tracks agree with those of the true marker paths
    (heading 0: lateral = y), to a millimetre."""
    sv = synthetic("plain")
    res = _track(sv)
    for name, truth in (("head", sv.head), ("tail", sv.tail)):
        for cyc in res.kinematics["per_cycle"]:
            sel = (sv.times >= cyc["t_start"]) & (sv.times <= cyc["t_end"])
            y = truth[sel, 1]
            tt = sv.times[sel]
            y = y - np.polyval(np.polyfit(tt - tt[0], y, 1), tt - tt[0])
            assert cyc[f"{name}_lateral_amplitude"] == pytest.approx(0.5 * (y.max() - y.min()),
                                                                      abs=1e-3)
            assert cyc["speed"] == pytest.approx(SPEED, rel=0.03)


def test_full_resolution_uses_the_downsampled_window_accurately(tmp_path):
    """At 1280 x 720 the marker is ~12 px in radius and is searched in a 2x area-downsampled
    window: still sub-millimetre (and sub-pixel) on the default camera."""
    from sim_node.render import Camera, RenderOptions
    from sim_node.artificial import make_video
    from tracking.preprocess import working_factor

    cfg = small_config()
    cam = Camera.default_for(cfg)
    sv = make_video(tmp_path / "hd.mp4", cfg, cam, RenderOptions(seed=41), duration=0.5,
                    speed=SPEED)
    cal = load_calibration(sv.calibration)
    assert working_factor(cal.marker_radius_px()) == 2
    res = pipeline.track_video(sv.video, cal, cfg)
    assert np.all(res.head_status == link.DETECTED) and np.all(res.tail_status == link.DETECTED)
    for est, truth in ((res.head, sv.head), (res.tail, sv.tail)):
        assert rms(position_errors(est, truth)) < 0.5e-3
