"""Graph launcher: start a set of sandswim nodes as processes, publish the run config, stop cleanly.

PyPI's ROS 2 has no ``ros2 launch``; this is the small part of it sandswim needs. Each node runs
in its own process (``sandswim <command> ...``) so the graph is exactly what a lab runs, over
DDS; the launcher itself publishes ``/sandswim/run_config`` (transient-local, once) and
supervises: if a node dies the launcher reports it and stops the rest; Ctrl-C (SIGINT) or
SIGTERM stops every node with SIGINT, then SIGTERM, then SIGKILL after a grace period.
"""
from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

log = logging.getLogger("sandswim.graph")

SANDSWIM = str(Path(sys.executable).with_name("sandswim"))


@dataclass
class NodeProcess:
    """One node of the graph: a name for logs and the ``sandswim`` arguments that start it."""

    name: str
    args: list[str]
    #: Wait until this returns True before starting the next node (e.g. a pty link exists).
    ready: Callable[[], bool] | None = None
    proc: subprocess.Popen | None = field(default=None, repr=False)
    log_path: Path | None = None

    def start(self, env: dict[str, str], log_dir: Path) -> None:
        self.log_path = log_dir / f"{self.name}.log"
        out = open(self.log_path, "w")
        self.proc = subprocess.Popen([SANDSWIM, *self.args], env=env, stdout=out,
                                     stderr=subprocess.STDOUT, start_new_session=True)
        out.close()

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def tail(self, lines: int = 5) -> str:
        if not self.log_path or not self.log_path.exists():
            return ""
        return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-lines:])


class Graph:
    """Start ``nodes`` in order, publish ``config_yaml``, supervise until stopped or ``duration``."""

    def __init__(self, nodes: Sequence[NodeProcess], config_yaml: str, log_dir: Path,
                 env: dict[str, str] | None = None):
        self.nodes = list(nodes)
        self.config_yaml = config_yaml
        self.log_dir = Path(log_dir)
        self.env = dict(os.environ if env is None else env)
        self._stop = threading.Event()
        self.failed: NodeProcess | None = None

    # -- lifecycle --------------------------------------------------------------------------
    def start(self, ready_timeout: float = 20.0) -> None:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        for node in self.nodes:
            log.info("starting %s: sandswim %s", node.name, " ".join(node.args))
            node.start(self.env, self.log_dir)
            if node.ready is not None:
                deadline = time.monotonic() + ready_timeout
                while not node.ready():
                    if not node.alive() or time.monotonic() > deadline:
                        self.failed = node
                        self.stop()
                        raise RuntimeError(f"{node.name} did not come up: {node.tail()}")
                    time.sleep(0.05)

    def supervise(self, duration: float | None = None, poll: float = 0.2) -> int:
        """Block until ``duration`` s pass, a node exits, or :meth:`request_stop`. Returns 0 or 1."""
        t_end = None if duration is None else time.monotonic() + duration
        while not self._stop.is_set():
            for node in self.nodes:
                if not node.alive():
                    self.failed = node
                    log.error("%s exited with %s:\n%s", node.name, node.proc.returncode, node.tail())
                    return 1
            if t_end is not None and time.monotonic() >= t_end:
                return 0
            self._stop.wait(poll)
        return 0

    def request_stop(self, *_args) -> None:
        self._stop.set()

    def stop(self, grace: float = 5.0) -> None:
        """Stop nodes in reverse start order: SIGINT, then SIGTERM, then SIGKILL."""
        for sig, wait in ((signal.SIGINT, grace), (signal.SIGTERM, 2.0), (signal.SIGKILL, 2.0)):
            live = [n for n in reversed(self.nodes) if n.alive()]
            if not live:
                return
            for n in live:
                try:
                    os.killpg(n.proc.pid, sig)
                except ProcessLookupError:
                    pass
            deadline = time.monotonic() + wait
            for n in live:
                try:
                    n.proc.wait(timeout=max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    pass


def publish_run_config(config_yaml: str, context=None, namespace: str = ""):
    """A node that publishes ``config_yaml`` on /sandswim/run_config (transient-local, once),
    in ``namespace`` (e.g. ``robot1``: ``/robot1/sandswim/run_config``).

    Returns the node; keep it alive (spinning not needed) so late joiners get the message.
    """
    from rclpy.node import Node
    from std_msgs.msg import String

    from .topics import RUN_CONFIG, qos_for, relative

    node = Node("run_config", namespace=namespace or None, context=context)
    pub = node.create_publisher(String, relative(RUN_CONFIG), qos_for(RUN_CONFIG))
    pub.publish(String(data=config_yaml))
    node._sandswim_keep = pub  # noqa: SLF001 - the publisher must outlive this function
    return node
