"""The simulator's public API: ``simulate(cfg, commands_t, commands, ...) -> SimResult``.

The robot is the chain of :mod:`sim_node.model`; its joints follow the reference servo model
(CONTRACT §6, commands held per 20 ms frame); the medium pushes on every element of the body by
resistive force theory (RFT); the body is quasi-static: at every instant the net force and net
torque on the chain are zero, which fixes its translation and rotation rates (solved by Newton's
method in :mod:`sim_node.kernel`). Effects (:mod:`sim_node.effects`) change the servo, the
medium, the load or the measurement.

Two ways in:

* :func:`simulate` runs a whole command sequence as fast as possible (batch, ``sim-run``).
* :class:`Simulator` advances step by step as commands arrive (the ROS node).

Time in s, lengths in m, angles in rad, torques in N m, all in the container frame.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Iterable, Sequence

import numpy as np

from sandswim_core.config import RunConfig
from sandswim_core.constants import FRAME_PERIOD_S
from sandswim_core.errors import ConfigError, UserError

from . import kernel
from .effects import DRIFT_CHUNK_S, Effect, Knobs, apply_effects
from .model import DEFAULT_BODY_ELEMENTS, Body, RFTMedium, body_from_config, medium_from_preset

#: Integration step (s): 5 per servo frame. Against a 0.5 ms step: eta within 0.01 %, torque
#: amplitudes within about 1 % (tests/sim_node/test_physics.py checks 2 %).
DEFAULT_DT = 0.004
PHYSICS = ("rft", "dem")


@dataclass
class SimResult:
    """A simulated run, sampled at ``t`` (T,) s.

    ``joint_cmd`` (T, N) commands as sent (before any effect), ``joint_angle`` (T, N) simulated
    joint angles, ``joint_rate`` (T, N) rad/s, ``segment_pose`` (T, N+1, 3) x, y (m) and heading
    (rad) of each robot segment centre (ground truth), ``body_xy`` (T, 2) centroid of the segment
    centres, ``heading`` (T,) mean segment heading, ``head_xy`` / ``tail_xy`` (T, 2) the mast
    markers' ground points as the camera measures them (S1 and S_{N+1} centres; ``camera_scale``
    applies here only), ``torque`` (T, N) motor torques (N m; the torque motor j exerts on the
    distal part, counter-clockwise positive), ``residual`` (T,) force/torque balance residual
    relative to the body's drag scale.
    """

    t: np.ndarray
    joint_cmd: np.ndarray
    joint_angle: np.ndarray
    joint_rate: np.ndarray
    segment_pose: np.ndarray
    body_xy: np.ndarray
    heading: np.ndarray
    head_xy: np.ndarray
    tail_xy: np.ndarray
    torque: np.ndarray
    residual: np.ndarray
    cfg: RunConfig
    effects: list = field(default_factory=list)
    physics: str = "rft"
    wall_time_s: float = 0.0

    @property
    def sim_time_s(self) -> float:
        return float(self.t[-1] - self.t[0]) if self.t.size else 0.0

    @property
    def n_joints(self) -> int:
        return int(self.joint_angle.shape[1])


# --------------------------------------------------------------------------------------------
# Poses
# --------------------------------------------------------------------------------------------
def _fine_angles(body: Body, joint_angle: np.ndarray) -> np.ndarray:
    phi = np.zeros(joint_angle.shape[:-1] + (body.n_fine - 1,))
    phi[..., body.motor_joint - 1] = joint_angle
    return phi


def segment_poses(body: Body, head_pose: np.ndarray, joint_angle: np.ndarray) -> np.ndarray:
    """Robot-segment centre poses (T, P, 3) from head tip poses (T, 3) and motor angles (T, N)."""
    phi = _fine_angles(body, joint_angle)
    h = head_pose[:, 2:3] + np.concatenate([np.zeros((phi.shape[0], 1)), np.cumsum(phi, axis=1)], 1)
    steps = -body.seg_len * np.stack([np.cos(h), np.sin(h)], axis=-1).transpose(2, 0, 1)
    pts = np.concatenate([np.zeros((2, phi.shape[0], 1)), np.cumsum(steps, axis=2)], axis=2)
    pts = pts + head_pose[:, :2].T[:, :, None]                       # (2, T, M+1)
    first = np.concatenate([[0], body.motor_joint])                  # first fine seg of each piece
    last = np.concatenate([body.motor_joint, [body.n_fine]])         # one past its last
    centre = 0.5 * (pts[:, :, first] + pts[:, :, last])              # pieces are straight
    out = np.empty((phi.shape[0], body.n_pieces, 3))
    out[..., 0] = centre[0]
    out[..., 1] = centre[1]
    out[..., 2] = h[:, first]
    return out


def head_pose_for_start(body: Body, x: float, y: float, heading: float) -> np.ndarray:
    """Head tip pose that puts a straight body's centroid at (x, y) with ``heading``."""
    return np.array([x + 0.5 * body.length * math.cos(heading),
                     y + 0.5 * body.length * math.sin(heading), heading])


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


