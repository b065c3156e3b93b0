"""rosbag2 directories split by size or duration (``sandswim record --max-bag-size/--max-bag-duration``).

``SplitBagWriter(DIR, max_bytes=..., max_duration_s=...)`` writes ``DIR/DIR_0.mcap``,
``DIR/DIR_1.mcap``, ... as ``ros2 bag record -b/-d`` does: a new file starts before the message
that would take the current one past the limit (size: the bytes on disk, so within one chunk of
it; duration: log time since the file's first message). Every file is a complete MCAP bag with
every topic seen so far registered; ``DIR/metadata.yaml`` (rosbag2 version 9, storage ``mcap``,
``relative_file_paths`` and per-file ``files`` entries) is rewritten each time a file is closed,
so the split files read as one timeline by :class:`sandswim_ros.bag.BagReader`, ``ros2 bag`` and
``rosbags``. It has the writing interface the recorder uses (``add_topic``, ``write_raw``,
``write``, ``flush``, ``flush_if_stale``, ``close``).
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from .errors import BagError
from .qos import profile_dict
from .schema import full_type, type_hash
from .writer import BagWriter

#: The rosbag2 metadata version written (Jazzy's).
METADATA_VERSION = 9


class SplitBagWriter:
    """Write a rosbag2 directory of MCAP files split by ``max_bytes`` and/or ``max_duration_s``
    (0: no limit of that kind); ``writer_kwargs`` go to each file's :class:`BagWriter`."""

    def __init__(self, directory: str | os.PathLike, *, max_bytes: int = 0,
                 max_duration_s: float = 0.0, **writer_kwargs):
        self.path = Path(directory)
        if max_bytes < 0 or max_duration_s < 0:
            raise BagError("split limits must be >= 0 (0 = no limit)")
        if self.path.exists() and (not self.path.is_dir() or any(self.path.iterdir())):
            raise BagError(f"{self.path} exists and is not an empty directory")
        try:
            self.path.mkdir(parents=False, exist_ok=True)
        except OSError as exc:
            raise BagError(f"cannot create bag directory {self.path}: {exc.strerror}") from None
        self.max_bytes = int(max_bytes)
        self.max_duration_ns = int(max_duration_s * 1e9)
        self._kwargs = writer_kwargs
        self._topics: dict[str, tuple[str, Any]] = {}    # topic -> (type, qos) in order seen
        self._counts: dict[str, int] = {}
        self._files: list[dict[str, Any]] = []
        self._writer: BagWriter | None = None
        self._closed = False
        self._open_next()

    # -- files ---------------------------------------------------------------------------------
    @property
    def files(self) -> list[Path]:
        return [self.path / f["path"] for f in self._files]

    def _open_next(self) -> None:
        name = f"{self.path.name}_{len(self._files)}.mcap"
        self._writer = BagWriter(self.path / name, **self._kwargs)
        self._files.append({"path": name, "start": None, "end": None, "count": 0})
        for topic, (type_name, qos) in self._topics.items():
            self._writer.add_topic(topic, type_name, qos)

    def _before(self, log_time_ns: int) -> None:
        """Start the next file if this message would take the current one past a limit."""
        if self._closed:
            raise BagError(f"{self.path}: bag already closed")
        cur = self._files[-1]
        if cur["count"] == 0:
            return
        full = self.max_bytes and self._writer.file_bytes >= self.max_bytes
        long = self.max_duration_ns and log_time_ns - cur["start"] >= self.max_duration_ns
        if full or long:
            self._writer.close()
            self._write_metadata()
            self._open_next()

    def _after(self, topic: str, log_time_ns: int) -> None:
        cur = self._files[-1]
        cur["count"] += 1
        cur["start"] = log_time_ns if cur["start"] is None else min(cur["start"], log_time_ns)
        cur["end"] = log_time_ns if cur["end"] is None else max(cur["end"], log_time_ns)
        self._counts[topic] = self._counts.get(topic, 0) + 1

    # -- the BagWriter interface ---------------------------------------------------------------
    def add_topic(self, topic: str, type_name: str | None = None, qos: Any = None) -> int:
        channel = self._writer.add_topic(topic, type_name, qos)
        if topic not in self._topics:
            self._topics[topic] = (self._writer.topics[topic], qos)
        return channel

    def write_raw(self, topic: str, type_name: str, cdr_bytes, log_time_ns: int,
                  qos: Any = None, publish_time_ns: int | None = None, *, exact: bool = False):
        self._before(int(log_time_ns))
        if topic not in self._topics:
            self.add_topic(topic, type_name, qos)
        self._writer.write_raw(topic, type_name, cdr_bytes, log_time_ns, qos, publish_time_ns,
                               exact=exact)
        self._after(topic, int(log_time_ns))

    def write(self, topic: str, msg, log_time_ns: int, publish_time_ns: int | None = None, **kw):
        self._before(int(log_time_ns))
        self._writer.write(topic, msg, log_time_ns, publish_time_ns, **kw)
        if topic not in self._topics:
            self._topics[topic] = (self._writer.topics[topic], kw.get("qos"))
        self._after(topic, int(log_time_ns))

    def flush(self) -> None:
        self._writer.flush()

    def flush_if_stale(self) -> None:
        self._writer.flush_if_stale()

    @property
    def topics(self) -> dict[str, str]:
        return {t: ty for t, (ty, _) in self._topics.items()}

    @property
    def message_count(self) -> int:
        return sum(self._counts.values())

    def close(self) -> None:
        """Close the last file and write the final ``metadata.yaml``."""
        if self._closed:
            return
        self._closed = True
        self._writer.close()
        if self._files[-1]["count"] == 0 and len(self._files) > 1:
            (self.path / self._files[-1]["path"]).unlink()   # opened, never written to
            self._files.pop()
        self._write_metadata()

    def __enter__(self) -> "SplitBagWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- metadata.yaml -------------------------------------------------------------------------
    def metadata(self) -> dict:
        """The ``metadata.yaml`` mapping (rosbag2 version 9)."""
        from sandswim_ros.topics import RELIABLE, TOPICS

        timed = [f for f in self._files if f["count"]]
        start = min((f["start"] for f in timed), default=0)
        end = max((f["end"] for f in timed), default=0)
        topics = []
        for topic, (type_name, qos) in self._topics.items():
            if qos is None:
                known = TOPICS.get(topic)
                qos = known.qos if known is not None and known.type == type_name else RELIABLE
            profiles = qos if isinstance(qos, (list, tuple)) else [qos]
            topics.append({"topic_metadata": {
                "name": topic, "type": full_type(type_name), "serialization_format": "cdr",
                "offered_qos_profiles": [profile_dict(q) for q in profiles],
                "type_description_hash": type_hash(type_name) or ""},
                "message_count": self._counts.get(topic, 0)})
        return {"rosbag2_bagfile_information": {
            "version": METADATA_VERSION,
            "storage_identifier": "mcap",
            "relative_file_paths": [f["path"] for f in self._files],
            "duration": {"nanoseconds": end - start},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": self.message_count,
            "topics_with_message_count": topics,
            "compression_format": "",
            "compression_mode": "",
            "files": [{"path": f["path"],
                       "starting_time": {"nanoseconds_since_epoch": f["start"] or 0},
                       "duration": {"nanoseconds": (f["end"] or 0) - (f["start"] or 0)},
                       "message_count": f["count"]} for f in self._files],
            "custom_data": {},
            "ros_distro": "jazzy",
        }}

    def _write_metadata(self) -> None:
        import yaml

        tmp = self.path / "metadata.yaml.tmp"
        tmp.write_text(yaml.safe_dump(self.metadata(), sort_keys=False))
        tmp.replace(self.path / "metadata.yaml")
