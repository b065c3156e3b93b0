"""The DEM backend as a stepper (:class:`sim_node.backends.Stepper`), for the live node.

The robot (:class:`sim_node.dem.robot.DemRobot`) on a prepared bed (:mod:`sim_node.dem.swim`,
``python -m sim_node.dem.prepare``) advances one coupling interval at a time towards the joint
command held at that time; samples are the state at the first interval boundary at or after
each requested time (at most one coupling interval, ``dt * coupling_steps`` s, late) and carry
the requested time. The batch run with checkpoints stays :func:`sim_node.dem.swim.simulate`.

Torques are quasi-static motor torques (N m); ``residual`` is zero (no force balance is solved
in DEM). Effects are not modelled in DEM.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from sandswim_core.config import RunConfig
from sandswim_core.errors import UserError
from sim_node.robot import held_commands

from .robot import DEFAULT_COUPLING_STEPS
from .swim import contact_overrides, load_robot_bed


class DemStepper:
    """The robot of ``cfg`` on the prepared bed ``bed`` (default: ``medium.bed`` or
    ``dem.bed`` of the run config); ``coupling_steps`` DEM steps per robot update."""

    physics = "dem"

    def __init__(self, cfg: RunConfig, effects=None, bed: str | Path | None = None,
                 coupling_steps: int = DEFAULT_COUPLING_STEPS):
        effects = list(effects or [])
        if effects:
            raise UserError("effects are not modelled with physics 'dem' (use physics 'rft' for "
                            f"{', '.join(getattr(e, 'name', str(e)) for e in effects)})")
        dem_cfg = cfg.extra.get("dem") or {}
        self.overrides = contact_overrides(dem_cfg)
        bed = bed or cfg.medium.extra.get("bed") or dem_cfg.get("bed")
        if bed is None or not Path(bed).is_file():
            raise UserError(
                f"physics 'dem' needs a prepared bed{f' ({bed} not found)' if bed else ''}: make "
                "it with `python -m sim_node.dem.prepare --config RUN.yaml --out bed.npz` and set "
                "`medium: {model: dem, preset: dem-plastic-6mm, bed: bed.npz}` in the run config")
        self.cfg = cfg
        self.effects: list = []
        self.bed = Path(bed)
        self.coupling_steps = int(coupling_steps)
        self.reset()

    @property
    def n_joints(self) -> int:
        return int(self.cfg.wave.motors)

    @property
    def now(self) -> float:
        return float(self.robot.t)

    def reset(self, start: tuple[float, float, float] | None = None) -> None:
        """The bed as prepared, robot straight where it was placed, t = 0 (``start`` must be
        None: the robot's place is part of the prepared bed)."""
        if start is not None:
            raise UserError("physics 'dem': the start pose is fixed by the prepared bed")
        self.system, self.robot = load_robot_bed(self.cfg, self.bed, self.coupling_steps)
        if self.overrides:
            self.system.params = self.system.params.replace(**self.overrides)
        self.robot.t = 0.0

    def sample(self) -> dict[str, np.ndarray]:
        r = self.robot
        return {"t": np.array([r.t]), "joint_angle": r.beta[None].copy(),
                "joint_rate": r.betadot[None].copy(), "segment_pose": r.poses().copy()[None],
                "torque": r.joint_torques(r.last_wrench)[None], "residual": np.zeros(1)}

    def advance(self, t_end: float, commands_t: np.ndarray, commands: np.ndarray,
                out_t: np.ndarray) -> dict[str, np.ndarray]:
        ct = np.asarray(commands_t, float)
        cm = np.asarray(commands, float)
        if cm.ndim != 2 or cm.shape[1] != self.n_joints or cm.shape[0] != ct.size:
            raise UserError(f"commands must be K x {self.n_joints} with K command times, got "
                            f"{cm.shape} and {ct.shape}")
        out_t = np.asarray(out_t, float)
        out_t = out_t[(out_t > self.now + 1e-12) & (out_t <= t_end + 1e-12)]
        rows, k = [], 0
        while self.robot.t < t_end - 1e-12:
            self.robot.step(held_commands(ct, cm, np.array([self.robot.t]))[0])
            while k < out_t.size and out_t[k] <= self.robot.t + 1e-12:
                s = self.sample()
                s["t"] = out_t[k:k + 1].copy()
                rows.append(s)
                k += 1
        keys = ("t", "joint_angle", "joint_rate", "segment_pose", "torque", "residual")
        if not rows:
            empty = self.sample()
            return {key: empty[key][:0] for key in keys}
        return {key: np.concatenate([r[key] for r in rows]) for key in keys}

    def holding_command(self) -> np.ndarray:
        return self.robot.beta.copy()

    def markers(self, segment_pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return segment_pose[:, 0, :2].copy(), segment_pose[:, -1, :2].copy()
