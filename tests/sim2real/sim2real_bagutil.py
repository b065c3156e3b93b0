"""Write a :class:`sim2real.Recording` as a real run bag (CONTRACT §4) for the diagnosis tests."""
from __future__ import annotations

from pathlib import Path

from sandswim_ros import msgconv as mc
from sandswim_ros import topics as T
from sandswim_ros.bag import BagWriter

T0_NS = 1_760_000_000_000_000_000


def write_recording_bag(rec, path: Path) -> Path:
    """run_config, /joint_commands and /tracking/head,/tail of ``rec`` into an MCAP bag."""
    names = T.joint_names(rec.n_joints)
    mast = rec.config.robot.mast_height

    def ns(t: float) -> int:
        return T0_NS + mc.seconds_to_ns(float(t))

    with BagWriter(path) as w:
        w.write(T.RUN_CONFIG, mc.string_msg(rec.config.to_yaml()), T0_NS - 1_000_000)
        for t, q in zip(rec.commands_t, rec.commands):
            w.write(T.JOINT_COMMANDS, mc.joint_state(names, q, ns(t)), ns(t) + 1000)
        for t, (x, y) in zip(rec.head_t, rec.head):
            w.write(T.TRACKING_HEAD, mc.point_stamped(x, y, mast, ns(t)), ns(t) + 2000)
        for t, (x, y) in zip(rec.tail_t, rec.tail):
            w.write(T.TRACKING_TAIL, mc.point_stamped(x, y, mast, ns(t)), ns(t) + 2000)
    return path


def write_video_bag(cfg, commands_t, commands, frames, path: Path) -> Path:
    """run_config, /joint_commands and /camera/image_raw (bgr8), no tracking topics."""
    names = T.joint_names(commands.shape[1])

    def ns(t: float) -> int:
        return T0_NS + mc.seconds_to_ns(float(t))

    with BagWriter(path, chunk_size=8 << 20) as w:
        w.write(T.RUN_CONFIG, mc.string_msg(cfg.to_yaml()), T0_NS - 1_000_000)
        for t, q in zip(commands_t, commands):
            w.write(T.JOINT_COMMANDS, mc.joint_state(names, q, ns(t)), ns(t) + 1000)
        for t, img in frames:
            w.write(T.CAMERA_IMAGE, mc.image_msg(img, ns(t)), ns(t) + 3000)
    return path
