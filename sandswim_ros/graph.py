"""Graph launcher: start a set of sandswim nodes as processes, publish the run config, stop cleanly.

PyPI's ROS 2 has no ``ros2 launch``; this is the small part of it sandswim needs. Each node runs
in its own process (``sandswim <command> ...``) so the graph is exactly what a lab runs, over
DDS; the launcher itself publishes ``/sandswim/run_config`` (transient-local, once) and
supervises: if a node dies the launcher reports it and stops the rest; Ctrl-C (SIGINT) or
SIGTERM stops every node with SIGINT, then SIGTERM, then SIGKILL after a grace period.

Nodes start one at a time, each only once the one before is *ready* (:mod:`readiness`: its
kernels compiled, its first sample out, its serial link up). While a node is not ready the
launcher prints what it waits for every few seconds; a node that exits, reports ``failed`` or
is not ready within its timeout stops the graph with that reason (:class:`GraphError`).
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

from . import readiness

log = logging.getLogger("sandswim.graph")

SANDSWIM = str(Path(sys.executable).with_name("sandswim"))


#: Seconds between progress lines while the launcher waits for a node.
PROGRESS_EVERY_S = 5.0


def _renice(increment: int) -> None:
    """In a starting node's process: add ``increment`` to its niceness. A negative one (a
    higher priority) needs CAP_SYS_NICE; without it the node runs at normal priority."""
    try:
        os.nice(increment)
    except OSError:
        pass


class GraphError(RuntimeError):
    """The graph did not come up (or a node failed): the message says which node and why."""


@dataclass
class NodeProcess:
    """One node of the graph: a name for logs, the ``sandswim`` arguments that start it, and
    how long it may take to report ready (s)."""

    name: str
    args: list[str]
    ready_timeout: float = 60.0
    #: Niceness added to the process: > 0 for the heavy nodes, which yield the CPU to the
    #: 20 ms loops; < 0 (where permitted) for the nodes that keep those loops.
    nice: int = 0
    proc: subprocess.Popen | None = field(default=None, repr=False)
    log_path: Path | None = None
    ready_path: Path | None = None

    def start(self, env: dict[str, str], log_dir: Path) -> None:
        self.log_path = log_dir / f"{self.name}.log"
        self.ready_path = log_dir / f"{self.name}.ready"
        self.ready_path.unlink(missing_ok=True)
        out = open(self.log_path, "w")
        self.proc = subprocess.Popen(self.command(),
                                     env={**env, readiness.ENV: str(self.ready_path)},
                                     stdout=out, stderr=subprocess.STDOUT, start_new_session=True,
                                     preexec_fn=(lambda n=self.nice: _renice(n)) if self.nice
                                     else None)
        out.close()

    def command(self) -> list[str]:
        return [SANDSWIM, *self.args]

    def readiness(self) -> readiness.Readiness | None:
        return readiness.read(self.ready_path) if self.ready_path else None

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
    def start(self, progress: Callable[[str], None] = print) -> None:
        """Start the nodes in order, each once the one before is ready; :class:`GraphError`
        (after stopping what runs) if one is not. ``progress`` gets the waiting lines."""
        self.log_dir.mkdir(parents=True, exist_ok=True)
        for node in self.nodes:
            log.info("starting %s: sandswim %s", node.name, " ".join(node.args))
            node.start(self.env, self.log_dir)
            try:
                self._wait_ready(node, progress)
            except GraphError:
                self.failed = node
                self.stop()
                raise

    def _wait_ready(self, node: NodeProcess, progress: Callable[[str], None]) -> None:
        t0 = time.monotonic()
        shown, next_line = None, t0 + 1.0
        while True:
            r = node.readiness()
            elapsed = time.monotonic() - t0
            if r is not None and r.ready:
                log.info("%s ready after %.1f s%s", node.name, elapsed,
                         f" ({r.detail})" if r.detail else "")
                return
            if not node.alive():
                time.sleep(0.2)              # let the log catch the last lines
                raise GraphError(f"{node.name} exited (status {node.proc.returncode}) before it "
                                 f"was ready" + (f" ({r.detail})" if r and r.detail else "")
                                 + f"; its log {node.log_path}:\n{node.tail(8)}")
            if r is not None and r.state == "failed":
                raise GraphError(f"{node.name} failed: {r.detail}")
            if elapsed > node.ready_timeout:
                why = f"{r.state}: {r.detail}" if r else "it reported nothing"
                raise GraphError(f"{node.name} not ready after {node.ready_timeout:.0f} s "
                                 f"({why}); its log {node.log_path}")
            now = time.monotonic()
            if r is not None and ((r.state, r.detail) != shown or now >= next_line) \
                    and now >= t0 + 1.0:
                progress(f"sandswim run: waiting for {node.name}: {r.state}"
                         + (f" ({r.detail})" if r.detail else "") + f", {elapsed:.0f} s")
                shown, next_line = (r.state, r.detail), now + PROGRESS_EVERY_S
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
