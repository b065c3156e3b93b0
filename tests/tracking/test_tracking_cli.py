"""``sandswim track``: files written, CSV columns, overlay video, bag topics, clear errors."""
from __future__ import annotations

import csv
import json

import cv2
import numpy as np
import yaml

from sandswim_ros.cli import main
from tracking_synth import SPEED, small_config


def _config_file(tmp_path):
    path = tmp_path / "run.yaml"
    path.write_text(small_config().to_yaml())
    return path


def test_track_writes_csv_summary_overlay_plot_and_bag(synthetic, tmp_path, capsys):
    sv = synthetic("dropped")
    out = tmp_path / "out"
    bag = tmp_path / "tracks.mcap"
    rc = main(["track", str(sv.video), "--calibration", str(sv.calibration), "--out", str(out),
               "--config", str(_config_file(tmp_path)), "--bag", str(bag), "--no-progress"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "dropped frames: 6" in text and "eta" in text
    rows = list(csv.DictReader((out / "tracks.csv").open()))
    assert list(rows[0].keys()) == ["t", "head_x", "head_y", "tail_x", "tail_y", "head_status",
                                    "tail_status"]
    assert len(rows) == len(sv.times)
    assert {r["head_status"] for r in rows} <= {"detected", "predicted", "interpolated", "lost"}
    t = np.array([float(r["t"]) for r in rows])
    assert np.allclose(t, sv.times, atol=1e-6)
    hx = np.array([float(r["head_x"]) for r in rows])
    assert np.max(np.abs(hx - sv.head[:, 0])) < 3e-3
    summary = json.loads((out / "summary.json").read_text())
    assert summary["dropped_frames"]["missing_frames"] == 6
    assert abs(summary["kinematics"]["speed"] / SPEED - 1) < 0.02
    assert len(summary["kinematics"]["per_cycle"]) == 2
    cap = cv2.VideoCapture(str(out / "overlay.mp4"))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == len(sv.times)
    ok, frame = cap.read()
    assert ok and frame.shape[:2] == (360, 640)
    assert (out / "tracks.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    # The bag, read independently with rosbags.
    from rosbags.highlevel import AnyReader

    with AnyReader([bag]) as reader:
        topics = {c.topic: c.msgtype for c in reader.connections}
        assert topics["/tracking/head"] == "geometry_msgs/msg/PointStamped"
        assert topics["/tracking/tail"] == "geometry_msgs/msg/PointStamped"
        heads = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages()
                 if c.topic == "/tracking/head"]
    assert len(heads) == len(sv.times)
    m = heads[3]
    assert m.header.frame_id == "container"
    assert m.point.z == 0.08
    assert m.header.stamp.sec * 10**9 + m.header.stamp.nanosec == round(sv.times[3] * 1e9)


def test_bad_calibration_is_one_line_error(synthetic, tmp_path, capsys):
    sv = synthetic("plain")
    cal = yaml.safe_load(sv.calibration.read_text())
    cal["image_points"] = cal["image_points"][:3]
    cal["world_points"] = cal["world_points"][:3]
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(cal))
    rc = main(["track", str(sv.video), "--calibration", str(bad), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert err[-1].startswith("sandswim: error: ") and "at least 4" in err[-1]
    assert "Traceback" not in "\n".join(err)


def test_corrupt_video_is_one_line_error(tmp_path, capsys):
    video = tmp_path / "v.mp4"
    video.write_bytes(b"\x00\x00\x00\x18ftypmp42" + b"\x00" * 5000)
    cal = tmp_path / "c.yaml"
    cal.write_text(yaml.safe_dump({"image_points": [[0, 0], [100, 0], [100, 100], [0, 100]],
                                   "world_points": [[0, 0], [0.1, 0], [0.1, 0.1], [0, 0.1]],
                                   "camera_position": [0.05, 0.05, 1.5], "marker_height": 0.08}))
    rc = main(["track", str(video), "--calibration", str(cal), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2 and "sandswim: error: cannot read video" in err and "Traceback" not in err


def test_track_reads_camera_images_from_a_bag(synthetic, tmp_path, capsys):
    """A recording with camera images instead of tracks (CONTRACT §4): half raw, stamps from
    the image headers, JPEG-compressed images on the compressed topic in a second bag."""
    from sandswim_ros.bag import BagWriter
    from sandswim_ros.msgconv import compressed_image_msg, image_msg
    from sandswim_ros.topics import CAMERA_COMPRESSED, CAMERA_IMAGE

    sv = synthetic("plain")
    cap = cv2.VideoCapture(str(sv.video))
    base = 1_700_000_000 * 10**9
    raw_bag, jpg_bag = tmp_path / "raw.mcap", tmp_path / "jpg.mcap"
    with BagWriter(raw_bag) as wr, BagWriter(jpg_bag) as wj:
        for t in sv.times:
            ok, img = cap.read()
            assert ok
            ns = base + int(round(t * 1e9))
            wr.write(CAMERA_IMAGE, image_msg(img, ns), ns)
            wj.write(CAMERA_COMPRESSED, compressed_image_msg(img, ns, quality=92), ns)
    for bag in (raw_bag, jpg_bag):
        out = tmp_path / bag.stem
        rc = main(["track", str(bag), "--calibration", str(sv.calibration), "--out", str(out),
                   "--config", str(_config_file(tmp_path)), "--no-progress"])
        assert rc == 0
        rows = list(csv.DictReader((out / "tracks.csv").open()))
        assert len(rows) == len(sv.times)
        t = np.array([float(r["t"]) for r in rows])
        assert np.allclose(t - base * 1e-9, sv.times, atol=2e-6)
        head = np.array([[float(r["head_x"]), float(r["head_y"])] for r in rows])
        assert np.sqrt(np.mean(np.sum((head - sv.head) ** 2, axis=1))) < 1e-3
        summary = json.loads((out / "summary.json").read_text())
        assert abs(summary["kinematics"]["speed"] / SPEED - 1) < 0.02
        assert (out / "overlay.mp4").stat().st_size > 0
    capsys.readouterr()
    empty = tmp_path / "empty.mcap"
    with BagWriter(empty) as w:
        from sandswim_ros.msgconv import string_msg
        w.write("/sandswim/run_config", string_msg("{}"), 0)
    rc = main(["track", str(empty), "--calibration", str(sv.calibration), "--out",
               str(tmp_path / "e")])
    assert rc == 2 and "no camera images" in capsys.readouterr().err


def test_preview_shows_candidates_and_the_chosen_pair(synthetic, tmp_path, capsys):
    sv = synthetic("plain")
    out = tmp_path / "prev"
    rc = main(["track", str(sv.video), "--calibration", str(sv.calibration), "--out", str(out),
               "--config", str(_config_file(tmp_path)), "--preview"])
    assert rc == 0
    png = out / "preview.png"
    img = cv2.imread(str(png))
    assert img.shape[:2] == (360, 640)
    assert not (out / "tracks.csv").exists()          # a preview only, no tracking
    # The chosen pair is drawn in green around the true head and tail pixels.
    for u, v in (sv.head_px[0], sv.tail_px[0]):
        patch = img[int(v) - 14:int(v) + 15, int(u) - 14:int(u) + 15].reshape(-1, 3)
        assert np.any((patch[:, 1] > 180) & (patch[:, 0] < 60) & (patch[:, 2] < 60))


def test_seeds_start_the_track_and_bad_seeds_are_refused(synthetic, tmp_path, capsys):
    sv = synthetic("plain")
    out = tmp_path / "seeded"
    h, t = sv.head_px[0], sv.tail_px[0]
    rc = main(["track", str(sv.video), "--calibration", str(sv.calibration), "--out", str(out),
               "--config", str(_config_file(tmp_path)), "--no-overlay", "--no-progress",
               "--seed-head", f"{h[0] + 1.5:.1f},{h[1] - 1:.1f}",
               "--seed-tail", f"{t[0]:.1f},{t[1]:.1f}", "--head-colour", "#eb5a28"])
    assert rc == 0
    rows = list(csv.DictReader((out / "tracks.csv").open()))
    assert rows[0]["head_status"] == "detected" and rows[0]["tail_status"] == "detected"
    assert abs(float(rows[0]["head_x"]) - sv.head[0, 0]) < 2e-3
    capsys.readouterr()
    rc = main(["track", str(sv.video), "--calibration", str(sv.calibration), "--out",
               str(tmp_path / "o"), "--seed-head", "700,20"])
    err = capsys.readouterr().err
    assert rc == 2 and "--seed-head 700,20 is outside the 640x360 frame" in err
    rc = main(["track", str(sv.video), "--calibration", str(sv.calibration), "--out",
               str(tmp_path / "o"), "--head-colour", "orange"])
    assert rc == 2 and "--head-colour" in capsys.readouterr().err


def test_strict_fails_when_a_marker_has_no_track(tmp_path, capsys):
    """The bed alone: every point lost, a warning saying why, a preview, and --strict
    exits 3 (without it, 0)."""
    from sim_node.artificial import make_video
    from tracking_synth import small_camera, small_config as cfg_small
    from sim_node.render import RenderOptions

    cfg = cfg_small(robot={"start": {"x": -3.0, "y": -3.0, "heading": 0.0}})
    sv = make_video(tmp_path / "bed.mp4", cfg, small_camera(cfg), RenderOptions(seed=5),
                    duration=0.5, speed=0.0)
    args = ["track", str(sv.video), "--calibration", str(sv.calibration), "--out",
            str(tmp_path / "o"), "--no-overlay", "--no-progress"]
    assert main(args) == 0
    text = capsys.readouterr().out
    assert "warning: no head marker found in any frame:" in text
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert any("no tail marker found" in w for w in summary["warnings"])
    assert (tmp_path / "o" / "preview.png").exists()
    assert main(args + ["--strict"]) == 3
    assert "--strict: the head marker has no usable track" in capsys.readouterr().err
