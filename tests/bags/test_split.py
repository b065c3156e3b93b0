"""rosbag2 directories split into several MCAP files, read as one timeline.

No rclpy here: the bags are made with ``rosbags`` (an independent writer) or with our
SplitBagWriter from ``rosbags``-serialised messages, and read back by both readers.
"""
from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from sandswim_core.config import DEFAULT_CONFIG_YAML
from sandswim_ros import topics as T
from sandswim_ros.bag import BagReader, load_run
from sandswim_ros.bag.errors import BagError, BagFormatError
from sandswim_ros.bag.split import SplitBagWriter

SANDSWIM = str(Path(sys.executable).with_name("sandswim"))
NAMES = T.joint_names(6)
FRAME_NS = 20_000_000


@pytest.fixture(scope="module")
def store():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def _run_messages(store, frames: int):
    """(topic, type, log ns, cdr) of a small run: config, commands, head/tail tracking."""
    t = store.types
    stamp = lambda ns: t["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)  # noqa: E731
    out = [(T.RUN_CONFIG, "std_msgs/msg/String", 1_000,
            store.serialize_cdr(t["std_msgs/msg/String"](data=DEFAULT_CONFIG_YAML), "std_msgs/msg/String"))]
    for k in range(frames):
        ns = 5_000_000_000 + k * FRAME_NS
        hdr = t["std_msgs/msg/Header"](stamp=stamp(ns), frame_id="")
        js = t["sensor_msgs/msg/JointState"](header=hdr, name=NAMES, position=np.full(6, 0.01 * k),
                                             velocity=np.zeros(0), effort=np.zeros(0))
        out.append((T.JOINT_COMMANDS, "sensor_msgs/msg/JointState", ns,
                    store.serialize_cdr(js, "sensor_msgs/msg/JointState")))
        for topic, x in ((T.TRACKING_HEAD, 0.3 + 0.001 * k), (T.TRACKING_TAIL, 0.1 + 0.001 * k)):
            pt = t["geometry_msgs/msg/PointStamped"](
                header=t["std_msgs/msg/Header"](stamp=stamp(ns), frame_id="container"),
                point=t["geometry_msgs/msg/Point"](x=x, y=0.18, z=0.08))
            out.append((topic, "geometry_msgs/msg/PointStamped", ns + 1,
                        store.serialize_cdr(pt, "geometry_msgs/msg/PointStamped")))
    return out


def _rosbags_split_bag(store, tmp_path: Path, parts: int, frames: int) -> Path:
    """A split rosbag2 directory made by ``rosbags``: one rosbags bag per part, their .mcap
    files gathered as ``wbag/wbag_<i>.mcap`` with a metadata.yaml merged from rosbags' own."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    msgs = _run_messages(store, frames)
    cuts = np.array_split(np.arange(len(msgs)), parts)
    bag = tmp_path / "wbag"
    bag.mkdir()
    infos = []
    for i, idx in enumerate(cuts):
        part = tmp_path / f"part{i}"
        with Writer(part, version=9, storage_plugin=StoragePlugin.MCAP) as w:
            conns = {}
            for topic, type_name, _, _ in msgs:   # every topic in every file, as rosbag2 does
                if topic not in conns:
                    conns[topic] = w.add_connection(topic, type_name, typestore=store)
            for k in idx:
                topic, _, ns, data = msgs[k]
                w.write(conns[topic], ns, data)
        (mcap,) = part.glob("*.mcap")
        shutil.move(mcap, bag / f"wbag_{i}.mcap")
        infos.append(yaml.safe_load((part / "metadata.yaml").read_text())["rosbag2_bagfile_information"])
    meta = dict(infos[0])
    meta["relative_file_paths"] = [f"wbag_{i}.mcap" for i in range(parts)]
    counts: dict[str, int] = {}
    for info in infos:
        for tm in info["topics_with_message_count"]:
            name = tm["topic_metadata"]["name"]
            counts[name] = counts.get(name, 0) + tm["message_count"]
    for tm in meta["topics_with_message_count"]:
        tm["message_count"] = counts[tm["topic_metadata"]["name"]]
    meta["message_count"] = sum(counts.values())
    meta["files"] = [dict(info["files"][0], path=f"wbag_{i}.mcap") for i, info in enumerate(infos)]
    start = min(f["starting_time"]["nanoseconds_since_epoch"] for f in meta["files"])
    end = max(f["starting_time"]["nanoseconds_since_epoch"] + f["duration"]["nanoseconds"]
              for f in meta["files"])
    meta["starting_time"] = {"nanoseconds_since_epoch": start}
    meta["duration"] = {"nanoseconds": end - start}
    (bag / "metadata.yaml").write_text(yaml.safe_dump({"rosbag2_bagfile_information": meta}))
    return bag


def test_split_bag_written_by_rosbags_reads_as_one_timeline(store, tmp_path):
    frames = 150
    bag = _rosbags_split_bag(store, tmp_path, parts=5, frames=frames)
    from rosbags.highlevel import AnyReader

    with AnyReader([bag]) as ref:     # rosbags itself takes the directory as one bag
        assert ref.message_count == 1 + 3 * frames
    with BagReader(bag) as r:
        assert [f.path.name for f in r.files] == [f"wbag_{i}.mcap" for i in range(5)]
        assert r.topics() == {T.RUN_CONFIG: ("std_msgs/msg/String", 1),
                              T.JOINT_COMMANDS: ("sensor_msgs/msg/JointState", frames),
                              T.TRACKING_HEAD: ("geometry_msgs/msg/PointStamped", frames),
                              T.TRACKING_TAIL: ("geometry_msgs/msg/PointStamped", frames)}
        assert r.message_count == 1 + 3 * frames
        assert r.start_ns == 1_000 and r.end_ns == 5_000_000_000 + (frames - 1) * FRAME_NS + 1
        logs = [m.log_time_ns for m in r.raw_messages()]
        assert logs == sorted(logs) and len(logs) == 1 + 3 * frames
        positions = [m.position[0] for _, m, _ in r.messages(T.JOINT_COMMANDS)]
        np.testing.assert_allclose(positions, 0.01 * np.arange(frames))
    run = load_run(bag)           # a run recording split over five files
    assert run.commands.shape == (frames, 6) and run.head.shape == (frames, 3)
    np.testing.assert_allclose(run.commands_t, np.arange(frames) * 0.02, atol=1e-9)
    info = subprocess.run([SANDSWIM, "bag", "info", str(bag)], capture_output=True, text=True)
    assert info.returncode == 0, info.stderr
    assert f"Messages:    {1 + 3 * frames}" in info.stdout


def test_split_directory_without_metadata_in_natural_order(store, tmp_path):
    bag = _rosbags_split_bag(store, tmp_path, parts=12, frames=60)
    (bag / "metadata.yaml").unlink()
    with BagReader(bag) as r:
        assert [f.path.name for f in r.files][9:] == ["wbag_9.mcap", "wbag_10.mcap", "wbag_11.mcap"]
        assert r.topics()[T.JOINT_COMMANDS][1] == 60


def test_split_bag_we_write_reads_back_with_rosbags(store, tmp_path):
    msgs = _run_messages(store, 400)
    bag = tmp_path / "rec"
    with SplitBagWriter(bag, max_bytes=8_000, chunk_seconds=0.1, compression="none") as w:
        for topic, type_name, ns, data in msgs:
            w.write_raw(topic, type_name, bytes(data), ns)
    files = sorted(bag.glob("*.mcap"))
    assert len(files) >= 4, files
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["relative_file_paths"] == [f"rec_{i}.mcap" for i in range(len(files))]
    assert sum(f["message_count"] for f in meta["files"]) == len(msgs) == meta["message_count"]
    from rosbags.highlevel import AnyReader
    from rosbags.rosbag2 import Reader

    with Reader(bag) as ref:     # rosbags' rosbag2 reader: metadata.yaml and every file
        assert ref.message_count == len(msgs)
        assert {c.topic: c.msgcount for c in ref.connections}[T.JOINT_COMMANDS] == 400
    with AnyReader([bag]) as ref:
        got = [(c.topic, t, bytes(raw)) for c, t, raw in ref.messages()]
    assert got == [(topic, ns, bytes(data)) for topic, _, ns, data in msgs]
    # every file is a complete bag on its own, its messages within a chunk (~2.5 kB here) of the
    # limit; the schemas, channels and summary of an empty bag with these topics and each
    # chunk's index records come on top
    from sandswim_ros.bag import BagWriter

    with BagWriter(tmp_path / "empty.mcap", compression="none") as empty:
        for topic, type_name, _, _ in msgs[:4]:
            empty.add_topic(topic, type_name)
    overhead = (tmp_path / "empty.mcap").stat().st_size
    for f in files:
        with BagReader(f) as one:
            assert one.message_count > 0 and one.size < 8_000 + overhead + 5_000
    with BagReader(bag) as ours:
        assert [(m.topic, m.log_time_ns, m.data) for m in ours.raw_messages()] == got


def test_split_by_duration(store, tmp_path):
    msgs = _run_messages(store, 250)          # 5 s of frames
    bag = tmp_path / "dur"
    with SplitBagWriter(bag, max_duration_s=1.0) as w:
        for topic, type_name, ns, data in msgs[1:]:
            w.write_raw(topic, type_name, bytes(data), ns)
    with BagReader(bag) as r:
        spans = [(f.end_ns - f.start_ns) / 1e9 for f in r.files]
        assert len(r.files) == 5 and max(spans) < 1.0
        assert r.topics()[T.TRACKING_TAIL][1] == 250


@pytest.mark.parametrize("meta, fragment", [
    (b"\x89\xff\x00binary", "not a rosbag2 metadata file"),
    (b"rosbag2_bagfile_information: [unclosed", "malformed YAML"),
    (b"just: text\n", "no rosbag2_bagfile_information"),
    (b"rosbag2_bagfile_information: {storage_identifier: sqlite3}\n", "sqlite3"),
    (b"rosbag2_bagfile_information: {relative_file_paths: [gone_0.mcap]}\n", "gone_0.mcap"),
])
def test_bad_split_directories_give_one_line(store, tmp_path, meta, fragment):
    bag = _rosbags_split_bag(store, tmp_path, parts=2, frames=10)
    (bag / "metadata.yaml").write_bytes(meta)
    with pytest.raises(BagFormatError) as e:
        BagReader(bag)
    assert fragment in str(e.value) and "\n" not in str(e.value)
    res = subprocess.run([SANDSWIM, "bag", "info", str(bag)], capture_output=True, text=True)
    assert res.returncode == 2 and fragment in res.stderr and "Traceback" not in res.stderr


def test_split_writer_refuses_a_used_directory(tmp_path):
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "keep.txt").write_text("data")
    with pytest.raises(BagError, match="not an empty directory"):
        SplitBagWriter(tmp_path / "x", max_bytes=1000)
    assert (tmp_path / "x" / "keep.txt").read_text() == "data"
