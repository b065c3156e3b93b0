"""The live tracker node over real Fast DDS: rendered frames in (raw and JPEG), points out."""
from __future__ import annotations

import numpy as np
import pytest

from sim_node.render import Renderer, RenderOptions
from sim_node.artificial import wave_poses
from tracking.calibration import from_mapping
from tracking_synth import small_camera, small_config

pytestmark = pytest.mark.ros


def test_node_publishes_head_and_tail_with_image_stamps(ros_context):
    from geometry_msgs.msg import PointStamped
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from sensor_msgs.msg import CompressedImage, Image

    from sandswim_ros.msgconv import compressed_image_msg, image_msg, string_msg
    from sandswim_ros.testing import spin_until, wait_for_subscribers
    from sandswim_ros.topics import (CAMERA_COMPRESSED, CAMERA_IMAGE, RUN_CONFIG, TRACKING_HEAD,
                                     TRACKING_TAIL, qos_for)
    from std_msgs.msg import String
    from tracking.node import TrackerNode

    cfg = small_config()
    cam = small_camera(cfg)
    ren = Renderer(cfg, cam, RenderOptions(seed=21))
    calib = from_mapping(ren.calibration_dict())
    n = 40
    times = np.arange(n) * 0.01
    poses = wave_poses(cfg, times, 0.06)
    truth = np.array([ren.marker_world(p)[:, :2] for p in poses])          # n x 2 x 2

    tracker = TrackerNode(calib, None, context=ros_context)
    src = Node("camera", context=ros_context)
    raw_pub = src.create_publisher(Image, CAMERA_IMAGE, qos_for(CAMERA_IMAGE))
    jpg_pub = src.create_publisher(CompressedImage, CAMERA_COMPRESSED, qos_for(CAMERA_COMPRESSED))
    cfg_pub = src.create_publisher(String, RUN_CONFIG, qos_for(RUN_CONFIG))
    got = {"head": {}, "tail": {}}

    def collect(name):
        def cb(msg):
            ns = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
            got[name][ns] = (msg.point.x, msg.point.y, msg.point.z, msg.header.frame_id)
        return cb

    sink = Node("sink", context=ros_context)
    sink.create_subscription(PointStamped, TRACKING_HEAD, collect("head"), qos_for(TRACKING_HEAD))
    sink.create_subscription(PointStamped, TRACKING_TAIL, collect("tail"), qos_for(TRACKING_TAIL))
    ex = SingleThreadedExecutor(context=ros_context)
    for node in (tracker, src, sink):
        ex.add_node(node)
    try:
        assert wait_for_subscribers(raw_pub, ex, 1, 10.0)
        assert wait_for_subscribers(jpg_pub, ex, 1, 10.0)
        cfg_pub.publish(string_msg(cfg.to_yaml()))
        spin_until(ex, lambda: tracker.cfg.wave.frequency == 2.0, 5.0)
        assert tracker.cfg.wave.frequency == 2.0          # the run config reached the node
        base = 1_700_000_000 * 10**9
        stamps = [base + int(round(t * 1e9)) for t in times]
        for k in range(n):
            img = ren.render(poses[k], times[k])
            if k < n // 2:
                raw_pub.publish(image_msg(img, stamps[k]))
            else:
                jpg_pub.publish(compressed_image_msg(img, stamps[k], quality=95))
            # Pace like a camera: let the tracker take each frame before the next.
            spin_until(ex, lambda: tracker.frames + tracker.skipped > k, 2.0)
        spin_until(ex, lambda: len(got["head"]) >= tracker.frames and
                   len(got["tail"]) >= tracker.frames, 5.0)
    finally:
        for node in (tracker, src, sink):
            node.destroy_node()
        ex.shutdown()
    assert tracker.frames >= int(0.8 * n)          # best-effort camera QoS may drop a few
    for j, name in enumerate(("head", "tail")):
        assert len(got[name]) >= tracker.frames - 1
        errs = []
        for ns, (x, y, z, frame_id) in got[name].items():
            k = stamps.index(ns)                          # stamp = the image's stamp, exactly
            assert frame_id == "container" and z == pytest.approx(cfg.robot.mast_height)
            errs.append(np.hypot(x - truth[k, j, 0], y - truth[k, j, 1]))
        assert np.sqrt(np.mean(np.square(errs))) < 1e-3
