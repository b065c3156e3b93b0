"""Damaged files: clear one-line errors from the API and the CLI; repair recovers whole chunks."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sandswim_ros import msgconv as mc
from sandswim_ros import topics as T
from sandswim_ros.bag import BagFormatError, BagReader, BagTruncatedError, BagWriter
from sandswim_ros.bag.repair import repair, scan

SANDSWIM = str(Path(sys.executable).with_name("sandswim"))


def _write(path: Path, frames: int = 200) -> None:
    """Chunks of 0.1 s of log time (5 frames): many chunks in a small file."""
    with BagWriter(path, chunk_seconds=0.1) as w:
        for k in range(frames):
            t = k * 20_000_000
            w.write(T.JOINT_COMMANDS, mc.joint_state(T.joint_names(6), np.full(6, k / 10), t), t)


def _chunk_offsets(path: Path) -> list[tuple[int, int]]:
    """(start, end) byte offsets of every chunk and its message count, from the summary."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
        return [(c.chunk_start_offset, c.chunk_start_offset + c.chunk_length)
                for c in summary.chunk_indexes]


def _info(path: Path) -> subprocess.CompletedProcess:
    return subprocess.run([SANDSWIM, "bag", "info", str(path)], capture_output=True, text=True)


@pytest.fixture
def good_bag(tmp_path) -> Path:
    path = tmp_path / "good.mcap"
    _write(path)
    return path


def test_zero_length_file(tmp_path):
    path = tmp_path / "empty.mcap"
    path.write_bytes(b"")
    with pytest.raises(BagFormatError, match="empty file"):
        BagReader(path)
    res = _info(path)
    assert res.returncode == 2
    assert res.stderr.strip().count("\n") == 0 and "empty file" in res.stderr


def test_garbage_file(tmp_path):
    path = tmp_path / "garbage.mcap"
    path.write_bytes(np.random.default_rng(0).integers(0, 256, 4096, dtype=np.uint8).tobytes())
    with pytest.raises(BagFormatError, match="not an MCAP file"):
        BagReader(path)
    res = _info(path)
    assert res.returncode == 2 and "not an MCAP file" in res.stderr and "Traceback" not in res.stderr


def test_garbage_after_magic(tmp_path, good_bag):
    """MCAP magic, then random bytes: no footer -> truncated; repair finds nothing to recover."""
    path = tmp_path / "magic_garbage.mcap"
    path.write_bytes(good_bag.read_bytes()[:8] + np.random.default_rng(1).integers(
        0, 256, 4096, dtype=np.uint8).tobytes())
    with pytest.raises(BagTruncatedError):
        BagReader(path)
    result = scan(path)
    assert result.messages == [] and not result.complete


