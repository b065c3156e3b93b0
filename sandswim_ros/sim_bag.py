"""One encoder of simulated samples into ROS messages (CDR), for bags and the live simulator.

``sandswim sim-run`` writes every message of a run in bulk with numpy through the fixed
layouts here (:class:`_CdrLayout`); the scene (``/tf``, ``/tf_static``, ``CameraInfo``) comes
from :mod:`sandswim_ros.scene`, as in the live simulator node. tf2_msgs has no PyPI wheel: its
messages are encoded here (checked against ``rosbags``' Jazzy types in tests/sim_node), so sim
bags carry ``/tf`` without ROS installed.
"""
from __future__ import annotations

from pathlib import Path


class _CdrLayout:
    """CDR (XCDR1, little endian) layout of one message whose size never changes (fixed
    strings and array lengths), built once with placeholder values; :meth:`fill` then writes
    every message of a run in bulk with numpy (a run has thousands, building rclpy messages
    one by one would cost more than the simulation itself). ``tests/sim_node`` checks the bytes
    against ``rclpy.serialization`` for every type used here."""

    def __init__(self):
        self.buf = bytearray(b"\x00\x01\x00\x00")
        self.stamps: list[tuple[int, int]] = []  # (sec, nanosec) offsets of every header
        self.f64: dict[str, int] = {}
        self.i32: dict[str, int] = {}
        self.u32: dict[str, int] = {}

    def _align(self, n: int) -> None:
        self.buf += b"\x00" * ((-(len(self.buf) - 4)) % n)

    def add_i32(self, name: str) -> None:
        self._align(4)
        self.i32[name] = len(self.buf)
        self.buf += b"\x00" * 4

    def add_u32(self, name: str | None = None, value: int = 0) -> None:
        self._align(4)
        if name:
            self.u32[name] = len(self.buf)
        self.buf += int(value).to_bytes(4, "little")

    def add_f64(self, name: str) -> None:
        self._align(8)
        self.f64[name] = len(self.buf)
        self.buf += b"\x00" * 8

    def add_string(self, text: str) -> None:
        data = text.encode("utf-8") + b"\x00"
        self.add_u32(value=len(data))
        self.buf += data

    def add_header(self, frame_id: str) -> None:
        self.add_stamp()
        self.add_string(frame_id)

    def add_stamp(self) -> None:
        """A ``builtin_interfaces/Time``; every one is filled with the message's stamp."""
        self._align(4)
        self.stamps.append((len(self.buf), len(self.buf) + 4))
        self.buf += b"\x00" * 8

    def add_f64_array(self, prefix: str, n: int) -> None:
        self.add_u32(value=n)
        for i in range(n):
            self.add_f64(f"{prefix}{i}")

    def fill(self, stamps_ns, **values) -> list[bytes]:
        """One payload per stamp; ``values`` maps f64 field names to arrays (T,)."""
        return [row.tobytes() for row in self.fill_array(stamps_ns, **values)]

    def fill_array(self, stamps_ns, **values):
        """Like :meth:`fill`, as one ``(T, size)`` uint8 array (for ``BagWriter.write_bulk``)."""
        import numpy as np

        ns = np.asarray(stamps_ns, dtype=np.int64)
        out = np.tile(np.frombuffer(bytes(self.buf), dtype=np.uint8), (ns.size, 1))
        sec = (ns // 1_000_000_000).astype("<i4").view(np.uint8).reshape(-1, 4)
        nsec = (ns % 1_000_000_000).astype("<u4").view(np.uint8).reshape(-1, 4)
        for s_off, n_off in self.stamps:
            out[:, s_off:s_off + 4] = sec
            out[:, n_off:n_off + 4] = nsec
        for name, off in self.f64.items():
            if name in values:
                col = np.ascontiguousarray(values[name], dtype="<f8").reshape(-1)
                out[:, off:off + 8] = col.view(np.uint8).reshape(-1, 8)
        return out


def string_cdr(text: str) -> bytes:
    """Exact CDR of a std_msgs/String (no rclpy needed: importing it costs ~0.3 s)."""
    data = text.encode("utf-8") + b"\x00"
    return b"\x00\x01\x00\x00" + len(data).to_bytes(4, "little") + data


def _pose_fields(layout: _CdrLayout, prefix: str) -> None:
    for k in ("px", "py", "pz", "qx", "qy", "qz", "qw"):
        layout.add_f64(prefix + k)


def joint_state_layout(names: list[str], velocity: bool, effort: bool) -> _CdrLayout:
    """sensor_msgs/JointState: header (no frame), names, positions [, velocities][, efforts]."""
    lay = _CdrLayout()
    lay.add_header("")
    lay.add_u32(value=len(names))
    for n in names:
        lay.add_string(n)
    lay.add_f64_array("position", len(names))
    lay.add_f64_array("velocity", len(names) if velocity else 0)
    lay.add_f64_array("effort", len(names) if effort else 0)
    return lay


def point_stamped_layout(frame_id: str = "container") -> _CdrLayout:
    lay = _CdrLayout()
    lay.add_header(frame_id)
    for k in ("x", "y", "z"):
        lay.add_f64(k)
    return lay


def clock_layout() -> _CdrLayout:
    lay = _CdrLayout()
    lay.add_stamp()
    return lay


def tf_layout(frames: list[tuple[str, str]]) -> _CdrLayout:
    """tf2_msgs/TFMessage of ``frames`` [(parent, child), ...]: one TransformStamped each, f64
    fields ``{i}.tx .. {i}.qw`` (translation, rotation x/y/z/w)."""
    lay = _CdrLayout()
    lay.add_u32(value=len(frames))
    for i, (parent, child) in enumerate(frames):
        lay.add_header(parent)
        lay.add_string(child)
        for k in ("tx", "ty", "tz", "qx", "qy", "qz", "qw"):
            lay.add_f64(f"{i}.{k}")
    return lay


def tf_cols(transforms) -> dict:
    """The f64 columns of :func:`tf_layout` for ``scene.robot_transforms(...)`` output."""
    cols = {}
    for i, (_, _, trans, quat) in enumerate(transforms):
        for j, k in enumerate(("tx", "ty", "tz")):
            cols[f"{i}.{k}"] = trans[:, j]
        for j, k in enumerate(("qx", "qy", "qz", "qw")):
            cols[f"{i}.{k}"] = quat[:, j]
    return cols


def stamped_copies(cdr: bytes, stamps_ns):
    """``(T, size)`` copies of one CDR message whose header comes first, each with its stamp
    (constant messages: CameraInfo, the static transforms)."""
    lay = _CdrLayout()
    lay.buf = bytearray(cdr)
    lay.stamps = [(4, 8)]
    return lay.fill_array(stamps_ns)


def camera_info_cdr(camera) -> bytes:
    """sensor_msgs/CameraInfo of ``camera`` (frame ``camera``, stamp 0), via ``rosbags``."""
    from sandswim_ros import scene
    from sandswim_ros.bag.schema import typestore

    store = typestore()
    t = store.types
    f = scene.camera_info_fields(camera)
    import numpy as np

    msg = t["sensor_msgs/msg/CameraInfo"](
        header=t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=0, nanosec=0),
                                        frame_id=scene.CAMERA),
        height=f["height"], width=f["width"], distortion_model=f["distortion_model"],
        d=np.array(f["d"]), k=np.array(f["k"]), r=np.array(f["r"]), p=np.array(f["p"]),
        binning_x=0, binning_y=0,
        roi=t["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0,
                                                  do_rectify=False))
    return bytes(store.serialize_cdr(msg, "sensor_msgs/msg/CameraInfo"))


