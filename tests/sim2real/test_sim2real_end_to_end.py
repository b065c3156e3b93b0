"""End to end: the "real" runs are simulated with an effect, rendered as overhead-camera video
(sim_node.render) and stored in bags with the camera images only; ``sandswim diagnose
--calibration`` runs the tracker on the video and must still name the effect (parameters within
20 %, held-out error at least halved); without an effect it must find nothing.

Runs: 1, 1.5, 2 Hz x 2 cycles after the ramp, 480 x 270 px at 100 fps.
"""
from __future__ import annotations

import json

import pytest
import yaml

from sandswim_ros.cli import main
from sim2real.synthetic import render_run
from sim_node.effects import effect

from sim2real_bagutil import write_video_bag


def _video_bags_diagnosis(tmp_path, effects) -> dict:
    bags = []
    calib = None
    for k, f in enumerate((1.0, 1.5, 2.0)):
        cfg, ct, cm, frames, calib = render_run(f, cycles=2, effects=effects, seed=k)
        bags.append(str(write_video_bag(cfg, ct, cm, frames, tmp_path / f"run_{f:g}Hz.mcap")))
    cal = tmp_path / "calib.yaml"
    cal.write_text(yaml.safe_dump(calib, sort_keys=False))
    out = tmp_path / "out"
    assert main(["diagnose", *bags, "--calibration", str(cal), "--out", str(out),
                 "--quiet"]) == 0
    return json.loads((out / "report.json").read_text())


def test_video_bags_through_the_tracker_name_the_effect(tmp_path):
    rep = _video_bags_diagnosis(tmp_path, [effect("tether_drag", force=1.0)])
    assert rep["significant_mismatch"] is True
    assert [s["effect"] for s in rep["selected"]] == ["tether_drag"], rep["explanation"]
    assert rep["selected"][0]["parameters"]["force"] == pytest.approx(1.0, rel=0.2)
    cand = next(c for c in rep["candidates"] if c["effect"] == "tether_drag")
    assert cand["heldout_error_after"] <= 0.5 * cand["heldout_error_before"]


def test_video_bags_without_effect_find_nothing(tmp_path):
    rep = _video_bags_diagnosis(tmp_path, [])
    assert rep["significant_mismatch"] is False, rep["explanation"]
    assert rep["selected"] == []


def test_image_only_bag_needs_a_calibration(tmp_path, capsys):
    cfg, ct, cm, frames, _ = render_run(2.0, cycles=1, seed=0, resolution=(160, 90))
    bag = write_video_bag(cfg, ct, cm, frames[:30], tmp_path / "video.mcap")
    assert main(["diagnose", str(bag), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    assert "--calibration" in capsys.readouterr().err
