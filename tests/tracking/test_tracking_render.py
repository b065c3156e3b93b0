"""The overhead-camera renderer: geometry, determinism, hard-case options, calibration file."""
from __future__ import annotations

import numpy as np
import yaml

from sim_node.render import Camera, HandPass, Renderer, RenderOptions
from sim_node.artificial import wave_poses
from tracking.calibration import from_mapping
from tracking_synth import small_camera, small_config


def _poses(cfg, t=0.0):
    return wave_poses(cfg, np.array([t]), 0.05)[0]


def test_default_camera_sees_the_whole_container():
    cfg = small_config()
    cam = Camera.default_for(cfg)
    assert (cam.width, cam.height) == (1280, 720)
    corners = np.array([[0, 0, 0], [1.10, 0, 0], [1.10, 0.36, 0], [0, 0.36, 0]], float)
    uv = cam.project(corners)
    assert np.all((uv >= 0) & (uv < [cam.width, cam.height]))
    # Image u along +x, v along -y.
    assert uv[1, 0] > uv[0, 0] and uv[3, 1] < uv[0, 1]


def test_markers_are_drawn_where_the_camera_projects_them():
    cfg = small_config()
    cam = small_camera(cfg)
    ren = Renderer(cfg, cam, RenderOptions(seed=1, noise_sigma=0))
    poses = _poses(cfg)
    img = ren.render(poses, 0.0).astype(float)
    px = ren.marker_pixels(poses)
    world = ren.marker_world(poses)
    assert np.allclose(world[:, 2], cfg.robot.mast_height)
    assert np.allclose(world[0, :2], poses[0, :2]) and np.allclose(world[1, :2], poses[-1, :2])
    marker = np.array(ren.head_color)
    for u, v in px:
        centre = img[int(round(v)), int(round(u))]
        assert np.linalg.norm(centre - marker) < 80      # the ball's colour at its centre
        assert np.linalg.norm(img[int(round(v)), int(round(u)) + 12] - marker) > 80  # bed beside


def test_seeded_and_deterministic():
    cfg = small_config()
    cam = small_camera(cfg)
    from sim_node import render

    a = Renderer(cfg, cam, RenderOptions(seed=3)).render(_poses(cfg), 0.0)
    render._BED_CACHE.clear()                    # draw the bed again, not from the cache
    b = Renderer(cfg, cam, RenderOptions(seed=3)).render(_poses(cfg), 0.0)
    c = Renderer(cfg, cam, RenderOptions(seed=4)).render(_poses(cfg), 0.0)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


def test_hard_case_options_change_the_image():
    cfg = small_config()
    cam = small_camera(cfg)
    poses = _poses(cfg, 0.1)
    base = Renderer(cfg, cam, RenderOptions(seed=2, noise_sigma=0)).render(poses, 0.1)
    px = Renderer(cfg, cam).marker_pixels(poses)
    hand = HandPass(0.0, 1.0, start=(0.4, 0.18), end=(0.4, 0.19), size=0.3)
    hidden = Renderer(cfg, cam, RenderOptions(seed=2, noise_sigma=0, hands=(hand,))).render(poses, 0.5)
    u, v = np.round(px[0]).astype(int)
    assert np.linalg.norm(hidden[v, u].astype(float) - (110, 150, 205)) < 30   # skin over the head
    flick = Renderer(cfg, cam, RenderOptions(seed=2, noise_sigma=0, flicker=0.3)).render(poses, 0.1)
    assert abs(flick.mean() - base.mean()) > 1.0
    jpeg = Renderer(cfg, cam, RenderOptions(seed=2, noise_sigma=0, jpeg_quality=20)).render(poses, 0.1)
    assert 0 < np.abs(jpeg.astype(int) - base).mean() < 30
    same = Renderer(cfg, cam, RenderOptions(seed=2, same_color=True))
    assert np.array_equal(same.head_color, np.array(RenderOptions().particle_color, np.float32))


def test_calibration_dict_is_a_valid_contract_file(tmp_path):
    cfg = small_config()
    cam = small_camera(cfg, (-0.2, 0.05, 0.0, 0.0, 0.0))
    path = cam.write_calibration(tmp_path / "c.yaml", cfg.robot.mast_height)
    raw = yaml.safe_load(path.read_text())
    for key in ("image_points", "world_points", "camera_position", "marker_height",
                "camera_matrix", "dist_coeffs"):
        assert key in raw
    assert len(raw["image_points"]) == len(raw["world_points"]) >= 4
    assert raw["marker_height"] == cfg.robot.mast_height
    assert np.allclose(raw["camera_position"][2], 1.5)
    assert from_mapping(raw).residual_rms < 1e-5


def test_dropped_frames_option_is_seeded_and_leaves_gaps(tmp_path):
    from sim_node.artificial import make_video
    from tracking.video import VideoReader

    cfg = small_config()
    cam = small_camera(cfg).with_resolution(320, 180)
    ren = Renderer(cfg, cam, RenderOptions(seed=5, drop_probability=0.1))
    drops = [k for k in range(200) if ren.dropped(k)]
    assert drops == [k for k in range(200) if Renderer(cfg, cam, RenderOptions(
        seed=5, drop_probability=0.1)).dropped(k)]
    assert 5 < len(drops) < 40
    sv = make_video(tmp_path / "d.mp4", cfg, cam, RenderOptions(seed=5, drop_probability=0.1),
                    duration=0.5)
    assert list(sv.dropped) == [k for k in drops if k < 50]
    times = [f.t for f in VideoReader(sv.video)]
    assert np.allclose(times, sv.times) and len(times) == 50 - len(sv.dropped)
