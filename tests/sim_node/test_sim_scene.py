"""The scene of a sim bag: /tf and /tf_static put the markers where /tracking/* says, and
CameraInfo describes the rendered camera; decoded with ``rosbags`` (an independent reader)."""
from __future__ import annotations

import numpy as np
import pytest

from sandswim_core.config import default_config
from sandswim_ros import scene


@pytest.fixture(scope="module")
def sim_bag(tmp_path_factory):
    from sandswim_ros.cli.sim_run import simulate_sweep

    out = tmp_path_factory.mktemp("scene")
    cfg = default_config().with_changes(robot={"start": {"x": 0.4, "y": 0.2, "heading": 0.3}})
    simulate_sweep(cfg, [1.0], cycles=1, out=out, progress=False)
    return next(out.glob("*.mcap")), cfg


def _read(path):
    from rosbags.highlevel import AnyReader

    msgs: dict[str, list] = {}
    with AnyReader([path]) as reader:
        for conn, _, raw in reader.messages():
            msgs.setdefault(conn.topic, []).append(reader.deserialize(raw, conn.msgtype))
    return msgs


def _stamp(msg):
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def _tq(tf):
    t, q = tf.transform.translation, tf.transform.rotation
    return np.array([t.x, t.y, t.z]), np.array([q.x, q.y, q.z, q.w])


def test_tf_puts_the_markers_where_tracking_says(sim_bag):
    path, cfg = sim_bag
    msgs = _read(path)
    head = {_stamp(m): np.array([m.point.x, m.point.y, m.point.z]) for m in msgs["/tracking/head"]}
    tail = {_stamp(m): np.array([m.point.x, m.point.y, m.point.z]) for m in msgs["/tracking/tail"]}
    assert len(msgs["/tf"]) == len(head) > 50
    worst = 0.0
    for m in msgs["/tf"]:
        tree = {tf.child_frame_id: (tf.header.frame_id, _tq(tf)) for tf in m.transforms}
        assert all(_stamp(tf) == _stamp(m.transforms[0]) for tf in m.transforms)
        for marker, track in (("marker_head", head), ("marker_tail", tail)):
            chain, frame = [], marker
            while frame != "container":
                parent, tq = tree[frame]
                chain.insert(0, tq)
                frame = parent
            pos = scene.compose(chain)
            worst = max(worst, float(np.abs(pos - track[_stamp(m.transforms[0])]).max()))
    assert worst < 1e-9
    # the body frame sits at the body's mid-plane, 4 cm + half the height below the surface
    body = next(tf for tf in msgs["/tf"][0].transforms if tf.child_frame_id == "body")
    assert body.transform.translation.z == pytest.approx(-(0.04 + 0.054 / 2))
    assert body.transform.translation.x == pytest.approx(0.4, abs=1e-6)


def test_static_camera_and_camera_info_describe_the_rendered_camera(sim_bag):
    from sim_node.render import Camera

    path, cfg = sim_bag
    msgs = _read(path)
    cam = Camera.default_for(cfg)
    (static,) = msgs["/tf_static"]
    (tf,) = static.transforms
    assert (tf.header.frame_id, tf.child_frame_id) == ("container", "camera")
    trans, quat = _tq(tf)
    # a surface point projects through the /tf_static pose + CameraInfo K where the renderer's
    # own projection puts it
    info = msgs["/camera/camera_info"][0]
    assert (info.width, info.height, info.header.frame_id) == (cam.width, cam.height, "camera")
    k = np.asarray(info.k).reshape(3, 3)
    r_cam_to_world = scene.quaternion_matrix(quat)
    for point in ([0.2, 0.1, 0.0], [0.9, 0.3, 0.08]):
        p_cam = r_cam_to_world.T @ (np.asarray(point) - trans)
        uv = (k @ p_cam)[:2] / p_cam[2]
        assert uv == pytest.approx(cam.project(np.asarray([point]))[0], abs=1e-6)
    assert len(msgs["/camera/camera_info"]) == len(msgs["/tracking/head"])
