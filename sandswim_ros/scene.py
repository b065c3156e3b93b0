"""The 3-D scene of a run as ROS frames (CONTRACT §3 ``/tf``, ``/tf_static``, ``CameraInfo``).

Pure numpy: the simulator node (live) and ``sim-run`` (bags, :mod:`sandswim_ros.sim_bag`) both
take their transforms from here, so a live graph and a recorded run put body, markers and camera
in the same places.

Frames (parent -> child):

* ``container`` -> ``body``: the body position (centroid of the segment centres) and mean
  heading, at the height of the body's mid-plane, ``-(robot.depth + robot.height / 2)`` m;
* ``body`` -> ``segment_1..N``: each segment centre and heading relative to the body;
* ``segment_1`` -> ``marker_head`` and ``segment_N`` -> ``marker_tail``: the mast tops, straight
  above the segment centre, ``robot.mast_height`` m above the surface (so composed with the
  frames above they land where ``/tracking/head`` and ``/tracking/tail`` put the markers);
* ``container`` -> ``camera`` (static): the camera's optical frame (OpenCV / REP 103 optical
  convention: z along the optical axis, x to the right of the image, y down), the ``frame_id``
  of the image topics.
"""
from __future__ import annotations

import numpy as np

CONTAINER = "container"
BODY = "body"
CAMERA = "camera"
MARKER_HEAD = "marker_head"
MARKER_TAIL = "marker_tail"


def segment_frame(i: int) -> str:
    """``segment_i`` (1 = head)."""
    return f"segment_{i}"


def yaw_quaternion(yaw) -> np.ndarray:
    """Quaternions (..., 4) as (x, y, z, w) of rotations by ``yaw`` rad about z."""
    yaw = np.asarray(yaw, dtype=float)
    out = np.zeros(yaw.shape + (4,))
    out[..., 2] = np.sin(0.5 * yaw)
    out[..., 3] = np.cos(0.5 * yaw)
    return out


def matrix_quaternion(r: np.ndarray) -> np.ndarray:
    """(x, y, z, w) of a 3 x 3 rotation matrix (Shepperd's method: stable for every rotation)."""
    r = np.asarray(r, dtype=float)
    tr = np.trace(r)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = [(r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, 0.25 * s]
    else:
        i = int(np.argmax(np.diag(r)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + r[i, i] - r[j, j] - r[k, k])
        q = [0.0, 0.0, 0.0, (r[k, j] - r[j, k]) / s]
        q[i] = 0.25 * s
        q[j] = (r[j, i] + r[i, j]) / s
        q[k] = (r[k, i] + r[i, k]) / s
    q = np.asarray(q)
    return q / np.linalg.norm(q)


def body_height(robot) -> float:
    """z (m, container frame) of the body's mid-plane: ``robot.depth`` below the surface at its top."""
    return -(float(robot.depth) + 0.5 * float(robot.height))


def robot_transforms(segment_pose: np.ndarray, robot) -> list[tuple[str, str, np.ndarray, np.ndarray]]:
    """The moving frames of samples ``segment_pose`` (T, N, 3: x, y, heading per segment, m/rad).

    Returns ``[(parent, child, translation (T, 3) m, rotation (T, 4) x/y/z/w), ...]`` in the
    order the frames nest (body, segments, markers).
    """
    pose = np.asarray(segment_pose, dtype=float)
    if pose.ndim == 2:
        pose = pose[None]
    t, n = pose.shape[:2]
    bx, by = pose[:, :, 0].mean(axis=1), pose[:, :, 1].mean(axis=1)
    bh = pose[:, :, 2].mean(axis=1)
    zb = body_height(robot)
    out = [(CONTAINER, BODY, np.column_stack([bx, by, np.full(t, zb)]), yaw_quaternion(bh))]
    c, s = np.cos(bh), np.sin(bh)
    for i in range(n):
        dx, dy = pose[:, i, 0] - bx, pose[:, i, 1] - by
        rel = np.column_stack([c * dx + s * dy, -s * dx + c * dy, np.zeros(t)])
        out.append((BODY, segment_frame(i + 1), rel, yaw_quaternion(pose[:, i, 2] - bh)))
    up = np.tile([0.0, 0.0, float(robot.mast_height) - zb], (t, 1))
    still = yaw_quaternion(np.zeros(t))
    out.append((segment_frame(1), MARKER_HEAD, up, still))
    out.append((segment_frame(n), MARKER_TAIL, up.copy(), still.copy()))
    return out


def camera_transform(camera) -> tuple[np.ndarray, np.ndarray]:
    """``container`` -> ``camera`` (optical frame) of a :class:`sim_node.render.Camera`:
    translation (3,) m and rotation (4,) x/y/z/w."""
    world_to_camera = np.asarray(camera.rotation(), dtype=float)
    return np.asarray(camera.position, dtype=float), matrix_quaternion(world_to_camera.T)


def camera_info_fields(camera) -> dict:
    """The ``sensor_msgs/CameraInfo`` fields of a pinhole camera (OpenCV ``plumb_bob`` lens)."""
    k = [camera.fx, 0.0, camera.cx, 0.0, camera.fy, camera.cy, 0.0, 0.0, 1.0]
    p = [camera.fx, 0.0, camera.cx, 0.0, 0.0, camera.fy, camera.cy, 0.0, 0.0, 0.0, 1.0, 0.0]
    return {"height": int(camera.height), "width": int(camera.width),
            "distortion_model": "plumb_bob", "d": [float(v) for v in camera.dist_coeffs],
            "k": [float(v) for v in k], "r": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            "p": [float(v) for v in p]}


def compose(chain: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """Position (3,) of the last frame of ``chain`` [(translation, quaternion xyzw), ...] (root
    first) in the root frame (for tests and tools that check a /tf tree)."""
    pos = np.zeros(3)
    rot = np.eye(3)
    for trans, quat in chain:
        pos = pos + rot @ np.asarray(trans, dtype=float)
        rot = rot @ quaternion_matrix(quat)
    return pos


def quaternion_matrix(q) -> np.ndarray:
    """3 x 3 rotation matrix of a unit quaternion (x, y, z, w)."""
    x, y, z, w = (float(v) for v in q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
