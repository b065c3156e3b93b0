"""QoS in bags: the ``offered_qos_profiles`` channel metadata (YAML) as rosbag2 Jazzy writes it.

A profile is a plain dict::

    - history: keep_last
      depth: 10
      reliability: reliable
      durability: transient_local
      deadline: {sec: 9223372036, nsec: 854775807}     # infinite, as rosbag2 writes it
      lifespan: {sec: 9223372036, nsec: 854775807}
      liveliness: automatic
      liveliness_lease_duration: {sec: 9223372036, nsec: 854775807}
      avoid_ros_namespace_conventions: false

Sources: :class:`sandswim_ros.topics.QosSpec` (the contract's QoS), an ``rclpy.qos.QoSProfile``
(from ``get_publishers_info_by_topic`` when recording), or a dict. For playback,
:func:`playback_qos` merges the recorded publishers' profiles like ``ros2 bag play`` does.
"""
from __future__ import annotations

from typing import Any, Iterable

import yaml

from sandswim_ros.topics import RELIABLE, QosSpec

#: rosbag2's encoding of an infinite duration (RMW_DURATION_INFINITE split into sec/nsec).
INFINITE = {"sec": 9223372036, "nsec": 854775807}


def _duration(d) -> dict[str, int]:
    """rclpy Duration / dict / None -> {sec, nsec}; 0 ("system default") and huge -> infinite."""
    if d is None:
        return dict(INFINITE)
    if isinstance(d, dict):
        return {"sec": int(d.get("sec", 0)), "nsec": int(d.get("nsec", 0))}
    ns = int(d.nanoseconds)
    if ns <= 0 or ns >= 0x7FFFFFFF * 1_000_000_000:
        return dict(INFINITE)
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _policy_name(value, default: str) -> str:
    if value is None:
        return default
    if isinstance(value, str):
        return value.lower()
    name = getattr(value, "name", None)
    return name.lower() if name else default


def profile_dict(qos: Any) -> dict[str, Any]:
    """One QoS profile (QosSpec, rclpy QoSProfile or dict) as the rosbag2 dict."""
    if isinstance(qos, QosSpec):
        return {
            "history": "keep_last", "depth": int(qos.depth), "reliability": qos.reliability,
            "durability": qos.durability, "deadline": dict(INFINITE), "lifespan": dict(INFINITE),
            "liveliness": "automatic", "liveliness_lease_duration": dict(INFINITE),
            "avoid_ros_namespace_conventions": False,
        }
    if isinstance(qos, dict):
        base = profile_dict(RELIABLE)
        base.update(qos)
        return base
    history = _policy_name(getattr(qos, "history", None), "keep_last")
    return {
        "history": "keep_last" if history in ("system_default", "unknown") else history,
        "depth": int(getattr(qos, "depth", 0) or 0),
        "reliability": _policy_name(getattr(qos, "reliability", None), "reliable"),
        "durability": _policy_name(getattr(qos, "durability", None), "volatile"),
        "deadline": _duration(getattr(qos, "deadline", None)),
        "lifespan": _duration(getattr(qos, "lifespan", None)),
        "liveliness": _policy_name(getattr(qos, "liveliness", None), "automatic"),
        "liveliness_lease_duration": _duration(getattr(qos, "liveliness_lease_duration", None)),
        "avoid_ros_namespace_conventions": bool(
            getattr(qos, "avoid_ros_namespace_conventions", False)),
    }


def dump_profiles(profiles: Iterable[Any]) -> str:
    """The ``offered_qos_profiles`` YAML string for one or more profiles."""
    dicts = [profile_dict(p) for p in profiles]
    if not dicts:
        return ""
    return yaml.safe_dump(dicts, sort_keys=False, default_flow_style=False).strip()


def load_profiles(text: str) -> list[dict[str, Any]]:
    """Parse ``offered_qos_profiles`` (empty/invalid -> [])."""
    if not text:
        return []
    try:
        items = yaml.safe_load(text)
    except yaml.YAMLError:
        return []
    return [profile_dict(i) for i in items if isinstance(i, dict)] if isinstance(items, list) else []


def playback_qos(profiles: list[dict[str, Any]], fallback: QosSpec = RELIABLE):
    """rclpy QoSProfile to republish a topic whose publishers offered ``profiles``.

    Like ``ros2 bag play``: reliable / transient-local only if every recorded publisher offered it
    (so no recorded subscriber is left unmatched); depth the largest offered (at least 1).
    """
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    if not profiles:
        profiles = [profile_dict(fallback)]
    reliable = all(p.get("reliability") == "reliable" for p in profiles)
    latched = all(p.get("durability") == "transient_local" for p in profiles)
    depth = max([int(p.get("depth") or 0) for p in profiles] + [1])
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)
