"""Message definitions (``ros2msg`` schema text) and exact-length CDR, the way rosbag2 does it.

* :func:`message_definition` builds the schema text rosbag2 (Jazzy) stores in MCAP: the top-level
  ``.msg`` file, then every dependency (recursively, each once) after a line of 80 ``=`` and a line
  ``MSG: pkg/Type``. The ``.msg`` files come from the message packages' share directories
  (``<prefix>/share/<pkg>/msg/<Type>.msg``: the PyPI wheels put them under ``<venv>/share``;
  a sourced system ROS lists its prefixes in ``AMENT_PREFIX_PATH``). When a file cannot be found
  the definition is generated from the ``rosbags`` type store instead (same fields, no comments).
* :func:`exact_cdr` trims a CDR buffer to the length a strict decoder consumes:
  ``rclpy.serialization.serialize_message`` in the PyPI wheels returns buffers up to 8 bytes too
  long (uninitialised padding), which ``rosbags`` and ``ros2 bag`` reject.

Nothing here needs an rclpy context; :func:`typestore` is a ``rosbags`` type store with the Jazzy
types plus any type registered from a bag's schema text.
"""
from __future__ import annotations

import functools
import os
import re
import sys
import threading
from pathlib import Path

from .errors import BagError

SEPARATOR = "=" * 80
PRIMITIVES = frozenset({
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
    "int32", "uint32", "int64", "uint64", "string", "wstring"})
_FIELD_TYPE = re.compile(r"^\s*([A-Za-z][A-Za-z0-9_/]*)")
_lock = threading.Lock()


def split_type(type_name: str) -> tuple[str, str, str]:
    """``pkg/msg/Type`` or ``pkg/Type`` -> (pkg, "msg", Type); a clear error otherwise."""
    parts = type_name.split("/")
    if len(parts) == 2:
        return parts[0], "msg", parts[1]
    if len(parts) == 3 and parts[1] in ("msg", "srv", "action"):
        return parts[0], parts[1], parts[2]
    raise BagError(f"message type {type_name!r} is not of the form pkg/msg/Type")


def full_type(type_name: str) -> str:
    """Normalise ``pkg/Type`` to ``pkg/msg/Type``."""
    pkg, kind, name = split_type(type_name)
    return f"{pkg}/{kind}/{name}"


