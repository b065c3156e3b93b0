"""Load one recorded run (CONTRACT §4 "real recording") as numpy arrays for the analysis tools.

Times: every ``*_t`` array is in seconds from the header stamps (frame time for commands,
video-frame time for tracking and images), relative to ``t0_ns`` = the stamp of the first
``/joint_commands`` message; ``t0_ns`` is kept so absolute stamps can be rebuilt.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np

from sandswim_ros import topics as T

from .errors import BagTopicError
from .reader import BagReader


@dataclass
class RunData:
    """One run from a bag. Arrays are numpy; angles rad, positions m (container frame), times s."""

    path: Path
    config: Any                                   # sandswim_core.config.RunConfig
    config_yaml: str
    t0_ns: int
    joint_names: list[str]
    commands_t: np.ndarray                        # (T,)
    commands: np.ndarray                          # (T, N) rad
    head_t: np.ndarray | None = None              # (H,) or None if the bag has no tracking
    head: np.ndarray | None = None                # (H, 3) m
    tail_t: np.ndarray | None = None
    tail: np.ndarray | None = None
    joint_states_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    joint_states: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))  # (S, N) rad
    joint_efforts: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))  # (S, N) or empty
    servo_frames_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    servo_frames: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), np.uint16))  # us
    image_topic: str | None = None
    image_count: int = 0
    topics: dict[str, tuple[str, int]] = field(default_factory=dict)

    @property
    def has_tracking(self) -> bool:
        return self.head is not None and self.tail is not None

    def images(self) -> Iterator[tuple[float, np.ndarray]]:
        """``(t_s, image)`` for every camera frame: BGR (H, W, 3) or mono (H, W) uint8."""
        if self.image_topic is None:
            return iter(())
        return camera_frames(self.path, self.image_topic, self.t0_ns)


def _stamp_ns(msg) -> int:
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


def camera_topic(topics: dict) -> str | None:
    """The camera topic of a bag's ``topics`` ({name: (type, count)}): raw images preferred
    over compressed ones; None when it has neither."""
    return next((t for t in (T.CAMERA_IMAGE, T.CAMERA_COMPRESSED) if topics.get(t, ("", 0))[1]),
                None)


def camera_frames(path, topic: str | None = None, t0_ns: int = 0,
                  check: Callable[[np.ndarray], None] | None = None):
    """``(t_s, image)`` of the camera frames in a bag, in stamp order: times (s) from ``t0_ns``,
    BGR (H, W, 3) or mono (H, W) uint8. ``topic`` None: :func:`camera_topic` (BagTopicError
    when there is none). A frame not newer than the one before, or one that does not decode,
    is skipped with a warning (the rest of the recording is still worth tracking); ``check``
    is called on each image (e.g. the calibration's image size) and may raise."""
    import logging

    from sandswim_ros.msgconv import compressed_image_array, image_array

    log = logging.getLogger("sandswim.bag")
    with BagReader(path) as reader:
        topic = topic or camera_topic(reader.topics())
        if topic is None:
            raise BagTopicError(f"{path}: no camera images ({T.CAMERA_IMAGE} or "
                                f"{T.CAMERA_COMPRESSED}); topics: "
                                f"{', '.join(sorted(reader.topics())) or 'none'}")
        decode = compressed_image_array if topic == T.CAMERA_COMPRESSED else image_array
        last = None
        for _, msg, _ in reader.messages([topic]):
            ns = _stamp_ns(msg)
            if last is not None and ns <= last:
                log.warning("%s: image stamped %d ns is not after the previous one; skipped",
                            path, ns)
                continue
            try:
                img = decode(msg)
            except ValueError as exc:
                log.warning("%s: undecodable image at %d ns (%s); skipped", path, ns, exc)
                continue
            if check is not None:
                check(img)
            last = ns
            yield (ns - t0_ns) / 1e9, img


def _joint_series(reader: BagReader, topic: str, names: list[str] | None, field_: str = "position"):
    from sandswim_ros.msgconv import joint_positions

    stamps, rows, efforts = [], [], []
    for _, msg, _ in reader.messages([topic]):
        if names is None:
            names = list(msg.name)
        stamps.append(_stamp_ns(msg))
        rows.append(joint_positions(msg, names) if msg.name else np.asarray(msg.position, float))
        if len(msg.effort) == len(msg.name) and len(msg.effort):
            index = {n: i for i, n in enumerate(msg.name)}
            efforts.append([msg.effort[index[n]] for n in names])
    return names, np.asarray(stamps, dtype=np.int64), np.asarray(rows, dtype=float), \
        np.asarray(efforts, dtype=float) if len(efforts) == len(rows) else np.zeros((0, 0))


def _points(reader: BagReader, topic: str, t0_ns: int):
    stamps, xyz = [], []
    for _, msg, _ in reader.messages([topic]):
        stamps.append(_stamp_ns(msg))
        xyz.append((msg.point.x, msg.point.y, msg.point.z))
    return (np.asarray(stamps, dtype=np.int64) - t0_ns) / 1e9, np.asarray(xyz, float).reshape(-1, 3)


def load_run(path: str | os.PathLike, require_tracking: bool = True) -> RunData:
    """Load a run's config, commands, tracking, joint states and image index from a bag.

    Requires ``/sandswim/run_config``, ``/joint_commands`` and either ``/tracking/head`` +
    ``/tracking/tail`` or camera images; raises :class:`BagTopicError` (a UserError) naming what
    is missing otherwise. ``require_tracking=False`` accepts bags without either (e.g. a
    controller/bridge recording); ``head``/``tail`` are then None.
    """
    from sandswim_core.config import parse_yaml

    with BagReader(path) as reader:
        topics = reader.topics()
        missing = [t for t in (T.RUN_CONFIG, T.JOINT_COMMANDS) if topics.get(t, ("", 0))[1] == 0]
        has_tracking = all(topics.get(t, ("", 0))[1] > 0 for t in (T.TRACKING_HEAD, T.TRACKING_TAIL))
        image_topic = camera_topic(topics)
        if require_tracking and not has_tracking and image_topic is None:
            missing.append(f"{T.TRACKING_HEAD} + {T.TRACKING_TAIL} or {T.CAMERA_IMAGE}")
        if missing:
            raise BagTopicError(f"{reader.path}: not a run recording, missing {'; '.join(missing)} "
                                f"(has {', '.join(topics) or 'no topics'})")
        for name, want in ((T.RUN_CONFIG, "std_msgs/msg/String"),
                           (T.JOINT_COMMANDS, "sensor_msgs/msg/JointState")):
            if topics[name][0] != want:
                raise BagTopicError(f"{reader.path}: {name} is {topics[name][0]}, expected {want}")
        config_yaml = [m.data for _, m, _ in reader.messages([T.RUN_CONFIG])][-1]
        config = parse_yaml(config_yaml, source=f"{reader.path}:{T.RUN_CONFIG}")
        names, cmd_ns, commands, _ = _joint_series(reader, T.JOINT_COMMANDS, None)
        t0 = int(cmd_ns[0])
        data = RunData(path=reader.path, config=config, config_yaml=config_yaml, t0_ns=t0,
                       joint_names=names, commands_t=(cmd_ns - t0) / 1e9, commands=commands,
                       image_topic=image_topic, topics=topics,
                       image_count=topics[image_topic][1] if image_topic else 0)
        if has_tracking:
            data.head_t, data.head = _points(reader, T.TRACKING_HEAD, t0)
            data.tail_t, data.tail = _points(reader, T.TRACKING_TAIL, t0)
        if topics.get(T.JOINT_STATES, ("", 0))[1]:
            _, js_ns, data.joint_states, data.joint_efforts = _joint_series(
                reader, T.JOINT_STATES, names)
            data.joint_states_t = (js_ns - t0) / 1e9
        if topics.get(T.SERVO_FRAMES, ("", 0))[1]:
            stamps, frames = [], []
            for _, msg, log_ns in reader.messages([T.SERVO_FRAMES]):
                stamps.append(log_ns)  # UInt16MultiArray has no header: log time
                frames.append(list(msg.data))
            data.servo_frames_t = (np.asarray(stamps, np.int64) - t0) / 1e9
            data.servo_frames = np.asarray(frames, dtype=np.uint16)
        return data
