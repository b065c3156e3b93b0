"""Shared, ROS-free foundation: run configuration schema, physics constants, user errors.

Every core package (controller, servo_bridge, sim_node, tracking, sim2real) depends on this one
and on nothing ROS; the ROS layer (`sandswim_ros`) depends on all of them.
"""
from __future__ import annotations

import os


def numba_cache_dir() -> str:
    """Where the compiled numba kernels are kept: ``$NUMBA_CACHE_DIR`` if set, else the user's
    cache directory (``$XDG_CACHE_HOME/sandswim/numba``, default ``~/.cache/sandswim/numba``).

    One place whatever starts the program (the console script, a test, a notebook), so the
    simulator and tracker compile once per install, not once per way of starting them
    (``make venv`` warms it: ``sandswim warm``). Set here, at the first import of any sandswim
    package, because numba reads the variable when it is imported.
    """
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.environ.setdefault("NUMBA_CACHE_DIR", os.path.join(base, "sandswim", "numba"))


numba_cache_dir()
