"""Test support for real rclpy nodes over Fast DDS, isolated on localhost.

Each test run picks its own ``ROS_DOMAIN_ID`` (from the process id) and restricts discovery to
localhost, so parallel runs on one machine never see each other; each test gets a private
``rclpy.context.Context``.
"""
from __future__ import annotations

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
