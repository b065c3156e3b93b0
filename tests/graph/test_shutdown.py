"""Ctrl-C / SIGTERM stop a node process in order: its own threads first, the ROS context last.

rclpy's default signal handler shuts the context down the moment the signal arrives; a node
thread that publishes on its own clock (the servo bridge heartbeat, the controller's frame
thread) then fails with "publisher's context is invalid". The node here publishes from its own
thread as fast as it can, so that window is hit on every run unless the shutdown is ordered.
"""
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

BUSY_NODE = textwrap.dedent("""
    import sys
    import threading
    import time

    from rclpy.node import Node
    from std_msgs.msg import UInt16MultiArray

    from sandswim_ros.node_util import init_ros, run_nodes


    class BusyPublisher(Node):
        def __init__(self):
            super().__init__("busy_publisher")
            self.pub = self.create_publisher(UInt16MultiArray, "/sandswim_test/busy", 10)
            self.halt = threading.Event()
            self.sent = 0
            self.thread = threading.Thread(target=self._loop, daemon=True)
            self.thread.start()

        def _loop(self):
            while not self.halt.is_set():
                self.pub.publish(UInt16MultiArray(data=[1500] * 8))  # raises once the context is gone
                self.sent += 1

        def destroy_node(self):
            self.halt.set()
            self.thread.join(5.0)
            print(f"sent {self.sent}", flush=True)
            return super().destroy_node()


    if sys.argv[1:] == ["rclpy-handlers"]:
        # the unordered shutdown this test guards against: rclpy's handler, a plain spin
        import rclpy
        from rclpy.executors import ExternalShutdownException

        rclpy.init()
        node = BusyPublisher()
        print("spinning", flush=True)
        try:
            rclpy.spin(node)
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        # whatever a node does between the signal and stopping its threads (here 0.2 s, so a
        # loaded machine cannot hide the window) it does with the context already gone
        time.sleep(0.2)
        node.destroy_node()
    else:
        init_ros()
        node = BusyPublisher()
        print("spinning", flush=True)
        run_nodes([node])
    print("stopped", flush=True)
""")


def _run_and_signal(tmp_path, sig, *args):
    script = tmp_path / "busy_node.py"
    script.write_text(BUSY_NODE)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    proc = subprocess.Popen([sys.executable, str(script), *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)
    try:
        assert proc.stdout.readline().strip() == "spinning", proc.stderr.read()
        time.sleep(1.0)
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    return proc.returncode, out, err


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_signal_stops_node_threads_before_the_context(tmp_path, sig):
    rc, out, err = _run_and_signal(tmp_path, sig)
    assert rc == 0, err
    assert "Traceback" not in err and "context is invalid" not in err, err
    sent = int(next(line for line in out.splitlines() if line.startswith("sent ")).split()[1])
    assert sent > 100, out          # the thread really was publishing when the signal came
    assert out.rstrip().endswith("stopped"), out


def test_rclpy_default_handler_would_break_a_publishing_thread(tmp_path):
    """The control case: with rclpy's own handler the same node fails, so the test above can."""
    rc, out, err = _run_and_signal(tmp_path, signal.SIGINT, "rclpy-handlers")
    assert "context is invalid" in err, (rc, out, err)
