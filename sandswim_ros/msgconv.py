"""Conversions between ROS messages and plain Python/numpy values (times in integer ns).

The core packages work with numbers and arrays; the node adapters use these helpers to cross
into and out of ROS messages, so every component converts the same way.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np


def stamp_to_ns(stamp) -> int:
    """``builtin_interfaces/Time`` -> integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(ns: int):
    from builtin_interfaces.msg import Time

    ns = int(ns)
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def seconds_to_ns(t: float) -> int:
    return int(round(t * 1e9))


def joint_state(names: Sequence[str], positions: Sequence[float], stamp_ns: int,
                velocities: Sequence[float] | None = None, efforts: Sequence[float] | None = None):
    from sensor_msgs.msg import JointState

    msg = JointState()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.name = list(names)
    msg.position = [float(v) for v in positions]
    if velocities is not None:
        msg.velocity = [float(v) for v in velocities]
    if efforts is not None:
        msg.effort = [float(v) for v in efforts]
    return msg


def joint_positions(msg, names: Sequence[str] | None = None) -> np.ndarray:
    """Positions of a JointState in ``names`` order (default: message order)."""
    pos = np.asarray(msg.position, dtype=float)
    if names is None:
        return pos
    index = {n: i for i, n in enumerate(msg.name)}
    try:
        return np.array([pos[index[n]] for n in names])
    except KeyError as exc:
        raise ValueError(f"JointState lacks joint {exc.args[0]!r}; has {list(msg.name)}") from None


def uint16_array(values: Sequence[int]):
    from std_msgs.msg import UInt16MultiArray

    msg = UInt16MultiArray()
    msg.data = [int(v) for v in values]
    return msg


def string_msg(text: str):
    from std_msgs.msg import String

    return String(data=text)


def point_stamped(x: float, y: float, z: float, stamp_ns: int, frame_id: str = "container"):
    from geometry_msgs.msg import PointStamped

    msg = PointStamped()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = frame_id
    msg.point.x, msg.point.y, msg.point.z = float(x), float(y), float(z)
    return msg


def clock_msg(ns: int):
    from rosgraph_msgs.msg import Clock

    return Clock(clock=ns_to_stamp(ns))


def image_msg(img: np.ndarray, stamp_ns: int, frame_id: str = "camera"):
    """numpy image (H x W x 3 uint8 BGR, or H x W uint8) -> ``sensor_msgs/Image`` bgr8/mono8."""
    from sensor_msgs.msg import Image

    img = np.ascontiguousarray(img, dtype=np.uint8)
    msg = Image()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = frame_id
    msg.height, msg.width = int(img.shape[0]), int(img.shape[1])
    if img.ndim == 2:
        msg.encoding, msg.step = "mono8", int(img.shape[1])
    elif img.ndim == 3 and img.shape[2] == 3:
        msg.encoding, msg.step = "bgr8", int(img.shape[1] * 3)
    else:
        raise ValueError(f"image must be HxW or HxWx3 uint8, got shape {img.shape}")
    msg.is_bigendian = 0
    msg.data = img.tobytes()
    return msg


def image_array(msg) -> np.ndarray:
    """``sensor_msgs/Image`` (bgr8, rgb8, mono8) -> numpy array (BGR or mono)."""
    buf = np.frombuffer(bytes(msg.data), dtype=np.uint8)
    if msg.encoding == "mono8":
        return buf.reshape(msg.height, msg.step)[:, : msg.width]
    if msg.encoding in ("bgr8", "rgb8"):
        arr = buf.reshape(msg.height, msg.step)[:, : msg.width * 3].reshape(msg.height, msg.width, 3)
        return arr[:, :, ::-1] if msg.encoding == "rgb8" else arr
    raise ValueError(f"unsupported image encoding {msg.encoding!r} (bgr8, rgb8, mono8)")


def compressed_image_msg(img: np.ndarray, stamp_ns: int, quality: int = 90, frame_id: str = "camera"):
    import cv2
    from sensor_msgs.msg import CompressedImage

    ok, enc = cv2.imencode(".jpg", img, [int(cv2.IMWRITE_JPEG_QUALITY), quality])
    if not ok:
        raise ValueError("JPEG encoding failed")
    msg = CompressedImage()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = frame_id
    msg.format = "jpeg"
    msg.data = enc.tobytes()
    return msg


def compressed_image_array(msg) -> np.ndarray:
    import cv2

    img = cv2.imdecode(np.frombuffer(bytes(msg.data), dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ValueError("undecodable compressed image")
    return img


def camera_info_msg(camera, stamp_ns: int = 0):
    """``sensor_msgs/CameraInfo`` of a pinhole camera (:func:`sandswim_ros.scene.camera_info_fields`)."""
    from sensor_msgs.msg import CameraInfo

    from .scene import CAMERA, camera_info_fields

    msg = CameraInfo(**camera_info_fields(camera))
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = CAMERA
    return msg


def tf_message(transforms, stamp_ns: int, index: int = 0):
    """``tf2_msgs/TFMessage`` of sample ``index`` of ``scene.robot_transforms``-style output
    ``[(parent, child, translation (T, 3), rotation (T, 4) xyzw), ...]`` (needs tf2_msgs)."""
    from geometry_msgs.msg import TransformStamped
    from tf2_msgs.msg import TFMessage

    stamp = ns_to_stamp(stamp_ns)
    out = []
    for parent, child, trans, quat in transforms:
        tf = TransformStamped()
        tf.header.stamp = stamp
        tf.header.frame_id = parent
        tf.child_frame_id = child
        t, q = trans[index], quat[index]
        tf.transform.translation.x, tf.transform.translation.y, tf.transform.translation.z = (
            float(t[0]), float(t[1]), float(t[2]))
        (tf.transform.rotation.x, tf.transform.rotation.y, tf.transform.rotation.z,
         tf.transform.rotation.w) = (float(v) for v in q)
        out.append(tf)
    return TFMessage(transforms=out)