# --------------------------------------------------------------------------------------------
# Incremental simulator
# --------------------------------------------------------------------------------------------
class Simulator:
    """The RFT simulator as a stepper: feed commands, advance, read samples.

    ``cfg`` run configuration; ``effects`` list of :class:`sim_node.effects.Effect`; ``dt``
    integration step (s); ``body_elements`` RFT elements along the body.
    """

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
        """The commands as the servos see them: delayed by the latency, offsets added."""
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
        (times in (now, t_end]) as a dict of arrays: t, joint_angle, joint_rate, head_pose,
        torque, residual."""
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
                "torque": o_torque, "residual": o_res}

    def state_sample(self) -> dict[str, np.ndarray]:
        """The current state as a one-sample dict (same keys as :meth:`advance`)."""
        return {"t": self.t.copy(), "joint_angle": self.joint[None].copy(),
                "joint_rate": np.zeros((1, self.n_joints)), "head_pose": self.head_pose[None].copy(),
                "torque": np.zeros((1, self.n_joints)), "residual": np.zeros(1)}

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


def held_commands(commands_t: np.ndarray, commands: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The command in force at each time ``t`` (zeros before the first)."""
    idx = np.searchsorted(commands_t, t + 1e-9, side="right") - 1
    out = np.zeros((t.size, commands.shape[1]))
    ok = idx >= 0
    out[ok] = commands[idx[ok]]
    return out


def _check_commands(cfg: RunConfig, commands_t, commands) -> tuple[np.ndarray, np.ndarray]:
    ct = np.asarray(commands_t, dtype=float).reshape(-1)
    cm = np.asarray(commands, dtype=float)
    n = cfg.wave.motors
    if cm.ndim != 2 or cm.shape != (ct.size, n):
        raise UserError(f"commands must be an array K x {n} (K = {ct.size} command times), "
                        f"got shape {cm.shape}")
    if ct.size == 0:
        raise UserError("no commands to simulate")
    if not (np.all(np.isfinite(ct)) and np.all(np.isfinite(cm))):
        raise UserError("commands and their times must be finite numbers")
    if np.any(np.diff(ct) <= 0):
        raise UserError("command times must be strictly increasing")
    return ct, cm


def simulate(cfg: RunConfig, commands_t: Sequence[float] | np.ndarray,
             commands: np.ndarray, effects: Iterable[Effect] | None = None,
             physics: str = "rft", output_dt: float | None = None, t_end: float | None = None,
             dt: float = DEFAULT_DT, body_elements: int = DEFAULT_BODY_ELEMENTS,
             medium: RFTMedium | None = None, **options) -> SimResult:
    """Simulate the robot of ``cfg`` under joint commands and return the sampled run.

    ``commands_t`` (K,) s, ``commands`` (K, N) rad: command k is held from ``commands_t[k]``
    until the next (one per 20 ms frame from the controller). ``effects``: list of
    :class:`sim_node.effects.Effect`. ``physics``: ``"rft"`` (this module) or ``"dem"``
    (:mod:`sim_node.dem`, loaded on demand). ``output_dt``: sample spacing (s), default one
    camera frame (1/camera.fps). ``t_end``: default one frame after the last command.
    ``medium``: RFT coefficients to use instead of ``cfg.medium.preset`` (rft physics only,
    e.g. a drag fit not yet saved as a preset). The body starts straight at ``robot.start``
    at t = 0.
    """
    if physics not in PHYSICS:
        raise UserError(f"physics = {physics!r}: must be one of {', '.join(PHYSICS)}")
    ct, cm = _check_commands(cfg, commands_t, commands)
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
    sim = Simulator(cfg, effects, dt=dt, body_elements=body_elements, medium=medium)
    n_out = int(math.floor(t_end / output_dt + 1e-9))
    out_t = np.arange(1, n_out + 1) * output_dt
    first = sim.state_sample()
    rest = sim.advance(t_end, ct, cm, out_t)
    samples = {k: np.concatenate([first[k], rest[k]]) for k in first}
    return _result(sim, samples, ct, cm, time.perf_counter() - wall0)


def warm_up(cfg: RunConfig) -> None:
    """Compile (or load from cache) the numba kernels with a tiny run, so timings that follow
    measure simulation only."""
    n = cfg.wave.motors
    simulate(cfg, np.array([0.0]), np.full((1, n), 0.01), t_end=0.004, output_dt=0.002)


def _result(sim: Simulator, s: dict, ct: np.ndarray, cm: np.ndarray, wall: float) -> SimResult:
    pose = segment_poses(sim.body, s["head_pose"], s["joint_angle"])
    head, tail = sim.markers(pose)
    return SimResult(
        t=s["t"], joint_cmd=held_commands(ct, cm, s["t"]), joint_angle=s["joint_angle"],
        joint_rate=s["joint_rate"], segment_pose=pose, body_xy=pose[:, :, :2].mean(axis=1),
        heading=pose[:, :, 2].mean(axis=1), head_xy=head, tail_xy=tail, torque=s["torque"],
        residual=s["residual"], cfg=sim.cfg, effects=list(sim.effects), physics="rft",
        wall_time_s=wall)


def _simulate_dem(cfg, ct, cm, effects, output_dt, t_end, **options) -> SimResult:
    """Hook for the DEM medium: ``sim_node.dem.simulate(cfg, commands_t, commands, effects=,
    output_dt=, t_end=, **options) -> SimResult`` (owned by the DEM code), imported lazily."""
    try:
        from . import dem  # noqa: PLC0415 - heavy and optional: only load on request
        dem_simulate = getattr(dem, "simulate")
    except (ImportError, AttributeError) as exc:
        raise UserError("physics 'dem' is not available in this installation "
                        f"(sim_node.dem.simulate could not be loaded: {exc}); use --physics rft"
                        ) from None
    return dem_simulate(cfg, ct, cm, effects=list(effects or []), output_dt=output_dt,
                        t_end=t_end, **options)
