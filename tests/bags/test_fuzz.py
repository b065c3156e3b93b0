"""Any truncation or corruption of a bag is *detected*: reading gives a BagError (one clear line)
or exactly the original messages (a flip in a byte nothing reads), never another exception and
never different data; repair keeps only original messages, in order, or raises a BagError."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sandswim_ros import msgconv as mc
from sandswim_ros import topics as T
from sandswim_ros.bag import BagError, BagReader, BagWriter
from sandswim_ros.bag.repair import repair


@pytest.fixture(scope="module")
def bag_bytes(tmp_path_factory) -> bytes:
    path = tmp_path_factory.mktemp("fuzz") / "src.mcap"
    with BagWriter(path, chunk_seconds=0.05) as w:
        w.write(T.RUN_CONFIG, mc.string_msg("robot: {segments: 7}"), 0)
        for k in range(40):
            t = k * 20_000_000
            w.write(T.JOINT_COMMANDS, mc.joint_state(T.joint_names(6), np.full(6, k), t), t)
            w.write(T.TRACKING_HEAD, mc.point_stamped(k, 0, 0, t), t)
    return path.read_bytes()


def _messages(path: Path) -> list[tuple]:
    """Everything a user would get from the file: info, raw and decoded messages."""
    reader = BagReader(path)
    counts = {t: c for t, (_, c) in reader.topics().items()}
    raw = [(m.topic, m.type_name, bytes(m.data), m.log_time_ns, m.publish_time_ns)
           for m in reader.raw_messages()]
    decoded = [(t, repr(msg), lt) for t, msg, lt in reader.messages()]
    return [counts, raw, decoded]


def _read_all(path: Path, original: list) -> None:
    """Reading ``path`` gives a BagError or the original data; nothing in between."""
    try:
        got = _messages(path)
    except BagError:
        return
    assert got[0] == original[0], "topic counts differ from the original: undetected corruption"
    assert got[1] == original[1], "messages differ from the original: undetected corruption"
    assert got[2] == original[2], "decoded messages differ: undetected corruption"


def _repaired_is_original_prefix(path: Path, original: list) -> None:
    """A repaired file holds original messages only (whole ones, in order)."""
    try:
        got = _messages(path)[1]
    except BagError:
        return
    it = iter(original[1])
    assert all(any(m == o for o in it) for m in got), "repair kept data that is not the original's"


@pytest.fixture(scope="module")
def original(bag_bytes, tmp_path_factory) -> list:
    path = tmp_path_factory.mktemp("orig") / "src.mcap"
    path.write_bytes(bag_bytes)
    data = _messages(path)
    assert len(data[1]) == 81
    return data


FUZZ = settings(max_examples=60, deadline=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture])


@FUZZ
@given(cut=st.floats(0.0, 1.0, exclude_max=True))
def test_any_truncation_is_detected(tmp_path, bag_bytes, original, cut):
    path = tmp_path / "cut.mcap"
    path.write_bytes(bag_bytes[: int(cut * len(bag_bytes))])
    _read_all(path, original)
    try:
        report = repair(path, tmp_path / "fixed.mcap")
    except BagError:
        return
    _repaired_is_original_prefix(tmp_path / "fixed.mcap", original)
    assert report.messages <= 81


@FUZZ
@given(flips=st.lists(st.tuples(st.floats(0.0, 1.0, exclude_max=True), st.integers(1, 255)),
                      min_size=1, max_size=4))
def test_any_corruption_is_detected(tmp_path, bag_bytes, original, flips):
    data = bytearray(bag_bytes)
    for where, xor in flips:
        data[int(where * len(data))] ^= xor
    path = tmp_path / "flipped.mcap"
    path.write_bytes(bytes(data))
    _read_all(path, original)
    try:
        repair(path, tmp_path / "fixed.mcap")
    except BagError:
        return
    _repaired_is_original_prefix(tmp_path / "fixed.mcap", original)
