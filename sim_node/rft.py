"""The RFT physics backend: the robot of :mod:`sim_node.robot` in a resistive-force medium.

The joints follow the reference servo model (CONTRACT §6, commands held per 20 ms frame); the
medium pushes on every element of the body by resistive force theory (RFT,
:mod:`sim_node.model`); the body is quasi-static: at every instant the net force and net torque
on the chain are zero, which fixes its translation and rotation rates (solved by Newton's method
in :mod:`sim_node.kernel`). Effects (:mod:`sim_node.effects`) set the physics knobs it reads.

Time in s, lengths in m, angles in rad, torques in N m, all in the container frame.
"""
from __future__ import annotations

import math
from typing import Iterable

import numpy as np

from sandswim_core.config import RunConfig
from sandswim_core.constants import FRAME_PERIOD_S
from sandswim_core.errors import ConfigError, UserError

from . import kernel
from .effects import DRIFT_CHUNK_S, Effect, Knobs, apply_effects
from .model import RFTMedium, medium_from_preset
from .robot import (DEFAULT_BODY_ELEMENTS, Body, body_from_config, head_pose_for_start,
                    segment_poses)

#: Integration step (s): 5 per servo frame. Against a 0.5 ms step: eta within 0.01 %, torque
#: amplitudes within about 1 % (tests/sim_node/test_physics.py checks 2 %).
DEFAULT_DT = 0.004


def _tether_point(body: Body) -> tuple[int, float]:
    """Fine segment and distance behind its proximal end of the tail segment's centre (mast)."""
    start = int(body.motor_joint[-1])
    half = 0.5 * float(body.seg_len[start:].sum())
    acc = 0.0
    for k in range(start, body.n_fine):
        if acc + body.seg_len[k] >= half:
            return k, half - acc
        acc += float(body.seg_len[k])
    return body.n_fine - 1, float(body.seg_len[-1])