def test_corrupt_chunk_in_complete_file(tmp_path, good_bag):
    """A flipped byte inside a chunk: reading it gives a clear error, not a traceback."""
    data = bytearray(good_bag.read_bytes())
    start, end = _chunk_offsets(good_bag)[3]
    data[(start + end) // 2] ^= 0xFF
    path = tmp_path / "flipped.mcap"
    path.write_bytes(bytes(data))
    reader = BagReader(path)  # the summary is intact
    with pytest.raises(BagFormatError, match="damaged MCAP data"):
        list(reader.raw_messages())
    # repair keeps the chunks before the damaged one (and stops there: order is preserved)
    report = repair(path, tmp_path / "fixed.mcap")
    assert report.messages == 15 and not report.complete


@pytest.mark.parametrize("chunk_no", [0, 7, -1])
def test_truncated_mid_chunk_recovers_all_completed_chunks(tmp_path, good_bag, chunk_no):
    chunks = _chunk_offsets(good_bag)
    start, end = chunks[chunk_no]
    cut = start + (end - start) // 2
    path = tmp_path / "cut.mcap"
    path.write_bytes(good_bag.read_bytes()[:cut])
    with pytest.raises(BagTruncatedError, match="bag repair"):
        BagReader(path)
    completed = chunks.index((start, end))
    fixed = tmp_path / "fixed.mcap"
    if chunk_no == 7:  # the command line, once (each sandswim process costs a second)
        res = _info(path)
        assert res.returncode == 2 and "truncated" in res.stderr and "Traceback" not in res.stderr
        play = subprocess.run([SANDSWIM, "play", str(path)], capture_output=True, text=True)
        assert play.returncode == 2 and "truncated" in play.stderr
        out = subprocess.run([SANDSWIM, "bag", "repair", str(path), str(fixed)],
                             capture_output=True, text=True)
        assert out.returncode == 0, out.stderr
        assert f"{5 * completed} messages from {completed} chunks" in out.stdout
    else:
        repair(path, fixed)
    msgs = list(BagReader(fixed).messages())
    assert len(msgs) == 5 * completed  # every message of every completed chunk, no more
    assert [m[2] for m in msgs] == [k * 20_000_000 for k in range(5 * completed)]
    if msgs:  # schemas and QoS metadata survive the rewrite
        assert BagReader(fixed).topics()[T.JOINT_COMMANDS][0] == "sensor_msgs/msg/JointState"
        assert BagReader(fixed).qos(T.JOINT_COMMANDS)[0]["reliability"] == "reliable"


def test_repair_in_place_keeps_original(tmp_path, good_bag):
    data = good_bag.read_bytes()
    path = tmp_path / "run.mcap"
    path.write_bytes(data[: len(data) // 2])
    report = repair(path)
    assert report.backup == tmp_path / "run.mcap.orig"
    assert report.backup.read_bytes() == data[: len(data) // 2]
    assert BagReader(path).message_count == report.messages > 0


def test_repair_of_complete_file_loses_nothing(tmp_path, good_bag):
    report = repair(good_bag, tmp_path / "copy.mcap")
    assert report.complete and report.messages == 200 and report.lost_bytes == 0


@pytest.mark.parametrize("content", [b"", b"not a bag at all, just text\n" * 50])
def test_play_refuses_empty_and_garbage(tmp_path, content):
    path = tmp_path / "bad.mcap"
    path.write_bytes(content)
    res = subprocess.run([SANDSWIM, "play", str(path)], capture_output=True, text=True)
    assert res.returncode == 2 and res.stderr.startswith("sandswim: error: ")
    assert "Traceback" not in res.stderr and res.stderr.strip().count("\n") == 0


def test_complete_file_without_summary_is_read_by_scanning(tmp_path):
    """A finished MCAP file without summary section (some writers omit it) is still readable."""
    from mcap.writer import IndexType, Writer

    from sandswim_ros.bag.qos import dump_profiles
    from sandswim_ros.bag.schema import message_definition
    from sandswim_ros.topics import RELIABLE

    src = tmp_path / "indexed.mcap"
    _write(src, frames=20)
    path = tmp_path / "no_summary.mcap"
    with open(path, "wb") as f:
        w = Writer(f, use_chunking=False, use_summary_offsets=False, use_statistics=False,
                   repeat_channels=False, repeat_schemas=False, index_types=IndexType(0))
        w.start(profile="ros2", library="test")
        sid = w.register_schema("sensor_msgs/msg/JointState", "ros2msg",
                                message_definition("sensor_msgs/msg/JointState").encode())
        cid = w.register_channel(T.JOINT_COMMANDS, "cdr", sid,
                                 {"offered_qos_profiles": dump_profiles([RELIABLE])})
        for raw in BagReader(src).raw_messages():
            w.add_message(cid, raw.log_time_ns, raw.data, raw.publish_time_ns)
        w.finish()
    reader = BagReader(path)
    assert reader.topics() == {T.JOINT_COMMANDS: ("sensor_msgs/msg/JointState", 20)}
    assert reader.duration_s == pytest.approx(0.38)
    res = _info(path)
    assert res.returncode == 0 and "/joint_commands" in res.stdout


def test_info_reports_topics_types_counts_duration(good_bag):
    import json

    res = subprocess.run([SANDSWIM, "bag", "info", str(good_bag), "--json"], capture_output=True,
                         text=True)
    assert res.returncode == 0, res.stderr
    info = json.loads(res.stdout)
    assert info["messages"] == 200 and info["profile"] == "ros2"
    assert info["duration_s"] == pytest.approx(199 * 0.02)
    (topic,) = info["topics"]
    assert (topic["name"], topic["type"], topic["count"]) == (T.JOINT_COMMANDS,
                                                             "sensor_msgs/msg/JointState", 200)
    assert topic["qos"][0]["reliability"] == "reliable"
    table = _info(good_bag).stdout
    assert "Duration:    3.980 s" in table and "sensor_msgs/msg/JointState      200" in table


def test_nothing_is_overwritten(tmp_path, good_bag):
    """record and repair refuse to overwrite a file; in-place repairs keep every original."""
    existing = tmp_path / "existing.mcap"
    existing.write_bytes(b"precious")
    res = subprocess.run([SANDSWIM, "record", "--duration", "1", str(existing)],
                         capture_output=True, text=True)
    assert res.returncode == 2 and "exists" in res.stderr and existing.read_bytes() == b"precious"
    res = subprocess.run([SANDSWIM, "bag", "repair", str(good_bag), str(existing)],
                         capture_output=True, text=True)
    assert res.returncode == 2 and "--force" in res.stderr
    assert existing.read_bytes() == b"precious"

    data = good_bag.read_bytes()
    path = tmp_path / "run.mcap"
    path.write_bytes(data[: len(data) // 2])
    first = repair(path)
    second = repair(path)  # again: the first backup must survive
    assert first.backup.name == "run.mcap.orig" and second.backup.name == "run.mcap.orig.1"
    assert first.backup.read_bytes() == data[: len(data) // 2]