def static_tf_cdr(camera) -> bytes:
    """tf2_msgs/TFMessage with ``container`` -> ``camera`` (stamp 0)."""
    import numpy as np

    from sandswim_ros import scene

    trans, quat = scene.camera_transform(camera)
    lay = tf_layout([(scene.CONTAINER, scene.CAMERA)])
    cols = {f"0.{k}": np.array([v]) for k, v in zip(("tx", "ty", "tz", "qx", "qy", "qz", "qw"),
                                                     [*trans, *quat])}
    return bytes(lay.fill_array([0], **cols)[0])


def pose_array_layout(n: int, frame_id: str = "container") -> _CdrLayout:
    lay = _CdrLayout()
    lay.add_header(frame_id)
    lay.add_u32(value=n)
    for i in range(n):
        _pose_fields(lay, f"{i}.")
    return lay


def pose_stamped_layout(frame_id: str = "container") -> _CdrLayout:
    lay = _CdrLayout()
    lay.add_header(frame_id)
    _pose_fields(lay, "")
    return lay


def _cols(prefix: str, arr) -> dict:
    return {f"{prefix}{i}": arr[:, i] for i in range(arr.shape[1])}


def _pose_cols(prefix: str, x, y, heading) -> dict:
    import numpy as np

    return {prefix + "px": x, prefix + "py": y, prefix + "qz": np.sin(0.5 * heading),
            prefix + "qw": np.cos(0.5 * heading)}