def _share_prefixes() -> list[Path]:
    prefixes = [Path(p) for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    prefixes.append(Path(sys.prefix))
    return prefixes


@functools.lru_cache(maxsize=None)
def msg_file_text(type_name: str) -> str | None:
    """Text of the ``.msg`` file of ``type_name`` from the installed share directories, or None."""
    pkg, kind, name = split_type(type_name)
    for prefix in _share_prefixes():
        path = prefix / "share" / pkg / kind / f"{name}.msg"
        if path.is_file():
            return path.read_text(encoding="utf-8")
    return None


def msg_dependencies(text: str, package: str) -> list[str]:
    """Non-primitive field types of a ``.msg`` text as ``pkg/Type``, sorted, each once.

    Comments and constants are ignored; arrays (``T[]``, ``T[3]``, ``T[<=3]``) and bounded strings
    count as their element type; a type without a package is in ``package``.
    """
    deps: set[str] = set()
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        fields = line.split()
        if len(fields) < 2 or "=" in fields[1] or (len(fields) > 2 and fields[2].startswith("=")):
            continue  # a constant: primitives only
        match = _FIELD_TYPE.match(fields[0].split("[", 1)[0].split("<", 1)[0])
        if not match:
            continue
        base = match.group(1)
        if base in PRIMITIVES:
            continue
        if base == "Header":
            deps.add("std_msgs/Header")
        elif "/" in base:
            p, *_, n = base.split("/")
            deps.add(f"{p}/{n}")
        else:
            deps.add(f"{package}/{base}")
    return sorted(deps)


@functools.lru_cache(maxsize=None)
def message_definition(type_name: str) -> str:
    """The complete ``ros2msg`` definition of ``type_name`` (rosbag2 layout, all dependencies)."""
    root_text = msg_file_text(type_name)
    if root_text is None:
        return _generated_definition(type_name)
    seen: set[str] = set()

    def expand(name: str, text: str, depth: int) -> str:
        if depth > 50:
            raise BagError(f"message definition of {type_name} nests too deeply")
        pkg = split_type(name)[0]
        out = text
        for dep in msg_dependencies(text, pkg):
            if dep in seen:
                continue
            seen.add(dep)
            dep_text = msg_file_text(dep)
            if dep_text is None:
                return _generated_definition(type_name)
            out += f"\n{SEPARATOR}\nMSG: {dep}\n" + expand(dep, dep_text, depth + 1)
        return out

    return expand(type_name, root_text, 0)


def _generated_definition(type_name: str) -> str:
    store = typestore()
    name = full_type(type_name)
    if name not in store.fielddefs:
        raise BagError(f"no message definition found for {type_name} (no .msg file in "
                       f"{', '.join(str(p / 'share') for p in _share_prefixes())}, not a Jazzy type)")
    text, _ = store.generate_msgdef(name, ros_version=2)
    return text


@functools.lru_cache(maxsize=1)
def _base_typestore():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def typestore():
    """The shared ``rosbags`` type store (Jazzy types + types registered from bag schemas)."""
    return _base_typestore()


def register_definition(type_name: str, definition: str) -> None:
    """Teach :func:`typestore` a type (and its dependencies) from ``ros2msg`` schema text."""
    from rosbags.typesys import get_types_from_msg

    store = typestore()
    name = full_type(type_name)
    if name in store.fielddefs:
        return
    types: dict = {}
    parts = definition.split(f"\n{SEPARATOR}\n")
    types.update(get_types_from_msg(parts[0], name))
    for part in parts[1:]:
        header, _, body = part.partition("\n")
        dep = header.removeprefix("MSG: ").strip()
        types.update(get_types_from_msg(body, full_type(dep)))
    with _lock:
        store.register({k: v for k, v in types.items() if k not in store.fielddefs})


#: RIHS01 hashes of the types on the contract's topics (Jazzy definitions), so that writing a bag
#: of only these types does not load the whole ``rosbags`` type store (~0.4 s per process, the
#: largest cost of a short ``sim-run``). tests/bags/test_bag_io.py checks every entry against
#: ``rosbags``' own computation.
JAZZY_RIHS01 = {
    "diagnostic_msgs/msg/DiagnosticArray": "RIHS01_5a8a36efb05fb25070fa0fb3810290c0e6cd4862b54a8fb975a1ee8dc55a333e",
    "geometry_msgs/msg/PointStamped": "RIHS01_4c0296af86e01e562e9e0405d138a01537247580076c58ea38d7923ac1045897",
    "geometry_msgs/msg/PoseArray": "RIHS01_af0cc36d190e104d546d168d6b39df04fa4b4ccecf59cb4c9ed328d3d5004aa0",
    "geometry_msgs/msg/PoseStamped": "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8",
    "rosgraph_msgs/msg/Clock": "RIHS01_692f7a66e93a3c83e71765d033b60349ba68023a8c689a79e48078bcb5c58564",
    "sensor_msgs/msg/CameraInfo": "RIHS01_b3dfd68ff46c9d56c80fd3bd4ed22c7a4ddce8c8348f2f59c299e73118e7e275",
    "sensor_msgs/msg/CompressedImage": "RIHS01_15640771531571185e2efc8a100baf923961a4d15d5569652e6cb6691e8e371a",
    "sensor_msgs/msg/Image": "RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47",
    "sensor_msgs/msg/JointState": "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e",
    "std_msgs/msg/String": "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18",
    "tf2_msgs/msg/TFMessage": "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087",
    "std_msgs/msg/UInt16MultiArray": "RIHS01_94fe73428ec63baecc774f8fb82406123e9291cf728f1b7c91caf5335129492b",
}


def type_hash(type_name: str) -> str | None:
    """RIHS01 type hash (what Jazzy stores as ``topic_type_hash``), or None if unknown."""
    known = JAZZY_RIHS01.get(full_type(type_name))
    if known is not None:
        return known
    try:
        return typestore().hash_rihs01(full_type(type_name))
    except Exception:  # noqa: BLE001 - a missing hash only loses an optional field
        return None


def cdr_length(data, type_name: str) -> int:
    """Bytes a strict CDR decoder consumes from ``data`` (4-byte encapsulation header included)."""
    store = typestore()
    name = full_type(type_name)
    view = memoryview(data)
    if len(view) < 4 or bytes(view[:2]) not in (b"\x00\x00", b"\x00\x01"):
        raise BagError(f"{type_name}: not a CDR buffer (bad encapsulation header)")
    try:
        msgdef = store.get_msgdef(name)
    except Exception as exc:  # noqa: BLE001 - rosbags raises its own TypesysError
        raise BagError(f"{type_name}: unknown message type ({exc})") from None
    func = msgdef.deserialize_cdr_le if view[1] else msgdef.deserialize_cdr_be
    try:
        _, pos = func(view[4:], 0, msgdef.cls, store)
    except Exception as exc:  # noqa: BLE001 - struct.error / ValueError from a short buffer
        raise BagError(f"{type_name}: malformed CDR data ({exc})") from None
    return 4 + pos


def exact_cdr(data, type_name: str) -> bytes:
    """``data`` trimmed to its exact CDR length (see module docstring)."""
    n = cdr_length(data, type_name)
    if n > len(data):
        raise BagError(f"{type_name}: CDR data is {len(data)} bytes, needs {n}")
    return bytes(memoryview(data)[:n])
