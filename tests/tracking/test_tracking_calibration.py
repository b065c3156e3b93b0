"""Calibration file (CONTRACT §7): homography, undistortion, parallax, clear errors."""
from __future__ import annotations

import numpy as np
import pytest
import yaml

from sandswim_core.errors import UserError
from tracking.calibration import CalibrationError, from_mapping, load_calibration

from tracking_synth import small_camera, small_config


def _calib(dist=None, **kw):
    cfg = small_config()
    cam = small_camera(cfg, dist)
    return cam, cam.calibration_dict(cfg.robot.mast_height, **kw)


@pytest.mark.parametrize("dist", [None, (-0.25, 0.08, 0.001, -0.001, 0.0)])
def test_marker_pixels_map_back_to_their_ground_point(dist):
    cam, raw = _calib(dist)
    cal = from_mapping(raw)
    rng = np.random.default_rng(0)
    xy = np.column_stack([rng.uniform(0.1, 1.0, 50), rng.uniform(0.05, 0.3, 50)])
    h = raw["marker_height"]
    uv = cam.project(np.column_stack([xy, np.full(50, h)]))
    back = cal.image_to_world(uv)
    assert np.max(np.abs(back - xy)) < 2e-5           # 0.02 mm: exact geometry
    assert np.max(np.abs(cal.world_to_image(xy) - uv)) < 0.02
    # Without the parallax correction the error is the 5-6 % the REFERENCE warns about.
    naive = cal.image_to_surface(uv)
    c = np.asarray(raw["camera_position"][:2])
    ratio = np.linalg.norm(naive - c, axis=1) / np.linalg.norm(xy - c, axis=1)
    H = raw["camera_position"][2]
    assert np.allclose(ratio, H / (H - h), rtol=1e-4)


def test_distortion_matters():
    """Dropping the lens model from a distorted camera's calibration costs millimetres."""
    cam, raw = _calib((-0.25, 0.08, 0.001, -0.001, 0.0))
    raw_no_lens = {k: v for k, v in raw.items() if k not in ("camera_matrix", "dist_coeffs")}
    xy = np.array([[0.15, 0.05], [1.0, 0.32], [0.55, 0.18]])
    uv = cam.project(np.column_stack([xy, np.full(3, raw["marker_height"])]))
    err = np.linalg.norm(from_mapping(raw_no_lens).image_to_world(uv) - xy, axis=1)
    assert err.max() > 0.002          # beyond the 2 mm the hard cases must meet
    assert from_mapping(raw).residual_rms < 1e-5


def test_file_round_trip(tmp_path):
    cfg = small_config()
    cam = small_camera(cfg)
    path = cam.write_calibration(tmp_path / "c.yaml", cfg.robot.mast_height)
    cal = load_calibration(path)
    assert cal.marker_height == pytest.approx(0.08)
    assert len(cal.image_points) >= 4
    assert cal.marker_radius_px() == pytest.approx(0.01 * cam.fx / (1.5 - 0.08), rel=0.02)


def test_fewer_than_four_points_is_a_clear_error():
    _, raw = _calib()
    raw["image_points"] = raw["image_points"][:3]
    raw["world_points"] = raw["world_points"][:3]
    with pytest.raises(CalibrationError, match="3 calibration points; a homography needs at least 4"):
        from_mapping(raw, "c.yaml")


@pytest.mark.parametrize("change, message", [
    ({"world_points": [[0, 0], [1, 0], [1, 1], [0, 1], [0.5, 0.5]]}, "must pair up"),
    ({"camera_position": [0.5, 0.2, 0.05]}, "must exceed marker_height"),
    ({"image_points": "abc"}, "image_points must be a list"),
    ({"marker_colors": {"nose": "#ff0000"}}, "use head, tail or both"),
    ({"dist_coeffs": [0.1, 0.2, 0.3]}, "dist_coeffs must be"),
])
def test_inconsistent_files_name_the_problem(change, message):
    _, raw = _calib()
    raw.update(change)
    with pytest.raises(CalibrationError, match=message):
        from_mapping(raw, "c.yaml")


def test_collinear_points_are_refused():
    raw = {"image_points": [[0, 0], [10, 0], [20, 0], [30, 0]],
           "world_points": [[0, 0], [0.1, 0], [0.2, 0], [0.3, 0]],
           "camera_position": [0.5, 0.2, 1.5], "marker_height": 0.08}
    with pytest.raises(CalibrationError, match="homography"):
        from_mapping(raw)


def test_unreadable_and_malformed_files(tmp_path):
    with pytest.raises(CalibrationError, match="cannot read calibration file"):
        load_calibration(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("image_points: [[1, 2], [3\n  marker: {")
    with pytest.raises(CalibrationError, match="malformed YAML"):
        load_calibration(bad)
    binary = tmp_path / "bin.yaml"
    binary.write_bytes(bytes(range(256)) * 4)
    with pytest.raises(UserError):
        load_calibration(binary)
    missing = tmp_path / "m.yaml"
    missing.write_text(yaml.safe_dump({"image_points": [[0, 0]]}))
    with pytest.raises(CalibrationError, match="world_points is missing"):
        load_calibration(missing)
