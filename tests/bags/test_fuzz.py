"""Any truncation or corruption of a bag gives a BagError (one clear line), never another
exception; repair never does worse than raise a BagError either."""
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


def _read_all(path: Path) -> None:
    """Everything a user would do with the file: info, raw and decoded messages."""
    try:
        reader = BagReader(path)
        reader.topics()
        for _ in reader.raw_messages():
            pass
        for _ in reader.messages():
            pass
    except BagError:
        pass


FUZZ = settings(max_examples=60, deadline=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture])


@FUZZ
@given(cut=st.floats(0.0, 1.0, exclude_max=True))
def test_any_truncation_is_a_bag_error(tmp_path, bag_bytes, cut):
    path = tmp_path / "cut.mcap"
    path.write_bytes(bag_bytes[: int(cut * len(bag_bytes))])
    _read_all(path)
    try:
        report = repair(path, tmp_path / "fixed.mcap")
    except BagError:
        return
    _read_all(tmp_path / "fixed.mcap")
    assert report.messages <= 81


@FUZZ
@given(flips=st.lists(st.tuples(st.floats(0.0, 1.0, exclude_max=True), st.integers(1, 255)),
                      min_size=1, max_size=4))
def test_any_corruption_is_a_bag_error(tmp_path, bag_bytes, flips):
    data = bytearray(bag_bytes)
    for where, xor in flips:
        data[int(where * len(data))] ^= xor
    path = tmp_path / "flipped.mcap"
    path.write_bytes(bytes(data))
    _read_all(path)
    try:
        repair(path, tmp_path / "fixed.mcap")
    except BagError:
        return
    _read_all(tmp_path / "fixed.mcap")
