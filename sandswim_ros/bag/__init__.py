"""Bags: rosbag2-compatible MCAP recording, reading, repair, live record and replay (CONTRACT §4).

    from sandswim_ros.bag import BagWriter, BagReader, load_run
    with BagWriter("run.mcap") as w:
        w.write("/joint_commands", msg, log_time_ns)          # type + QoS from sandswim_ros.topics
        w.write_raw(topic, "pkg/msg/Type", cdr_bytes, log_time_ns, qos=None)
    r = BagReader("run.mcap"); r.topics()                     # {topic: (type, count)}
    for topic, msg, log_time_ns in r.messages(): ...
    run = load_run("run.mcap")                                # numpy arrays, RunConfig

The writer and reader need no rclpy context (only the message type support to (de)serialise).
"""
from .errors import BagError, BagFormatError, BagTopicError, BagTruncatedError
from .reader import BagReader, RawMessage, TopicInfo
from .run import RunData, load_run
from .writer import BagWriter

__all__ = ["BagWriter", "BagReader", "RawMessage", "TopicInfo", "load_run", "RunData",
           "BagError", "BagFormatError", "BagTopicError", "BagTruncatedError"]