def run_config_yaml(cfg, physics: str, effects, frequency: float) -> str:
    """The run configuration as recorded: the config itself with the wave frequency of this
    run and a ``sim_run`` section saying how it was simulated (physics, effects)."""
    import yaml

    raw = dict(cfg.raw)
    raw["wave"] = dict(raw["wave"], frequency=float(frequency))
    raw["sim_run"] = {"physics": physics, "effects": [e.to_dict() for e in effects]}
    return yaml.safe_dump(raw, sort_keys=False)


def _warm_up_bag_writing() -> None:
    """Pay the once-per-process cost of bag writing (imports of the MCAP, compression and YAML
    libraries; message definitions and QoS text of every contract topic; the camera model and the
    CameraInfo encoder of the scene) before the
    runs, by writing a throwaway bag with every topic registered, so that ``bag_wall_time_s`` of
    the first run is what a bag costs (like the numba warm-up for ``wall_time_s``)."""
    import tempfile

    from sandswim_ros import topics as T
    from sandswim_ros.bag import BagWriter

    with tempfile.TemporaryDirectory(prefix="sandswim-warm-") as tmp:
        with BagWriter(Path(tmp) / "warm.mcap") as w:
            for topic in T.TOPICS:
                w.add_topic(topic)
    # the scene's once-per-process costs: the camera model (OpenCV) and the rosbags type store
    from sim_node.render import Camera

    camera_info_cdr(Camera.default_for(None))


