"""``BagWriter.write_bulk``: the same messages written in bulk and one by one give the same bag.

Checked with the independent ``rosbags`` reader, our ``BagReader``, ``sandswim bag info`` and the
file bytes themselves (the bulk path cuts chunks by the same rules as the per-message path).
"""
from __future__ import annotations

import io
from contextlib import redirect_stdout
from pathlib import Path

import numpy as np
import pytest

from sandswim_ros import topics as T
from sandswim_ros.bag import BagReader, BagWriter
from sandswim_ros.bag.errors import BagError
from sandswim_ros import sim_bag as S

NAMES = T.joint_names(6)


def _streams(n: int = 400, seed: int = 3):
    """(topic, type, payloads, log ns, publish ns or None) per topic: fixed-size arrays,
    variable-size bytes, shared and distinct stamps (ties across topics), custom publish times."""
    rng = np.random.default_rng(seed)
    t = np.arange(n, dtype=np.int64) * 10_000_000 + 1_000          # 100 Hz
    t_cmd = np.arange(n // 2, dtype=np.int64) * 20_000_000 + 1_000  # 50 Hz, ties with t
    xy = rng.normal(size=(n, 2))
    angles = rng.normal(size=(n // 2, 6))
    texts = [S.string_cdr("x" * int(k)) for k in rng.integers(0, 40, n // 4)]
    t_txt = np.sort(rng.integers(0, n * 10_000_000, n // 4)).astype(np.int64)
    return [
        (T.JOINT_COMMANDS, None, S.joint_state_layout(NAMES, False, False).fill_array(
            t_cmd, **{f"position{i}": angles[:, i] for i in range(6)}), t_cmd, None),
        (T.CLOCK, None, S.clock_layout().fill_array(t), t, None),
        (T.TRACKING_HEAD, None, S.point_stamped_layout().fill_array(
            t, x=xy[:, 0], y=xy[:, 1], z=np.full(n, 0.08)), t, t - 500),
        ("/notes", "std_msgs/msg/String", texts, t_txt, None),
    ]


def _write_one_by_one(path: Path, streams, **kw) -> None:
    stamps = np.concatenate([s[3] for s in streams])
    which = np.concatenate([np.full(s[3].size, k) for k, s in enumerate(streams)])
    index = np.concatenate([np.arange(s[3].size) for s in streams])
    with BagWriter(path, **kw) as w:
        for topic, type_name, *_ in streams:   # same channel order as the bulk writer
            w.add_topic(topic, type_name)
        for k in np.lexsort((which, stamps)):
            topic, type_name, payloads, log, pub = streams[which[k]]
            i = index[k]
            w.write_raw(topic, type_name or T.TOPICS[topic].type, bytes(payloads[i]), int(log[i]),
                        publish_time_ns=None if pub is None else int(pub[i]))


def _write_bulk(path: Path, streams, **kw) -> None:
    with BagWriter(path, **kw) as w:
        for topic, type_name, payloads, log, pub in streams:
            w.write_bulk(topic, type_name, payloads, log, pub)


def _rosbags_messages(path: Path):
    from rosbags.highlevel import AnyReader

    with AnyReader([path]) as r:
        conns = {c.topic: (c.msgtype, c.msgcount, [(q.reliability, q.durability, q.depth)
                                                   for q in c.ext.offered_qos_profiles])
                 for c in r.connections}
        msgs = [(c.topic, t, bytes(raw)) for c, t, raw in r.messages()]
        decoded = [r.deserialize(raw, c.msgtype) for c, _, raw in r.messages()]
    return conns, msgs, decoded


def _bag_info(path: Path) -> list[str]:
    from sandswim_ros.cli import main

    buf = io.StringIO()
    with redirect_stdout(buf):
        assert main(["bag", "info", str(path)]) == 0
    return [ln for ln in buf.getvalue().splitlines() if not ln.startswith(("File:", "Size:"))]


@pytest.mark.parametrize("chunking", [dict(chunk_size=4096), dict(chunk_seconds=0.37),
                                      dict(chunk_size=1 << 20, compression="none")])
def test_bulk_bag_equals_per_message_bag(tmp_path, chunking):
    streams = _streams()
    one, bulk = tmp_path / "one.mcap", tmp_path / "bulk.mcap"
    _write_one_by_one(one, streams, **chunking)
    _write_bulk(bulk, streams, **chunking)

    c1, m1, d1 = _rosbags_messages(one)
    c2, m2, d2 = _rosbags_messages(bulk)
    assert c1 == c2
    assert c2[T.CLOCK][1] == 400 and c2["/notes"][1] == 100
    assert c2[T.CLOCK][0] == "rosgraph_msgs/msg/Clock"
    assert m1 == m2 and len(m2) == 400 + 200 + 400 + 100
    assert [repr(x) for x in d1] == [repr(x) for x in d2]

    with BagReader(one) as r1, BagReader(bulk) as r2:
        raw1, raw2 = list(r1.raw_messages()), list(r2.raw_messages())
        assert r2.topics() == r1.topics()
    assert raw1 == raw2
    head = [m for m in raw2 if m.topic == T.TRACKING_HEAD]
    assert all(m.publish_time_ns == m.log_time_ns - 500 for m in head)
    assert _bag_info(one) == _bag_info(bulk)
    # same records, same chunk cuts, same summary: the files are identical
    assert one.read_bytes() == bulk.read_bytes()


def test_bulk_mixed_with_per_message_writes(tmp_path):
    """write_raw before and after write_bulk on the same topic: sequences continue, nothing lost."""
    from mcap.reader import make_reader

    path = tmp_path / "mixed.mcap"
    clock = S.clock_layout()
    t = np.arange(50, dtype=np.int64) * 1_000_000
    with BagWriter(path) as w:
        w.write_raw(T.RUN_CONFIG, "std_msgs/msg/String", S.string_cdr("a: 1\n"), 0)
        w.write_raw(T.CLOCK, None, clock.fill(t[:1])[0], int(t[0]))
        assert w.write_bulk(T.CLOCK, None, clock.fill_array(t[1:]), t[1:]) == 49
        w.flush()
        w.write_raw(T.CLOCK, None, clock.fill(t[-1:] + 1)[0], int(t[-1] + 1))
        assert w.message_count == 52
    with open(path, "rb") as f:
        reader = make_reader(f)
        stats = reader.get_summary().statistics
        seq = [m.sequence for _, ch, m in reader.iter_messages() if ch.topic == T.CLOCK]
    assert stats.message_count == 52 and stats.message_end_time == int(t[-1] + 1)
    assert seq == list(range(51))
    with BagReader(path) as r:
        assert r.topics()[T.CLOCK] == ("rosgraph_msgs/msg/Clock", 51)
        stamps = [m.log_time_ns for m in r.raw_messages(T.CLOCK)]
    assert stamps == sorted(stamps) and stamps[-1] == int(t[-1] + 1)


def test_string_cdr_matches_rclpy():
    from rclpy.serialization import serialize_message
    from std_msgs.msg import String

    from sandswim_ros.bag.schema import exact_cdr

    for text in ("", "a", "abc", "wave:\n  frequency: 1.0\n", "ünï"):
        ref = exact_cdr(serialize_message(String(data=text)), "std_msgs/msg/String")
        assert S.string_cdr(text) == ref


@pytest.mark.parametrize("payloads, log, pub, match", [
    (np.full((3, 8), 7, np.uint8), [0, 1, 2], None, "encapsulation"),
    (np.tile(np.array([0, 1, 0, 0, 9, 9], np.uint8), (3, 1)), [0, 1], None, r"\(n=2"),
    (np.tile(np.array([0, 1, 0, 0, 9, 9], np.uint8), (2, 1)).astype(np.int16), [0, 1], None,
     "uint8"),
    (np.tile(np.array([0, 1, 0, 0, 9, 9], np.uint8), (2, 1)), [0, -1], None, ">= 0"),
    (np.tile(np.array([0, 1, 0, 0, 9, 9], np.uint8), (2, 1)), [0, 1], [5], "publish times"),
    ([b"\x00\x01\x00\x00", b"\x00"], [0, 1], None, "encapsulation"),
    ([b"\x00\x01\x00\x00"], [0, 1], None, "1 payloads for 2"),
])
def test_bulk_rejects_bad_input(tmp_path, payloads, log, pub, match):
    path = tmp_path / "bad.mcap"
    with BagWriter(path) as w:
        with pytest.raises(BagError, match=match):
            w.write_bulk("/raw", "std_msgs/msg/String", payloads, log, pub)
        w.write_bulk("/raw", "std_msgs/msg/String", [S.string_cdr("ok")], [7])
    with BagReader(path) as r:   # the rejected call queued nothing
        assert [m.log_time_ns for m in r.raw_messages("/raw")] == [7]


def test_sim_bag_bulk_equals_per_message(tmp_path):
    """A sim-run bag (bulk path) holds exactly what the old per-message loop wrote."""
    from sandswim_core.config import default_config
    from sim_node.runs import run_duration, wave_commands
    from sim_node.simulate import simulate

    cfg = default_config()
    dur = min(run_duration(cfg, 2.0, 1), 2.0)
    ct, cm = wave_commands(cfg, 2.0, dur)
    res = simulate(cfg, ct, cm, t_end=dur)
    bulk = tmp_path / "sim.mcap"
    counts = S.write_sim_bag(bulk, res, ct, cm, "wave: {frequency: 2.0}\n")
    with BagReader(bulk) as r:
        msgs = list(r.raw_messages())
        qos = {t: r.qos(t) for t in r.topics()}
        assert {t: n for t, (_, n) in r.topics().items()} == counts
    one = tmp_path / "one.mcap"
    with BagWriter(one) as w:   # the per-message path, in the bag's own (time) order
        for m in msgs:
            w.write_raw(m.topic, m.type_name, m.data, m.log_time_ns,
                        publish_time_ns=m.publish_time_ns)
    c1, m1, _ = _rosbags_messages(one)
    c2, m2, _ = _rosbags_messages(bulk)
    assert c1 == c2 and m1 == m2
    assert [t for t, _, _ in m2].count(T.CLOCK) == res.t.size
    with BagReader(one) as r:
        assert qos == {t: r.qos(t) for t in r.topics()}


@pytest.mark.parametrize("chunking", [dict(chunk_size=4096), dict(chunk_seconds=0.37)])
def test_bulk_falls_back_to_the_public_mcap_api(tmp_path, monkeypatch, chunking):
    """An mcap without the private attributes the fast path fills (a future release): the bulk
    messages go through ``Writer.add_message`` and the bag has the same messages, in order."""
    from mcap.writer import Writer

    from sandswim_ros.bag import writer as W

    assert W.mcap_internals_available(Writer(io.BytesIO()))   # the mcap tested here has them
    streams = _streams()
    one, bulk = tmp_path / "one.mcap", tmp_path / "bulk.mcap"
    _write_one_by_one(one, streams, **chunking)
    # what a Writer without them looks like to the check: the real probe, on a stripped writer
    stripped = Writer(io.BytesIO())
    del stripped.__dict__["_Writer__chunk_builder"]
    assert not W.mcap_internals_available(stripped)
    monkeypatch.setattr(W, "mcap_internals_available", lambda writer: False)
    monkeypatch.setattr(W, "_mcap_add_chunk", None)   # the private path must not run at all
    _write_bulk(bulk, streams, **chunking)
    c1, m1, d1 = _rosbags_messages(one)
    c2, m2, d2 = _rosbags_messages(bulk)
    assert c1 == c2 and m1 == m2 and len(m2) == 1100
    with BagReader(one) as r1, BagReader(bulk) as r2:
        assert list(r1.raw_messages()) == list(r2.raw_messages())
        assert r2.chunk_count > 1
