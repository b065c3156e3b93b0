"""The launcher waits for each node to be ready, says what it waits for, and gives up with the
node's own reason (real processes reporting through sandswim_ros.readiness)."""
from __future__ import annotations

import sys
import textwrap

import pytest

from sandswim_ros import readiness
from sandswim_ros.graph import Graph, GraphError, NodeProcess


class ScriptNode(NodeProcess):
    """A node process running a Python snippet instead of a sandswim command."""

    def __init__(self, name, code, ready_timeout=20.0):
        super().__init__(name, [], ready_timeout)
        self.code = textwrap.dedent(code)

    def command(self):
        return [sys.executable, "-c", self.code]


COMPILING_THEN_READY = """
    import time
    from sandswim_ros import readiness
    readiness.report("compiling", "simulator kernels")
    time.sleep(2.5)
    readiness.report("ready", "first sample out")
    time.sleep(30)
"""


def test_waits_for_ready_with_progress_lines(tmp_path):
    lines = []
    g = Graph([ScriptNode("sim_robot", COMPILING_THEN_READY),
               ScriptNode("controller", COMPILING_THEN_READY)], "", tmp_path)
    try:
        g.start(progress=lines.append)
        assert all(n.readiness().ready for n in g.nodes)
    finally:
        g.stop()
    sim = [ln for ln in lines if "sim_robot" in ln]
    assert sim and all("compiling (simulator kernels)" in ln for ln in sim), lines
    assert lines.index(sim[-1]) < lines.index(next(ln for ln in lines if "controller" in ln))


@pytest.mark.parametrize("code, reason", [
    ("""
     import time
     from sandswim_ros import readiness
     readiness.report("waiting", "serial link down: /dev/ttyX: no such device")
     time.sleep(30)
     """, "not ready after 2 s (waiting: serial link down: /dev/ttyX: no such device)"),
    ("""
     from sandswim_ros import readiness
     readiness.report("starting", "")
     raise SystemExit(3)
     """, "exited (status 3) before it was ready"),
    ("""
     import time
     from sandswim_ros import readiness
     readiness.report("failed", "calibration file missing")
     time.sleep(30)
     """, "failed: calibration file missing"),
])
def test_gives_up_with_the_reason(tmp_path, code, reason):
    g = Graph([ScriptNode("servo_bridge", code, ready_timeout=2.0),
               ScriptNode("controller", COMPILING_THEN_READY)], "", tmp_path)
    with pytest.raises(GraphError, match="servo_bridge") as info:
        g.start(progress=lambda _: None)
    assert reason in str(info.value)
    assert g.failed is g.nodes[0]
    assert g.nodes[1].proc is None                    # the next node was never started
    assert not g.nodes[0].alive()                     # and the failed one was stopped