def write_sim_bag(path: Path, res, commands_t, commands, config_yaml: str, camera=None) -> dict:
    """Write one simulated run as a rosbag2 MCAP on sim time (t = 0 at the run start):
    the commands per 20 ms frame, and at every sample (camera rate) /clock, /joint_states
    (angle, rate, torque), /tracking/head and /tracking/tail (mast markers at marker height),
    /sim/segment_poses, /sim/joint_torques, /sim/body_pose, /tf (:mod:`sandswim_ros.scene`)
    and /camera/camera_info; /tf_static (container -> camera) once at t = 0. ``camera``: a
    :class:`sim_node.render.Camera` (default: the rendered camera of the config). Returns
    ``{topic: count}``."""
    import numpy as np

    from sandswim_ros import scene
    from sandswim_ros import topics as T
    from sandswim_ros.bag import BagWriter

    if camera is None:
        from sim_node.render import Camera

        camera = Camera.default_for(res.cfg)
    tfs = scene.robot_transforms(res.segment_pose, res.cfg.robot)

    names = T.joint_names(res.n_joints)
    z = np.full(res.t.size, float(res.cfg.robot.mast_height))
    out_ns = np.round(res.t * 1e9).astype(np.int64)
    cmd_ns = np.round(np.asarray(commands_t) * 1e9).astype(np.int64)
    pose = res.segment_pose
    seg_cols = {}
    for i in range(pose.shape[1]):
        seg_cols.update(_pose_cols(f"{i}.", pose[:, i, 0], pose[:, i, 1], pose[:, i, 2]))
    streams = [  # (topic, stamps, payloads (T, size) uint8)
        (T.JOINT_COMMANDS, cmd_ns, joint_state_layout(names, False, False).fill_array(
            cmd_ns, **_cols("position", np.asarray(commands)))),
        (T.CLOCK, out_ns, clock_layout().fill_array(out_ns)),
        (T.JOINT_STATES, out_ns, joint_state_layout(names, True, True).fill_array(
            out_ns, **_cols("position", res.joint_angle), **_cols("velocity", res.joint_rate),
            **_cols("effort", res.torque))),
        (T.TRACKING_HEAD, out_ns, point_stamped_layout().fill_array(
            out_ns, x=res.head_xy[:, 0], y=res.head_xy[:, 1], z=z)),
        (T.TRACKING_TAIL, out_ns, point_stamped_layout().fill_array(
            out_ns, x=res.tail_xy[:, 0], y=res.tail_xy[:, 1], z=z)),
        (T.SIM_SEGMENT_POSES, out_ns, pose_array_layout(pose.shape[1]).fill_array(
            out_ns, **seg_cols)),
        (T.SIM_JOINT_TORQUES, out_ns, joint_state_layout(names, False, True).fill_array(
            out_ns, **_cols("position", res.joint_angle), **_cols("effort", res.torque))),
        (T.SIM_BODY_POSE, out_ns, pose_stamped_layout().fill_array(
            out_ns, **_pose_cols("", res.body_xy[:, 0], res.body_xy[:, 1], res.heading))),
        (T.TF, out_ns, tf_layout([(p, c) for p, c, _, _ in tfs]).fill_array(out_ns, **tf_cols(tfs))),
        (T.CAMERA_INFO, out_ns, stamped_copies(camera_info_cdr(camera), out_ns)),
    ]
    counts = {s[0]: int(s[1].size) for s in streams}
    # the whole run is written at once (not live), so long chunks: fewer index records to build
    with BagWriter(path, chunk_seconds=30.0) as w:
        w.write_raw(T.RUN_CONFIG, T.TOPICS[T.RUN_CONFIG].type, string_cdr(config_yaml), 0)
        w.write_raw(T.TF_STATIC, T.TOPICS[T.TF_STATIC].type, static_tf_cdr(camera), 0)
        counts[T.RUN_CONFIG] = counts[T.TF_STATIC] = 1
        # bulk path: written merged in time order at close (ties: in the order of `streams`,
        # so a command frame goes before a sample at the same time)
        for topic, stamps, payloads in streams:
            w.write_bulk(topic, T.TOPICS[topic].type, payloads, stamps)
    return counts


def write_tracks_bag(result, path, cfg, stamp_offset: float = 0.0):
    """Write the tracks (every frame with a position) and the run config into an MCAP bag.

    ``result``: a :class:`tracking.pipeline.TrackResult` (times s, head/tail m, marker height);
    stamps are its times plus ``stamp_offset`` (s). No ROS needed: ``track`` works without the
    wheels.
    """
    import numpy as np

    from sandswim_ros.bag import BagWriter
    from sandswim_ros.topics import RUN_CONFIG, TOPICS, TRACKING_HEAD, TRACKING_TAIL

    path = Path(path)
    z = result.marker_height
    ns = np.round((np.asarray(result.times, dtype=float) + stamp_offset) * 1e9).astype(np.int64)
    t0 = int(ns[0]) if ns.size else 0
    with BagWriter(path) as w:
        w.write_raw(RUN_CONFIG, TOPICS[RUN_CONFIG].type, string_cdr(cfg.to_yaml()), t0)
        for topic, xy in ((TRACKING_HEAD, np.asarray(result.head, float).reshape(-1, 2)),
                          (TRACKING_TAIL, np.asarray(result.tail, float).reshape(-1, 2))):
            ok = np.isfinite(xy).all(axis=1)
            payloads = point_stamped_layout().fill_array(
                ns[ok], x=xy[ok, 0], y=xy[ok, 1], z=np.full(int(ok.sum()), float(z)))
            w.write_bulk(topic, TOPICS[topic].type, payloads, ns[ok])
    return path
