"""Shared fixtures. ROS tests run real rclpy nodes over Fast DDS in an isolated localhost domain."""
from __future__ import annotations

import os

import pytest

from sandswim_ros.testing import apply_isolated_env, close_context, new_context

# One DDS domain per test run, localhost only; set before any rclpy import in this process.
ROS_ENV = apply_isolated_env()


@pytest.fixture
def ros_env() -> dict[str, str]:
    """Environment for child processes that must join this test run's ROS graph."""
    env = dict(os.environ)
    env.update(ROS_ENV)
    return env


@pytest.fixture
def ros_context():
    """A private rclpy context, shut down after the test."""
    ctx = new_context()
    yield ctx
    close_context(ctx)
