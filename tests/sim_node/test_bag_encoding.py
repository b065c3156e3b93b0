"""The bulk CDR encoder of sim-run writes the same bytes as rclpy's serialiser (exact length)."""
from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("rclpy")

from rclpy.serialization import serialize_message  # noqa: E402

from sandswim_ros import msgconv  # noqa: E402
from sandswim_ros.bag.schema import exact_cdr  # noqa: E402
from sandswim_ros import sim_bag as S  # noqa: E402

NAMES = [f"joint_{i}" for i in range(1, 7)]
STAMPS = np.array([0, 20_000_000, 1_234_567_891, 59_999_999_999])


def _rclpy(msg, type_name):
    """rclpy's bytes, normalised: rclpy leaves its alignment padding uninitialised, so decode
    with the strict ``rosbags`` typestore and re-encode (zero padding) before comparing."""
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    raw = exact_cdr(serialize_message(msg), type_name)
    return bytes(ts.serialize_cdr(ts.deserialize_cdr(raw, type_name), type_name))


def _pose(x, y, h):
    from geometry_msgs.msg import Pose

    p = Pose()
    p.position.x, p.position.y = float(x), float(y)
    p.orientation.z, p.orientation.w = math.sin(h / 2), math.cos(h / 2)
    return p


@pytest.mark.parametrize("velocity, effort", [(False, False), (True, True), (False, True)])
def test_joint_state(velocity, effort):
    rng = np.random.default_rng(1)
    pos, vel, eff = (rng.normal(size=(STAMPS.size, 6)) for _ in range(3))
    cols = S._cols("position", pos)
    if velocity:
        cols.update(S._cols("velocity", vel))
    if effort:
        cols.update(S._cols("effort", eff))
    ours = S.joint_state_layout(NAMES, velocity, effort).fill(STAMPS, **cols)
    for k, ns in enumerate(STAMPS):
        msg = msgconv.joint_state(NAMES, pos[k], int(ns), velocities=vel[k] if velocity else None,
                                  efforts=eff[k] if effort else None)
        assert ours[k] == _rclpy(msg, "sensor_msgs/msg/JointState")


def test_point_clock_poses():
    from geometry_msgs.msg import PoseArray, PoseStamped

    xy = np.array([[0.1, 0.2], [0.3, -0.4], [1.1, 0.36], [0.0, 0.0]])
    pts = S.point_stamped_layout().fill(STAMPS, x=xy[:, 0], y=xy[:, 1], z=np.full(4, 0.08))
    clocks = S.clock_layout().fill(STAMPS)
    h = np.array([0.0, 0.5, -2.0, 3.0])
    segs = np.stack([xy[:, 0], xy[:, 1], h], axis=-1)[:, None, :].repeat(3, axis=1)
    cols = {}
    for i in range(3):
        cols.update(S._pose_cols(f"{i}.", segs[:, i, 0], segs[:, i, 1], segs[:, i, 2]))
    arrays = S.pose_array_layout(3).fill(STAMPS, **cols)
    stamped = S.pose_stamped_layout().fill(STAMPS, **S._pose_cols("", xy[:, 0], xy[:, 1], h))
    for k, ns in enumerate(STAMPS):
        ns = int(ns)
        assert pts[k] == _rclpy(msgconv.point_stamped(xy[k, 0], xy[k, 1], 0.08, ns),
                                "geometry_msgs/msg/PointStamped")
        assert clocks[k] == _rclpy(msgconv.clock_msg(ns), "rosgraph_msgs/msg/Clock")
        pa = PoseArray()
        pa.header.stamp = msgconv.ns_to_stamp(ns)
        pa.header.frame_id = "container"
        pa.poses = [_pose(*segs[k, i]) for i in range(3)]
        assert arrays[k] == _rclpy(pa, "geometry_msgs/msg/PoseArray")
        ps = PoseStamped()
        ps.header.stamp = msgconv.ns_to_stamp(ns)
        ps.header.frame_id = "container"
        ps.pose = _pose(xy[k, 0], xy[k, 1], h[k])
        assert stamped[k] == _rclpy(ps, "geometry_msgs/msg/PoseStamped")


def test_tf_and_camera_info_match_rosbags():
    """tf2_msgs has no wheel: the TFMessage layout is checked against rosbags' Jazzy type, field
    by field, and re-encoded by rosbags to the same bytes."""
    from rosbags.typesys import Stores, get_typestore

    from sandswim_core.config import default_config
    from sandswim_ros import scene
    from sim_node.render import Camera

    ts = get_typestore(Stores.ROS2_JAZZY)
    cfg = default_config()
    rng = np.random.default_rng(3)
    pose = np.concatenate([rng.uniform(0, 1, (STAMPS.size, 7, 2)),
                           rng.uniform(-3, 3, (STAMPS.size, 7, 1))], axis=-1)
    tfs = scene.robot_transforms(pose, cfg.robot)
    lay = S.tf_layout([(p, c) for p, c, _, _ in tfs])
    rows = lay.fill(STAMPS, **S.tf_cols(tfs))
    for k, ns in enumerate(STAMPS):
        msg = ts.deserialize_cdr(rows[k], "tf2_msgs/msg/TFMessage")
        assert bytes(ts.serialize_cdr(msg, "tf2_msgs/msg/TFMessage")) == rows[k]
        for (parent, child, trans, quat), tf in zip(tfs, msg.transforms):
            assert (tf.header.frame_id, tf.child_frame_id) == (parent, child)
            assert tf.header.stamp.sec * 10**9 + tf.header.stamp.nanosec == ns
            t, q = tf.transform.translation, tf.transform.rotation
            assert [t.x, t.y, t.z, q.x, q.y, q.z, q.w] == [*trans[k], *quat[k]]
    cam = Camera.default_for(cfg)
    infos = S.stamped_copies(S.camera_info_cdr(cam), STAMPS)
    for k, ns in enumerate(STAMPS):
        info = ts.deserialize_cdr(infos[k].tobytes(), "sensor_msgs/msg/CameraInfo")
        assert info.header.stamp.sec * 10**9 + info.header.stamp.nanosec == ns
        assert np.allclose(np.asarray(info.k).reshape(3, 3), cam.camera_matrix)
