"""Shared ROS plumbing for the component ``node.py`` adapters: parameters, diagnostics, main loop."""
from __future__ import annotations

import signal
import threading
from typing import Iterable

from .topics import DIAGNOSTICS, qos_for, relative

OK, WARN, ERROR, STALE = 0, 1, 2, 3

#: The standard ROS arguments of this process (``--ros-args ...`` from the command line, see
#: :func:`split_ros_args`); :func:`init_ros` hands them to ``rclpy.init``.
ROS_ARGS: list[str] = []


def split_ros_args(argv: list[str]) -> tuple[list[str], list[str]]:
    """``argv`` -> (the program's own arguments, the ROS arguments).

    The ROS part is every ``--ros-args ... [--]`` block (remaps ``-r``, ``-p``,
    ``--params-file``, ``--log-level``, ...), as rcl parses it; what follows a closing ``--``
    belongs to the program again. Pure string work, so ``sandswim --help`` needs no rclpy.
    """
    own: list[str] = []
    ros: list[str] = []
    inside = False
    for arg in argv:
        if arg == "--ros-args":
            inside = True
            ros.append(arg)
        elif inside and arg == "--":
            inside = False
            ros.append(arg)
        elif inside:
            ros.append(arg)
        else:
            own.append(arg)
    if inside:
        ros.append("--")
    return own, ros


def declare_ranged(node, name: str, default, lo=None, hi=None, description: str = "",
                   step: float = 0.0, read_only: bool = False):
    """Declare a parameter with a descriptor and (for numbers) a range rclpy enforces.

    ``description`` should give the unit; ``read_only``: a start-up parameter (``-p`` and
    ``--params-file`` set it, ``ros2 param set`` is refused by rclpy, naming it read-only).
    """
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

    desc = ParameterDescriptor(description=description, read_only=read_only)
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
        self._pub = node.create_publisher(DiagnosticArray, relative(DIAGNOSTICS),
                                         qos_for(DIAGNOSTICS))

    def update(self, level: int, message: str, **values) -> None:
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

        arr = DiagnosticArray()
        arr.header.stamp = self._node.get_clock().now().to_msg()
        st = DiagnosticStatus(level=bytes([level]), name=self._name, message=message,
                              hardware_id=self._hw)
        st.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
        arr.status = [st]
        self._pub.publish(arr)


def init_ros(context=None) -> None:
    """``rclpy.init`` without rclpy's own signal handlers; pair it with :func:`run_nodes`.

    rclpy's handler shuts the context down the moment Ctrl-C arrives, while a node's own thread
    (the bridge heartbeat, the controller's frame clock) may be about to publish: "Failed to
    publish: publisher's context is invalid". Without it, Ctrl-C and SIGTERM end the spin of
    :func:`run_nodes`, which destroys the nodes (stopping their threads) before it shuts the
    context down.
    """
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    rclpy.init(args=["sandswim", *ROS_ARGS], context=context,
               signal_handler_options=SignalHandlerOptions.NO)


#: How often the spin loop of :func:`run_nodes` looks for a stop request (s).
STOP_POLL_S = 0.1


def run_nodes(nodes: Iterable, context=None, multithreaded: bool = False) -> None:
    """Spin ``nodes`` until Ctrl-C / SIGTERM, then destroy them and shut the context down.

    The shutdown is ordered: nodes first (each ``destroy_node`` stops its own threads), the
    context last, so no thread publishes into a dead context. Start ROS with :func:`init_ros`.
    """
    import rclpy
    from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor, SingleThreadedExecutor

    nodes = list(nodes)
    executor = (MultiThreadedExecutor if multithreaded else SingleThreadedExecutor)(context=context)
    for n in nodes:
        executor.add_node(n)
    stop = threading.Event()

    def _stop(signum, frame):
        stop.set()

    # SIGINT too: a process started in the background has SIGINT ignored
    previous = {sig: signal.signal(sig, _stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        # spin_once with a timeout: a signal does not interrupt the DDS wait, so a plain spin()
        # would notice it only at the next callback
        while not stop.is_set() and rclpy.ok(context=context):
            executor.spin_once(timeout_sec=STOP_POLL_S)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        for n in nodes:
            n.destroy_node()
        executor.shutdown()
        if rclpy.ok(context=context):
            rclpy.shutdown(context=context)
        for sig, handler in previous.items():
            signal.signal(sig, handler)
