"""Shared ROS plumbing for the component ``node.py`` adapters: parameters, diagnostics, main loop."""
from __future__ import annotations

import signal
from typing import Iterable

from .topics import DIAGNOSTICS, qos_for

OK, WARN, ERROR, STALE = 0, 1, 2, 3


def declare_ranged(node, name: str, default, lo=None, hi=None, description: str = "",
                   step: float = 0.0):
    """Declare a parameter with a descriptor and (for numbers) a range rclpy enforces."""
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

    desc = ParameterDescriptor(description=description)
    if isinstance(default, bool):
        pass
    elif isinstance(default, int) and lo is not None:
        desc.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=int(step))]
    elif isinstance(default, float) and lo is not None:
        desc.floating_point_range = [FloatingPointRange(from_value=float(lo), to_value=float(hi),
                                                        step=float(step))]
    return node.declare_parameter(name, default, desc)


class Diagnostics:
    """Publishes ``/diagnostics`` for one node: ``update(level, message, **values)``."""

    def __init__(self, node, name: str, hardware_id: str = ""):
        from diagnostic_msgs.msg import DiagnosticArray

        self._node = node
        self._name = name
        self._hw = hardware_id
        self._pub = node.create_publisher(DiagnosticArray, DIAGNOSTICS, qos_for(DIAGNOSTICS))

    def update(self, level: int, message: str, **values) -> None:
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

        arr = DiagnosticArray()
        arr.header.stamp = self._node.get_clock().now().to_msg()
        st = DiagnosticStatus(level=bytes([level]), name=self._name, message=message,
                              hardware_id=self._hw)
        st.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
        arr.status = [st]
        self._pub.publish(arr)


def run_nodes(nodes: Iterable, context=None, multithreaded: bool = False) -> None:
    """Spin ``nodes`` until Ctrl-C / SIGTERM, then destroy them and shut the context down."""
    import rclpy
    from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor, SingleThreadedExecutor

    nodes = list(nodes)
    executor = (MultiThreadedExecutor if multithreaded else SingleThreadedExecutor)(context=context)
    for n in nodes:
        executor.add_node(n)

    def _stop(signum, frame):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, _stop)
    try:
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        for n in nodes:
            n.destroy_node()
        executor.shutdown()
        if rclpy.ok(context=context):
            rclpy.shutdown(context=context)
