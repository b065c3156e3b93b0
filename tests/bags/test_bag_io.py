"""Bag files: our writer vs the independent ``rosbags`` reader, and ``rosbags``' writer vs ours."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from sandswim_core.config import DEFAULT_CONFIG_YAML
from sandswim_ros import msgconv as mc
from sandswim_ros import topics as T
from sandswim_ros.bag import BagReader, BagTopicError, BagWriter, load_run
from sandswim_ros.bag.schema import SEPARATOR

N = 6
FRAMES = 50


def _frame_ns(k: int) -> int:
    return 1_700_000_000_000_000_000 + k * 20_000_000


def write_run_bag(path: Path) -> dict:
    """A small run bag with every kind of contract topic; returns what was written."""
    rng = np.random.default_rng(7)
    commands = rng.uniform(-1.0, 1.0, (FRAMES, N))
    head = rng.uniform(0.0, 1.0, (FRAMES, 3))
    image = rng.integers(0, 255, (12, 16, 3), dtype=np.uint8)
    with BagWriter(path) as w:
        w.write(T.RUN_CONFIG, mc.string_msg(DEFAULT_CONFIG_YAML), _frame_ns(0) - 1000)
        for k in range(FRAMES):
            t = _frame_ns(k)
            # empty velocity/effort: the case rclpy serialises 8 bytes too long
            w.write(T.JOINT_COMMANDS, mc.joint_state(T.joint_names(N), commands[k], t), t + 11)
            w.write(T.SERVO_FRAMES, mc.uint16_array(1500 + (commands[k] * 500).astype(int)), t + 12)
            w.write(T.TRACKING_HEAD, mc.point_stamped(*head[k], t), t + 13)
            w.write(T.TRACKING_TAIL, mc.point_stamped(*(head[k] - 0.3), t), t + 13)
            w.write(T.CLOCK, mc.clock_msg(t), t + 1)
        w.write(T.CAMERA_IMAGE, mc.image_msg(image, _frame_ns(3)), _frame_ns(3) + 20)
        w.write("/custom/pose", _pose(), _frame_ns(4))  # type from the message itself
    return {"commands": commands, "head": head, "image": image}


def _pose():
    from geometry_msgs.msg import PoseStamped

    msg = PoseStamped()
    msg.header.frame_id = "container"
    msg.pose.position.x = 0.25
    return msg


def test_project_bag_reads_with_rosbags(tmp_path):
    from rosbags.highlevel import AnyReader
    from rosbags.interfaces import QosDurability, QosReliability

    path = tmp_path / "run.mcap"
    written = write_run_bag(path)
    # AnyReader without a default type store builds its types from the bag's own schemas, so
    # this also checks that every dependent definition is in the schema text.
    with AnyReader([path]) as reader:
        conns = {c.topic: c for c in reader.connections}
        assert conns[T.JOINT_COMMANDS].msgtype == "sensor_msgs/msg/JointState"
        assert conns[T.CAMERA_IMAGE].msgtype == "sensor_msgs/msg/Image"
        assert conns["/custom/pose"].msgtype == "geometry_msgs/msg/PoseStamped"
        assert conns[T.JOINT_COMMANDS].msgcount == FRAMES
        cfg_qos = conns[T.RUN_CONFIG].ext.offered_qos_profiles[0]
        assert cfg_qos.durability == QosDurability.TRANSIENT_LOCAL
        assert cfg_qos.depth == 1
        cam_qos = conns[T.CAMERA_IMAGE].ext.offered_qos_profiles[0]
        assert cam_qos.reliability == QosReliability.BEST_EFFORT
        got_cmd, got_head, log_times = [], [], []
        for conn, log_ns, raw in reader.messages(connections=[conns[T.JOINT_COMMANDS],
                                                               conns[T.TRACKING_HEAD]]):
            msg = reader.deserialize(raw, conn.msgtype)  # strict: rejects too-long CDR
            if conn.topic == T.JOINT_COMMANDS:
                got_cmd.append(msg.position)
                assert list(msg.name) == T.joint_names(N)
                stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
                log_times.append((log_ns, stamp))
            else:
                got_head.append([msg.point.x, msg.point.y, msg.point.z])
        np.testing.assert_array_equal(np.array(got_cmd), written["commands"])
        np.testing.assert_array_equal(np.array(got_head), written["head"])
        assert log_times == [(_frame_ns(k) + 11, _frame_ns(k)) for k in range(FRAMES)]
        img_conn = conns[T.CAMERA_IMAGE]
        (_, _, raw), = list(reader.messages(connections=[img_conn]))
        img = reader.deserialize(raw, img_conn.msgtype)
        assert img.encoding == "bgr8"
        np.testing.assert_array_equal(img.data.reshape(12, 16, 3), written["image"])


def test_schema_layout_matches_rosbag2(tmp_path):
    from mcap.reader import make_reader

    path = tmp_path / "run.mcap"
    write_run_bag(path)
    with open(path, "rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        schemas = {s.name: s for s in summary.schemas.values()}
        assert summary.statistics.chunk_count >= 1 and summary.chunk_indexes
        for ch in summary.channels.values():
            assert ch.message_encoding == "cdr"
            assert "offered_qos_profiles" in ch.metadata
            assert ch.metadata["topic_type_hash"].startswith("RIHS01_")
    js = schemas["sensor_msgs/msg/JointState"]
    assert js.encoding == "ros2msg"
    text = js.data.decode()
    assert f"\n{SEPARATOR}\nMSG: std_msgs/Header\n" in text
    assert f"\n{SEPARATOR}\nMSG: builtin_interfaces/Time\n" in text
    assert text.startswith("# This is a message that holds data")  # the .msg file verbatim
    assert "float64[] position" in text.split(SEPARATOR)[0]
    # every definition after a separator names its type on the next line
    assert all(part.startswith("\nMSG: ") for part in text.split(SEPARATOR)[1:])


def test_rosbags_written_bag_reads_with_project(tmp_path):
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness,
                                     QosReliability, QosTime)
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    JointState = store.types["sensor_msgs/msg/JointState"]
    Header = store.types["std_msgs/msg/Header"]
    Time = store.types["builtin_interfaces/msg/Time"]
    String = store.types["std_msgs/msg/String"]
    inf = QosTime(9223372036, 854775807)
    latched = Qos(QosHistory.KEEP_LAST, 1, QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL,
                  inf, inf, QosLiveliness.AUTOMATIC, inf, False)
    out = tmp_path / "rosbags_bag"
    positions = np.linspace(-1, 1, N)
    with Writer(out, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        c_cfg = w.add_connection(T.RUN_CONFIG, "std_msgs/msg/String", typestore=store,
                                 offered_qos_profiles=[latched])
        c_js = w.add_connection(T.JOINT_COMMANDS, "sensor_msgs/msg/JointState", typestore=store)
        w.write(c_cfg, 5, store.serialize_cdr(String(data=DEFAULT_CONFIG_YAML), "std_msgs/msg/String"))
        for k in range(10):
            msg = JointState(header=Header(stamp=Time(sec=k, nanosec=20_000_000), frame_id=""),
                             name=T.joint_names(N), position=positions * k,
                             velocity=np.zeros(0), effort=np.zeros(0))
            w.write(c_js, 1_000 + k, store.serialize_cdr(msg, "sensor_msgs/msg/JointState"))

    reader = BagReader(out)  # a rosbag2 directory with one .mcap
    assert reader.topics() == {T.RUN_CONFIG: ("std_msgs/msg/String", 1),
                               T.JOINT_COMMANDS: ("sensor_msgs/msg/JointState", 10)}
    assert reader.qos(T.RUN_CONFIG)[0]["durability"] == "transient_local"
    msgs = list(reader.messages([T.JOINT_COMMANDS]))
    assert [m[2] for m in msgs] == [1_000 + k for k in range(10)]
    np.testing.assert_allclose(msgs[3][1].position, positions * 3)
    assert msgs[3][1].header.stamp.sec == 3
    (_, cfg, log_ns), = reader.messages(T.RUN_CONFIG)
    assert cfg.data == DEFAULT_CONFIG_YAML and log_ns == 5


def test_load_run_arrays(tmp_path):
    path = tmp_path / "run.mcap"
    written = write_run_bag(path)
    run = load_run(path)
    assert run.config.wave.motors == 6 and run.joint_names == T.joint_names(N)
    assert run.t0_ns == _frame_ns(0)
    np.testing.assert_allclose(run.commands_t, np.arange(FRAMES) * 0.02, atol=1e-9)
    np.testing.assert_array_equal(run.commands, written["commands"])
    np.testing.assert_array_equal(run.head, written["head"])
    np.testing.assert_array_equal(run.tail, written["head"] - 0.3)
    assert run.servo_frames.shape == (FRAMES, N) and run.servo_frames.dtype == np.uint16
    (t_img, img), = list(run.images())
    assert t_img == pytest.approx(0.06)
    np.testing.assert_array_equal(img, written["image"])


def test_load_run_missing_topics_is_clear(tmp_path):
    path = tmp_path / "cfg_only.mcap"
    with BagWriter(path) as w:
        w.write(T.RUN_CONFIG, mc.string_msg(DEFAULT_CONFIG_YAML), 1)
    with pytest.raises(BagTopicError, match="missing /joint_commands"):
        load_run(path)


def test_write_raw_and_types(tmp_path):
    from rclpy.serialization import serialize_message

    from sandswim_ros.bag import BagError

    path = tmp_path / "raw.mcap"
    js = mc.joint_state(T.joint_names(2), [0.1, 0.2], 5)
    too_long = serialize_message(js)
    with BagWriter(path) as w:
        w.write_raw(T.JOINT_STATES, "sensor_msgs/msg/JointState", too_long, 10, exact=True)
        with pytest.raises(BagError, match="is sensor_msgs/msg/JointState in this bag"):
            w.add_topic(T.JOINT_STATES, "std_msgs/msg/String")
        with pytest.raises(BagError, match="not a contract topic"):
            w.add_topic("/unknown")
        with pytest.raises(BagError, match="bad encapsulation"):
            w.write_raw("/x", "std_msgs/msg/String", b"garbage!", 1)
    raw, = BagReader(path).raw_messages()
    assert len(raw.data) == len(too_long) - 8  # the padding rclpy adds is gone
    assert raw.publish_time_ns == 10


def test_wrong_message_type_on_a_topic_is_refused(tmp_path):
    from sandswim_ros.bag import BagError

    with BagWriter(tmp_path / "x.mcap") as w:
        with pytest.raises(BagError, match="is sensor_msgs/msg/JointState in this bag; got a "
                                           "std_msgs/msg/String"):
            w.write(T.JOINT_COMMANDS, mc.string_msg("not a joint state"), 1)
        w.write(T.JOINT_COMMANDS, mc.joint_state(["joint_1"], [0.5], 1), 1)
    reader = BagReader(tmp_path / "x.mcap")
    assert list(reader.raw_messages(["/not/there"])) == []
    assert len(list(reader.raw_messages([T.JOINT_COMMANDS, "/not/there"]))) == 1


def test_stored_type_hashes_are_rosbags_rihs01_of_the_contract_types():
    """The table that spares a bag writer the full type store equals rosbags' computation, and
    covers every type on a contract topic (so no topic falls back to the slow path)."""
    from sandswim_ros import topics as T
    from sandswim_ros.bag.schema import JAZZY_RIHS01, full_type, typestore

    store = typestore()
    for name, digest in JAZZY_RIHS01.items():
        assert store.hash_rihs01(name) == digest, name
    assert {full_type(t.type) for t in T.TOPICS.values()} <= set(JAZZY_RIHS01)
