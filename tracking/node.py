"""ROS 2 adapter: live marker tracking on the overhead camera stream.

Subscribes to ``/camera/image_raw`` (``sensor_msgs/Image``, bgr8/rgb8/mono8) and
``/camera/image_raw/compressed`` (``sensor_msgs/CompressedImage``, jpeg/png), runs the same
:class:`tracking.link.FrameTracker` as the offline pipeline and publishes
``/tracking/head`` and ``/tracking/tail`` (``geometry_msgs/PointStamped``, metres, ``frame_id``
``container``, z = marker height, stamp = the image's stamp) for every frame in which the
marker is ``detected`` or (briefly) ``predicted``; a ``lost`` marker is not published.
Frames are processed in stamp order; a frame whose stamp is not newer than the last one (the
same image on both topics) is skipped. The run configuration on ``/sandswim/run_config``
(latched) sets the wave frequency and start heading the linker uses.

Parameters: ``calibration`` (path of the CONTRACT §7 YAML, required; read-only, start-up),
``publish_predicted`` (bool, default true; changeable, read at every frame). Topic names are
relative (a namespace moves them). ``/diagnostics`` once a second: frames, rate, status counts.
"""
from __future__ import annotations

import time

from geometry_msgs.msg import PointStamped  # noqa: F401  (type support loaded early)
from rclpy.node import Node
from sensor_msgs.msg import CompressedImage, Image
from std_msgs.msg import String

from sandswim_core.config import RunConfig, default_config, parse_yaml
from sandswim_core.errors import UserError
from sandswim_ros.msgconv import (compressed_image_array, image_array, point_stamped,
                                  stamp_to_ns)
from sandswim_ros import readiness
from sandswim_ros.node_util import OK, WARN, Diagnostics, declare_ranged
from sandswim_ros.topics import (CAMERA_COMPRESSED, CAMERA_IMAGE, RUN_CONFIG, TRACKING_HEAD,
                                 TRACKING_TAIL, qos_for, relative)
from tracking import link
from tracking.calibration import Calibration, load_calibration


def _warm_kernels() -> None:
    """Compile (or load) the numba kernels now, not inside the first camera frame's callback."""
    from tracking import refine

    refine.warm()


class TrackerNode(Node):
    """Live head/tail tracker (see the module docstring)."""

    def __init__(self, calib: Calibration | None = None, cfg: RunConfig | None = None,
                 params: link.TrackerParams | None = None, **kwargs):
        super().__init__("tracker", **kwargs)
        p_cal = declare_ranged(self, "calibration", "", description="tracking calibration YAML "
                               "(CONTRACT §7; start-up only)", read_only=True)
        self._p_pred = declare_ranged(self, "publish_predicted", True,
                                      description="also publish short predictions (status "
                                                  "predicted) while a marker is hidden")
        if calib is None:
            path = p_cal.value
            if not path:
                raise UserError("tracker: parameter 'calibration' (path of the calibration "
                                "YAML) is required")
            calib = load_calibration(path)
        self.calib = calib
        self.cfg = cfg or default_config()
        self.params = params or link.TrackerParams()
        self.tracker = link.FrameTracker(calib, self.cfg, self.params)
        self.pub = {n: self.create_publisher(PointStamped, relative(topic), qos_for(topic))
                    for n, topic in (("head", TRACKING_HEAD), ("tail", TRACKING_TAIL))}
        self.create_subscription(Image, relative(CAMERA_IMAGE), self._on_image,
                                 qos_for(CAMERA_IMAGE))
        self.create_subscription(CompressedImage, relative(CAMERA_COMPRESSED), self._on_compressed,
                                 qos_for(CAMERA_COMPRESSED))
        self.create_subscription(String, relative(RUN_CONFIG), self._on_config,
                                 qos_for(RUN_CONFIG))
        self.diag = Diagnostics(self, "sandswim: tracker")
        self.frames = 0
        self.skipped = 0
        self.bad_images = 0
        self.counts = {n: {s: 0 for s in link.STATUSES} for n in link.NAMES}
        self._last_ns: int | None = None
        self._t0_ns: int | None = None
        self._window = (time.monotonic(), 0)
        self.create_timer(1.0, self._publish_diagnostics)
        readiness.report("compiling", "tracker kernels (numba; cached after the first run)")
        _warm_kernels()
        readiness.report("ready", "kernels warm, subscribed to the camera")

    # ---- inputs ------------------------------------------------------------------------------
    def _on_config(self, msg: String) -> None:
        try:
            cfg = parse_yaml(msg.data, source=RUN_CONFIG)
        except UserError as exc:
            self.get_logger().warning(f"ignoring run config: {exc}")
            return
        self.cfg = cfg
        if self.frames == 0:  # identity/heading rules are fixed once tracking has begun
            self.tracker = link.FrameTracker(self.calib, cfg, self.params)

    def _on_image(self, msg: Image) -> None:
        try:
            img = image_array(msg)
        except ValueError as exc:
            self._bad(str(exc))
            return
        self._process(img, stamp_to_ns(msg.header.stamp))

    def _on_compressed(self, msg: CompressedImage) -> None:
        try:
            img = compressed_image_array(msg)
        except ValueError as exc:
            self._bad(str(exc))
            return
        self._process(img, stamp_to_ns(msg.header.stamp))

    def _bad(self, why: str) -> None:
        self.bad_images += 1
        self.get_logger().warning(f"undecodable camera image: {why}", throttle_duration_sec=5.0)

    # ---- tracking --------------------------------------------------------------------------------
    def _process(self, img, stamp_ns: int) -> None:
        import cv2

        if self._last_ns is not None and stamp_ns <= self._last_ns:
            self.skipped += 1
            return
        self._last_ns = stamp_ns
        if img.ndim == 2:
            img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
        try:
            self.calib.check_image_size(img.shape[1], img.shape[0], "the camera image")
        except UserError as exc:
            self._bad(str(exc))
            return
        if self._t0_ns is None:
            self._t0_ns = stamp_ns
        t = (stamp_ns - self._t0_ns) * 1e-9
        obs = self.tracker.update(img, t)
        self.frames += 1
        publish_pred = bool(self._p_pred.value)
        for name, o in obs.items():
            self.counts[name][o.status] += 1
            if o.status == link.DETECTED or (o.status == link.PREDICTED and publish_pred):
                xy = self.calib.image_to_world([[o.x, o.y]])[0]
                self.pub[name].publish(point_stamped(xy[0], xy[1], self.calib.marker_height,
                                                     stamp_ns))

    def _publish_diagnostics(self) -> None:
        now = time.monotonic()
        t_prev, n_prev = self._window
        rate = (self.frames - n_prev) / max(now - t_prev, 1e-9)
        self._window = (now, self.frames)
        lost = {n: self.counts[n][link.LOST] for n in link.NAMES}
        level = WARN if self.frames and any(
            self.counts[n][link.LOST] > 0.5 * self.frames for n in link.NAMES) else OK
        msg = "tracking" if self.frames else "waiting for camera images"
        self.diag.update(level, msg, frames=self.frames, rate_hz=f"{rate:.1f}",
                         skipped_duplicates=self.skipped, bad_images=self.bad_images,
                         head_lost=lost["head"], tail_lost=lost["tail"],
                         identity_swaps=len(self.tracker.swaps))