class RFTStepper:
    """The RFT physics as a stepper (:class:`sim_node.backends.Stepper`): reset, advance under
    commands, read samples.

    ``cfg`` run configuration; ``effects`` list of :class:`sim_node.effects.Effect`; ``dt``
    integration step (s); ``body_elements`` RFT elements along the body; ``medium``: RFT
    coefficients instead of ``cfg.medium.preset``.
    """

    physics = "rft"

    def __init__(self, cfg: RunConfig, effects: Iterable[Effect] | None = None,
                 dt: float = DEFAULT_DT, body_elements: int = DEFAULT_BODY_ELEMENTS,
                 medium: RFTMedium | None = None):
        if not (isinstance(dt, (int, float)) and 1e-5 <= dt <= FRAME_PERIOD_S):
            raise ConfigError(f"dt = {dt!r}: must be in [1e-05, {FRAME_PERIOD_S}] s")
        self.cfg = cfg
        self.effects = list(effects or [])
        #: the physics as the effects leave it (sim_node.effects.Knobs)
        self.knobs: Knobs = apply_effects(self.effects, cfg.wave.motors, Knobs.from_config(cfg))
        self.body = body_from_config(cfg, body_elements)
        base = medium or medium_from_preset(cfg.medium.preset, cfg.robot.depth, cfg.robot.height)
        self.medium = RFTMedium(base.C_S, base.C_F * self.knobs.friction_scale, base.C_L,
                                base.cot_gamma0, base.name)
        self.dt = float(dt)
        self.tau = float(self.knobs.time_constant)
        self.max_speed = float(self.knobs.max_speed)
        n = self.body.n_motors
        self.offsets = np.zeros(n)
        for j, off in self.knobs.offsets.items():
            self.offsets[j - 1] = off
        self.ext_seg, self.ext_s = _tether_point(self.body)
        self._coeffs = self.medium.as_array()
        self.reset()

    @property
    def n_joints(self) -> int:
        return self.body.n_motors

    @property
    def now(self) -> float:
        """Simulated time reached (s)."""
        return float(self.t[0])

    def reset(self, start: tuple[float, float, float] | None = None) -> None:
        """Straight body at rest at ``start`` (x, y, heading; default ``robot.start``), t = 0.
        With a joint offset the servo starts at its (offset) neutral."""
        s = self.cfg.robot.start
        x, y, hd = start if start is not None else (s.x, s.y, s.heading)
        self.t = np.zeros(1)
        self.servo = self.offsets.copy()
        self.joint = self.offsets.copy()
        self.head_pose = head_pose_for_start(self.body, x, y, hd)
        if np.any(self.offsets):
            # place the (slightly bent) body so its centroid and mean heading are at the start
            pose = segment_poses(self.body, self.head_pose[None], self.joint[None])[0]
            dh = hd - pose[:, 2].mean()
            self.head_pose[2] += dh
            pose = segment_poses(self.body, self.head_pose[None], self.joint[None])[0]
            self.head_pose[:2] += np.array([x, y]) - pose[:, :2].mean(axis=0)
        self.twist = np.zeros(3 + self.n_joints)
        #: solver work: [trial evaluations, balance solves, solves that needed continuation,
        #: torque-limit steps left with no consistent stalled set, their stalled joints]
        self.stats = np.zeros(5, dtype=np.int64)
        #: torque limit: stalled set (row 0, +-1 or 0) and stalled joint rates (row 1)
        self.limit_state = np.zeros((2, self.n_joints))

    def effective_commands(self, commands_t: np.ndarray, commands: np.ndarray):
        """The commands as the servos see them: per-joint gains and lags, delayed by the
        latency, offsets added."""
        ct = np.asarray(commands_t, float)
        cm = np.asarray(commands, float)
        if self.knobs.gains:
            cm = cm.copy()
            for j, g in self.knobs.gains.items():
                cm[:, j - 1] *= g
        if self.knobs.lags:
            ct, cm = _lagged_commands(ct, cm, self.knobs.lags)
        return ct + self.knobs.delay, cm + self.offsets

    def advance(self, t_end: float, commands_t: np.ndarray, commands: np.ndarray,
                out_t: np.ndarray) -> dict[str, np.ndarray]:
        """Integrate to ``t_end`` (s) under the (raw, as-sent) commands; samples at ``out_t``
        (times in (now, t_end]) as a dict of arrays: t, joint_angle, joint_rate, segment_pose,
        torque, residual (and the head tip's pose, head_pose)."""
        cmd_t, cmd = self.effective_commands(commands_t, commands)
        if cmd.ndim != 2 or cmd.shape[1] != self.n_joints or cmd.shape[0] != cmd_t.size:
            raise UserError(f"commands must be K x {self.n_joints} with K command times, got "
                            f"{cmd.shape} and {cmd_t.shape}")
        out_t = np.asarray(out_t, float)
        out_t = out_t[(out_t > self.t[0] + 1e-12) & (out_t <= t_end + 1e-12)]
        k = out_t.size
        n = self.n_joints
        o_joint = np.zeros((k, n))
        o_pose = np.zeros((k, 3))
        o_torque = np.zeros((k, n))
        o_rate = np.zeros((k, n))
        o_res = np.zeros(k)
        # external force in the container frame at the tether point: the tether's pull
        # towards -x plus a body_force correction term
        ext_wx = -self.knobs.tether + self.knobs.body_force[0]
        ext_wy = self.knobs.body_force[1]
        cmd_t, cmd = np.ascontiguousarray(cmd_t), np.ascontiguousarray(cmd)
        drifting = self.knobs.friction_drift != 0.0 or self.knobs.speed_drift != 0.0
        bounds = [float(t_end)]
        if drifting:   # piecewise-constant parameters, updated every DRIFT_CHUNK_S
            t0 = float(self.t[0])
            n_chunks = max(1, int(math.ceil((t_end - t0) / DRIFT_CHUNK_S - 1e-9)))
            bounds = [min(t0 + (c + 1) * DRIFT_CHUNK_S, float(t_end)) for c in range(n_chunks)]
        for t_chunk in bounds:
            vmax, coeffs = self.max_speed, self._coeffs
            if drifting:
                t_mid = 0.5 * (float(self.t[0]) + t_chunk)
                vmax = self.max_speed * max(1.0 + self.knobs.speed_drift * t_mid, 0.05)
                coeffs = self._coeffs.copy()
                coeffs[1] *= max(1.0 + self.knobs.friction_drift * t_mid, 0.0)
            kernel.run(self.t, self.servo, self.joint, self.head_pose, self.twist,
                       cmd_t, cmd, t_chunk,
                       self.dt, self.tau, vmax, self.knobs.backlash, self.knobs.torque_limit,
                       ext_wx, ext_wy, self.ext_seg, self.ext_s, self.body.seg_len,
                       self.body.gl_s, self.body.gl_w,
                       self.body.motor_joint, coeffs, kernel.EPS_REL,
                       out_t, o_joint, o_pose, o_torque, o_rate, o_res, self.stats,
                       self.limit_state)
        return {"t": out_t, "joint_angle": o_joint, "joint_rate": o_rate, "head_pose": o_pose,
                "segment_pose": segment_poses(self.body, o_pose, o_joint),
                "torque": o_torque, "residual": o_res}

    def sample(self) -> dict[str, np.ndarray]:
        """The current state as a one-sample dict (same keys as :meth:`advance`)."""
        head = self.head_pose[None].copy()
        joint = self.joint[None].copy()
        return {"t": self.t.copy(), "joint_angle": joint,
                "joint_rate": np.zeros((1, self.n_joints)), "head_pose": head,
                "segment_pose": segment_poses(self.body, head, joint),
                "torque": np.zeros((1, self.n_joints)), "residual": np.zeros(1)}

    def holding_command(self) -> np.ndarray:
        """The command (N,) rad that holds the servos where they are (before any command)."""
        return self.servo - self.offsets

    def markers(self, seg_pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Head and tail marker ground points (T, 2) as the camera measures them."""
        head = self.knobs.measure(seg_pose[:, 0, :2])
        tail = self.knobs.measure(seg_pose[:, -1, :2])
        return head.copy(), tail.copy()


def _lagged_commands(ct: np.ndarray, cm: np.ndarray, lags) -> tuple[np.ndarray, np.ndarray]:
    """Commands with joint j's acting ``lag`` s late (``lags``: {joint 1..N: s}): one command
    row at every time any joint's command changes, each joint holding its own (shifted)
    staircase (zero before its first command, like the servos' start)."""
    shift = np.zeros(cm.shape[1])
    for j, lag in lags.items():
        shift[j - 1] = lag
    times = np.unique(np.concatenate([ct + d for d in np.unique(shift)]))
    out = np.empty((times.size, cm.shape[1]))
    for j in range(cm.shape[1]):
        idx = np.searchsorted(ct + shift[j], times + 1e-9, side="right") - 1
        out[:, j] = np.where(idx >= 0, cm[np.maximum(idx, 0), j], 0.0)
    return times, out
