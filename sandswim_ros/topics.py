"""Topic names, message types and QoS of CONTRACT §3: the one place they are defined.

The names are written absolute, as they appear at the root of the graph and in bags. Nodes
create their publishers and subscriptions with :func:`relative` names, so that a namespace
(``--ros-args -r __ns:=/robot1``, ``sandswim run --namespace robot1``) moves a whole graph
(CONTRACT §3): in ``/robot1`` the controller publishes ``/robot1/joint_commands``.

Message classes are imported lazily (``msg_class``) so that code that only needs names (e.g. the
bag reader working on raw CDR) does not load rclpy.
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass

JOINT_COMMANDS = "/joint_commands"
SERVO_FRAMES = "/servo_frames"
JOINT_STATES = "/joint_states"
CAMERA_IMAGE = "/camera/image_raw"
CAMERA_COMPRESSED = "/camera/image_raw/compressed"
TRACKING_HEAD = "/tracking/head"
TRACKING_TAIL = "/tracking/tail"
RUN_CONFIG = "/sandswim/run_config"
DIAGNOSTICS = "/diagnostics"
CLOCK = "/clock"
SIM_SEGMENT_POSES = "/sim/segment_poses"
SIM_JOINT_TORQUES = "/sim/joint_torques"
SIM_BODY_POSE = "/sim/body_pose"
TF = "/tf"
TF_STATIC = "/tf_static"
CAMERA_INFO = "/camera/camera_info"


@dataclass(frozen=True)
class QosSpec:
    """A QoS profile in plain terms (turned into rclpy QoSProfile by :func:`qos_profile`)."""

    reliability: str = "reliable"       # reliable | best_effort
    durability: str = "volatile"        # volatile | transient_local
    depth: int = 10


RELIABLE = QosSpec()
#: Camera-rate streams: best effort, depth 5 (REP 2003 sensor data).
SENSOR_DATA = QosSpec(reliability="best_effort", depth=5)
#: Latched: late joiners get the last message (run config).
LATCHED = QosSpec(durability="transient_local", depth=1)
#: /tf_static as tf2's static broadcaster offers it: reliable, transient-local, depth 1.
TF_STATIC_QOS = QosSpec(durability="transient_local", depth=1)


@dataclass(frozen=True)
class Topic:
    name: str
    type: str          # "pkg/msg/Type"
    qos: QosSpec
    description: str


TOPICS: dict[str, Topic] = {t.name: t for t in [
    Topic(JOINT_COMMANDS, "sensor_msgs/msg/JointState", RELIABLE,
          "controller: joint_1..joint_N target angles (rad), one per 20 ms frame"),
    Topic(SERVO_FRAMES, "std_msgs/msg/UInt16MultiArray", RELIABLE,
          "servo bridge: pulse widths (us) actually sent, joint order"),
    Topic(JOINT_STATES, "sensor_msgs/msg/JointState", RELIABLE,
          "robot: angles sent (bridge) or simulated angles (simulator)"),
    Topic(CAMERA_IMAGE, "sensor_msgs/msg/Image", SENSOR_DATA, "overhead camera, bgr8 or mono8"),
    Topic(CAMERA_COMPRESSED, "sensor_msgs/msg/CompressedImage", SENSOR_DATA, "overhead camera, jpeg"),
    Topic(TRACKING_HEAD, "geometry_msgs/msg/PointStamped", RELIABLE, "head marker, m, container frame"),
    Topic(TRACKING_TAIL, "geometry_msgs/msg/PointStamped", RELIABLE, "tail marker, m, container frame"),
    Topic(RUN_CONFIG, "std_msgs/msg/String", LATCHED, "run configuration YAML (CONTRACT §5)"),
    Topic(DIAGNOSTICS, "diagnostic_msgs/msg/DiagnosticArray", RELIABLE, "every node"),
    Topic(CLOCK, "rosgraph_msgs/msg/Clock", QosSpec(reliability="best_effort", depth=1),
          "simulator time"),
    Topic(SIM_SEGMENT_POSES, "geometry_msgs/msg/PoseArray", RELIABLE,
          "simulator ground truth: segment centre poses, container frame"),
    Topic(SIM_JOINT_TORQUES, "sensor_msgs/msg/JointState", RELIABLE,
          "simulator ground truth: joint torques (N m) in effort"),
    Topic(SIM_BODY_POSE, "geometry_msgs/msg/PoseStamped", RELIABLE,
          "simulator ground truth: body position (centroid) and mean heading"),
    Topic(TF, "tf2_msgs/msg/TFMessage", QosSpec(depth=100),
          "simulator: container -> body -> segment_1..N, marker_head/marker_tail"),
    Topic(TF_STATIC, "tf2_msgs/msg/TFMessage", TF_STATIC_QOS,
          "simulator: container -> camera (fixed)"),
    Topic(CAMERA_INFO, "sensor_msgs/msg/CameraInfo", SENSOR_DATA,
          "camera intrinsics and distortion of the image topics"),
]}


def relative(name: str) -> str:
    """The name a node uses for contract topic ``name``: relative, so a namespace moves it."""
    return name.lstrip("/")


def msg_class(type_name: str):
    """The rclpy message class for ``pkg/msg/Type``."""
    pkg, kind, name = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), name)


def qos_profile(spec: QosSpec):
    """An ``rclpy.qos.QoSProfile`` for ``spec``."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=spec.depth,
        reliability=(ReliabilityPolicy.RELIABLE if spec.reliability == "reliable"
                     else ReliabilityPolicy.BEST_EFFORT),
        durability=(DurabilityPolicy.TRANSIENT_LOCAL if spec.durability == "transient_local"
                    else DurabilityPolicy.VOLATILE),
    )


def qos_for(topic: str):
    """The rclpy QoS profile of a contract topic (RELIABLE for unknown topics)."""
    t = TOPICS.get(topic)
    return qos_profile(t.qos if t else RELIABLE)


def joint_names(n: int) -> list[str]:
    """``joint_1`` .. ``joint_n`` (head to tail)."""
    return [f"joint_{i}" for i in range(1, n + 1)]
