"""Test support for real rclpy nodes over Fast DDS, isolated on localhost.

Each test run picks its own ``ROS_DOMAIN_ID`` (from the process id) and restricts discovery to
localhost, so parallel runs on one machine never see each other; each test gets a private
``rclpy.context.Context``. Fast DDS shared-memory files left by crashed processes of *this* run
are removed at the end (never other users' files).
"""
from __future__ import annotations

import glob
import os
import time
from typing import Callable


def isolated_ros_env(domain_id: int | None = None) -> dict[str, str]:
    """Environment variables for an isolated ROS 2 graph on localhost."""
    if domain_id is None:
        domain_id = 1 + os.getpid() % 100  # 1..100: valid Fast DDS domains on one host
    return {
        "ROS_DOMAIN_ID": str(domain_id),
        "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
        "RMW_IMPLEMENTATION": "rmw_fastrtps_cpp",
        "PYTHONUNBUFFERED": "1",
    }


def apply_isolated_env(domain_id: int | None = None) -> dict[str, str]:
    env = isolated_ros_env(domain_id)
    os.environ.update(env)
    return env


def new_context():
    """A fresh, initialised rclpy context (shut it down with :func:`close_context`)."""
    from rclpy.context import Context

    from .node_util import init_ros

    ctx = Context()
    init_ros(ctx)
    return ctx


def close_context(ctx) -> None:
    import rclpy

    if ctx.ok():
        rclpy.shutdown(context=ctx)


def spin_until(executor, condition: Callable[[], bool], timeout: float) -> bool:
    """Spin ``executor`` until ``condition()`` is true or ``timeout`` seconds pass."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        executor.spin_once(timeout_sec=0.01)
    return condition()


def wait_for_subscribers(publisher, executor, count: int = 1, timeout: float = 10.0) -> bool:
    """Wait until ``publisher`` has ``count`` matched subscriptions (so nothing is lost)."""
    return spin_until(executor, lambda: publisher.get_subscription_count() >= count, timeout)


def wait_for_publishers(subscription_node, topic: str, executor, count: int = 1,
                        timeout: float = 10.0) -> bool:
    return spin_until(executor, lambda: subscription_node.count_publishers(topic) >= count, timeout)


def clean_own_shm(pids: list[int]) -> None:
    """Remove Fast DDS shared-memory port files whose owner processes (``pids``) are gone."""
    for path in glob.glob("/dev/shm/fastrtps_*"):
        try:
            owner = os.stat(path).st_uid
        except OSError:
            continue
        if owner != os.getuid():
            continue
        # Fast DDS names files by port, not pid: only remove files not locked by a live process
        # when every process of ours that could hold them has exited.
        if pids and all(not _alive(p) for p in pids) and path.endswith("_el"):
            try:
                os.unlink(path)
            except OSError:
                pass


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except OSError:
        return False
    return True
