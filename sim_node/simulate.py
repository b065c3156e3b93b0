"""The simulator's public API: ``simulate(cfg, commands_t, commands, ...) -> SimResult``.

The robot (:mod:`sim_node.robot`: chain, poses, servo law, command hold, :class:`SimResult`)
swims in one of two physics backends behind one stepper interface (:mod:`sim_node.backends`):
resistive force theory (:mod:`sim_node.rft`, the default) or DEM (:mod:`sim_node.dem`).
Effects (:mod:`sim_node.effects`) change the command, the servo, the medium or the measurement.

Two ways in:

* :func:`simulate` runs a whole command sequence as fast as possible (batch, ``sim-run``).
* :func:`sim_node.backends.make_stepper` advances step by step as commands arrive (the ROS node).

Time in s, lengths in m, angles in rad, torques in N m, all in the container frame.
"""
from __future__ import annotations

import math
import time
from typing import Iterable, Sequence

import numpy as np

from sandswim_core.config import RunConfig
from sandswim_core.constants import FRAME_PERIOD_S
from sandswim_core.errors import UserError

from .backends import PHYSICS, Stepper
from .effects import Effect
from .model import RFTMedium
from .rft import DEFAULT_DT, RFTStepper
from .robot import DEFAULT_BODY_ELEMENTS, SimResult, check_commands, held_commands


def simulate(cfg: RunConfig, commands_t: Sequence[float] | np.ndarray,
             commands: np.ndarray, effects: Iterable[Effect] | None = None,
             physics: str = "rft", output_dt: float | None = None, t_end: float | None = None,
             dt: float = DEFAULT_DT, body_elements: int = DEFAULT_BODY_ELEMENTS,
             medium: RFTMedium | None = None, **options) -> SimResult:
    """Simulate the robot of ``cfg`` under joint commands and return the sampled run.

    ``commands_t`` (K,) s, ``commands`` (K, N) rad: command k is held from ``commands_t[k]``
    until the next (one per 20 ms frame from the controller). ``effects``: list of
    :class:`sim_node.effects.Effect`. ``physics``: ``"rft"`` (:mod:`sim_node.rft`) or ``"dem"``
    (:mod:`sim_node.dem`, loaded on demand). ``output_dt``: sample spacing (s), default one
    camera frame (1/camera.fps). ``t_end``: default one frame after the last command.
    ``medium``: RFT coefficients to use instead of ``cfg.medium.preset`` (rft physics only,
    e.g. a drag fit not yet saved as a preset). The body starts straight at ``robot.start``
    at t = 0.
    """
    if physics not in PHYSICS:
        raise UserError(f"physics = {physics!r}: must be one of {', '.join(PHYSICS)}")
    ct, cm = check_commands(cfg, commands_t, commands)
    if output_dt is None:
        output_dt = 1.0 / cfg.camera.fps
    if not (isinstance(output_dt, (int, float)) and output_dt > 0 and math.isfinite(output_dt)):
        raise UserError(f"output_dt = {output_dt!r}: must be a positive number of seconds")
    if t_end is None:
        t_end = float(ct[-1]) + FRAME_PERIOD_S
    if not t_end > 0:
        raise UserError(f"t_end = {t_end!r}: must be > 0 s")
    if physics == "dem":
        if medium is not None:
            raise UserError("medium: RFT coefficients apply to rft physics only")
        return _simulate_dem(cfg, ct, cm, effects, output_dt, t_end, **options)
    if options:
        raise UserError(f"unknown simulate() options for rft physics: {', '.join(options)}")

    wall0 = time.perf_counter()
    sim = RFTStepper(cfg, effects, dt=dt, body_elements=body_elements, medium=medium)
    n_out = int(math.floor(t_end / output_dt + 1e-9))
    out_t = np.arange(1, n_out + 1) * output_dt
    first = sim.sample()
    rest = sim.advance(t_end, ct, cm, out_t)
    samples = {k: np.concatenate([first[k], rest[k]]) for k in first}
    return _result(sim, samples, ct, cm, time.perf_counter() - wall0)


def warm_up(cfg: RunConfig) -> None:
    """Compile (or load from cache) the numba kernels with a tiny run, so timings that follow
    measure simulation only."""
    n = cfg.wave.motors
    simulate(cfg, np.array([0.0]), np.full((1, n), 0.01), t_end=0.004, output_dt=0.002)


def _result(sim: Stepper, s: dict, ct: np.ndarray, cm: np.ndarray, wall: float) -> SimResult:
    """The :class:`SimResult` of a stepper's samples ``s`` under commands ``ct``, ``cm``."""
    pose = s["segment_pose"]
    head, tail = sim.markers(pose)
    return SimResult(
        t=s["t"], joint_cmd=held_commands(ct, cm, s["t"]), joint_angle=s["joint_angle"],
        joint_rate=s["joint_rate"], segment_pose=pose, body_xy=pose[:, :, :2].mean(axis=1),
        heading=pose[:, :, 2].mean(axis=1), head_xy=head, tail_xy=tail, torque=s["torque"],
        residual=s["residual"], cfg=sim.cfg, effects=list(sim.effects), physics=sim.physics,
        wall_time_s=wall)


def _simulate_dem(cfg, ct, cm, effects, output_dt, t_end, **options) -> SimResult:
    """The DEM backend's batch run: ``sim_node.dem.simulate(cfg, commands_t, commands, effects=,
    output_dt=, t_end=, **options) -> SimResult`` (with its bed preparation and checkpoints),
    imported lazily."""
    try:
        from . import dem  # noqa: PLC0415 - heavy and optional: only load on request
        dem_simulate = getattr(dem, "simulate")
    except (ImportError, AttributeError) as exc:
        raise UserError("physics 'dem' is not available in this installation "
                        f"(sim_node.dem.simulate could not be loaded: {exc}); use --physics rft"
                        ) from None
    return dem_simulate(cfg, ct, cm, effects=list(effects or []), output_dt=output_dt,
                        t_end=t_end, **options)
