"""Physics backends behind one stepper interface: RFT (:mod:`sim_node.rft`) and DEM
(:mod:`sim_node.dem`).

A :class:`Stepper` holds the robot (:mod:`sim_node.robot`) in its medium and advances it under
joint commands: the live node (:mod:`sim_node.node`) and the batch :func:`sim_node.simulate.
simulate` both drive it. :func:`make_stepper` builds one by name; the DEM backend (numba
kernels, a prepared bed) is imported only when asked for.

Samples are dicts of arrays over T sample times: ``t`` (T,) s, ``joint_angle`` and
``joint_rate`` (T, N) rad, rad/s, ``segment_pose`` (T, N+1, 3) x, y (m), heading (rad),
``torque`` (T, N) N m, ``residual`` (T,).
"""
from __future__ import annotations

from typing import Iterable, Protocol

import numpy as np

from sandswim_core.config import RunConfig
from sandswim_core.errors import UserError

#: Physics backends by name.
PHYSICS = ("rft", "dem")


class Stepper(Protocol):
    """What a physics backend offers."""

    physics: str
    cfg: RunConfig
    effects: list

    @property
    def n_joints(self) -> int: ...

    @property
    def now(self) -> float:
        """Simulated time reached (s)."""

    def reset(self, start: tuple[float, float, float] | None = None) -> None:
        """Straight body at rest at ``start`` (x, y, heading; default ``robot.start``), t = 0."""

    def advance(self, t_end: float, commands_t: np.ndarray, commands: np.ndarray,
                out_t: np.ndarray) -> dict[str, np.ndarray]:
        """Integrate to ``t_end`` (s) under the commands (K,) s, (K, N) rad held from their
        times; the samples at the times ``out_t`` in (now, t_end]."""

    def sample(self) -> dict[str, np.ndarray]:
        """The current state as one sample."""

    def holding_command(self) -> np.ndarray:
        """The command (N,) rad that holds the servos where they are."""

    def markers(self, segment_pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Head and tail marker ground points (T, 2) m as the camera measures them."""


def make_stepper(physics: str, cfg: RunConfig, effects: Iterable | None = None,
                 **options) -> Stepper:
    """The ``physics`` backend's stepper for the robot of ``cfg`` under ``effects``; ``options``
    go to the backend (RFT: ``dt``, ``body_elements``, ``medium``; DEM: see
    :class:`sim_node.dem.stepper.DemStepper`)."""
    if physics == "rft":
        from .rft import RFTStepper  # noqa: PLC0415

        return RFTStepper(cfg, effects, **options)
    if physics == "dem":
        try:
            from .dem.stepper import DemStepper  # noqa: PLC0415 - heavy: only load on request
        except ImportError as exc:
            raise UserError(f"physics 'dem' is not available in this installation ({exc}); "
                            f"use --physics rft") from None
        return DemStepper(cfg, effects, **options)
    raise UserError(f"physics = {physics!r}: must be one of {', '.join(PHYSICS)}")
