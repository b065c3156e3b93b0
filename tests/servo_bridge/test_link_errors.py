"""The serial link says what is wrong: no such device, permission denied (and the dialout fix),
busy, not a serial device, or a microcontroller that does not answer; on the console, in
/diagnostics, and in `sandswim run`'s exit status when the link never comes up."""
from __future__ import annotations

import os
import pty
import subprocess
import sys
import time
import tty
from pathlib import Path

import pytest

from servo_bridge.link import SerialLink

SANDSWIM = str(Path(sys.executable).with_name("sandswim"))
MISSING = "/dev/ttyNOPE_sandswim_test"


def _open_error(port: str) -> str:
    link = SerialLink(port, reconnect_s=0.01)
    assert not link.ensure_open()
    return link.stats.last_error


@pytest.fixture
def silent_pty():
    """A serial port with nothing behind it (a board that never answers): the slave's path."""
    master, slave = pty.openpty()
    tty.setraw(slave)
    yield os.ttyname(slave)
    os.close(master)
    os.close(slave)


def test_missing_device(tmp_path):
    assert "no such device" in _open_error(MISSING)
    assert "no such device" in _open_error(str(tmp_path / "gone-symlink"))


def test_busy_port(silent_pty):
    import serial

    holder = serial.Serial(silent_pty, exclusive=True)      # another program has it
    try:
        why = _open_error(silent_pty)
    finally:
        holder.close()
    assert "busy" in why and "fuser" in why, why


def test_not_a_serial_device(tmp_path):
    f = tmp_path / "plain-file"
    f.write_text("")
    assert "not a serial device" in _open_error(str(f))


def test_permission_denied_names_the_dialout_fix(silent_pty):
    os.chmod(silent_pty, 0o600)
    if os.geteuid() != 0:
        os.chmod(silent_pty, 0o000)
        assert "permission denied" in _open_error(silent_pty)
        return
    # root may open anything: a forked child opens the port as an unprivileged user would
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:                                 # pragma: no cover - the child
        try:
            os.close(r)
            os.setgid(65534)
            os.setuid(65534)
            os.write(w, _open_error(silent_pty).encode())
        finally:
            os._exit(0)
    os.close(w)
    with os.fdopen(r) as fh:
        why = fh.read()
    os.waitpid(pid, 0)
    assert "permission denied" in why and "dialout" in why, why


def test_retries_stay_visible_in_the_log(caplog):
    clock = [0]
    link = SerialLink(MISSING, reconnect_s=0.5, clock=lambda: clock[0])
    with caplog.at_level("ERROR", logger="servo_bridge.link"):
        for _ in range(60):                      # 30 s of retries
            link.ensure_open()
            clock[0] += 500_000_000
    lines = [r.getMessage() for r in caplog.records]
    assert "no such device" in lines[0] and "retrying every 0.5 s" in lines[0]
    assert 2 <= sum("still retrying" in m for m in lines) <= 4, lines   # every 10 s, not 60 lines


@pytest.mark.ros
def test_bridge_diagnostics_name_the_failure(ros_context, silent_pty):
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    from sandswim_core.config import default_config
    from sandswim_ros.node_util import ERROR
    from sandswim_ros.topics import DIAGNOSTICS, qos_for
    from servo_bridge.node import ServoBridgeNode

    for port, words in ((MISSING, "no such device"), (silent_pty, "does not answer")):
        bridge = ServoBridgeNode(default_config(), port=port, context=ros_context,
                                 reply_timeout_s=0.2, reconnect_s=0.1)
        probe = Node("diag_probe", context=ros_context)
        seen = []
        probe.create_subscription(
            DiagnosticArray, DIAGNOSTICS,
            lambda m: seen.extend((s.level, s.message) for s in m.status if "servo_bridge" in s.name),
            qos_for(DIAGNOSTICS))
        ex = SingleThreadedExecutor(context=ros_context)
        ex.add_node(bridge)
        ex.add_node(probe)
        try:
            end = time.monotonic() + 10
            while time.monotonic() < end and not any(words in m for _, m in seen):
                ex.spin_once(timeout_sec=0.05)
        finally:
            bridge.destroy_node()
            probe.destroy_node()
        hits = [(lvl, m) for lvl, m in seen if words in m]
        assert hits, seen[-3:]
        assert all((int.from_bytes(lvl, "little") if isinstance(lvl, bytes) else lvl) == ERROR
                   for lvl, _ in hits)


@pytest.mark.ros
def test_bridge_cli_prints_the_reason(ros_env):
    p = subprocess.Popen([SANDSWIM, "bridge", "--port", MISSING], env=ros_env,
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    time.sleep(4)
    p.terminate()
    out = p.communicate(timeout=20)[0]
    assert "no such device" in out and "retrying" in out, out


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.parametrize("case", ["missing", "silent"])
def test_run_exits_nonzero_when_the_link_never_comes_up(ros_env, silent_pty, tmp_path, case):
    port, words = (MISSING, "no such device") if case == "missing" else (silent_pty,
                                                                         "does not answer")
    r = subprocess.run([SANDSWIM, "run", "--robot", "serial", "--port", port, "--duration", "5",
                        "--link-timeout", "3", "--log-dir", str(tmp_path / "logs")],
                       env=ros_env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 1, r.stdout + r.stderr
    assert "graph up" not in r.stdout
    assert words in r.stderr and "servo_bridge not ready" in r.stderr, r.stderr
    assert words in r.stdout            # the progress lines said so while waiting
    assert "Traceback" not in r.stdout + r.stderr
