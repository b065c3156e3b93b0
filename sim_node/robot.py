"""The simulated robot, independent of the medium it swims in: the bottom of sim_node.

* the chain (:class:`Body`, :func:`body_from_config`): rigid segments S1 (head) .. S_{N+1}
  (tail) of equal length joined by N servo joints, from the run configuration
  (``sandswim_core.config.RunConfig``). The physics may use a *finer* chain than the robot has
  segments: with ``sim: {fine_segments: 49}`` in the run configuration the body is simulated as
  the seed's 49-segment chain, of which only the joints nearest the robot's joint positions are
  driven (every 49/(N+1)-th one for the 7-segment robot) and the rest are locked straight. The
  outputs are always reported per robot segment and per motor, so callers never see the
  difference;
* its poses (:func:`segment_poses`, :func:`head_pose_for_start`);
* the servo law (:func:`servo_step`, CONTRACT §6) and the command hold (:func:`held_commands`:
  each command acts from its time until the next, one per 20 ms frame);
* :class:`SimResult`, what every physics backend (RFT: :mod:`sim_node.rft`, DEM:
  :mod:`sim_node.dem`) returns.

Lengths in m, angles in rad, times in s.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from sandswim_core.config import RunConfig
from sandswim_core.errors import ConfigError, UserError

#: Quadrature points along the whole body (Gauss-Legendre, split evenly over the fine segments,
#: at least 3 per segment): eta changes by < 0.1 % when they are doubled (tests check this).
DEFAULT_BODY_ELEMENTS = 28
#: The seed's simulated body: 49 segments (Fig. 3).
SEED_FINE_SEGMENTS = 49


@dataclass(frozen=True)
class Body:
    """The chain the physics integrates.

    ``seg_len`` (M,) fine-segment lengths (m), head first; ``motor_joint`` (N,) the fine joint
    (1-based, between fine segments j and j+1) each motor drives; ``piece_of`` (M,) which robot
    segment (0-based) each fine segment belongs to; ``gl_s``, ``gl_w`` the quadrature nodes
    and weights on every segment, as fractions of its length from the proximal end.
    """

    seg_len: np.ndarray
    motor_joint: np.ndarray
    piece_of: np.ndarray
    gl_s: np.ndarray
    gl_w: np.ndarray
    n_pieces: int

    @property
    def n_fine(self) -> int:
        return int(self.seg_len.size)

    @property
    def n_motors(self) -> int:
        return int(self.motor_joint.size)

    @property
    def length(self) -> float:
        return float(self.seg_len.sum())


def quadrature(n_fine: int, total: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Legendre nodes and weights on [0, 1] with ~``total / n_fine`` points (>= 3)."""
    k = max(3, int(math.ceil(total / n_fine)))
    x, w = np.polynomial.legendre.leggauss(k)
    return 0.5 * (x + 1.0), 0.5 * w


def body_from_config(cfg: RunConfig, body_elements: int = DEFAULT_BODY_ELEMENTS) -> Body:
    """The chain of ``cfg``: equal segments, or the fine seed body if ``sim.fine_segments`` is set."""
    pieces = cfg.robot.segments
    sim = cfg.extra.get("sim") or {}
    if not isinstance(sim, dict):
        raise ConfigError(f"sim = {sim!r}: must be a mapping (e.g. sim: {{fine_segments: 49}})")
    fine = sim.get("fine_segments", pieces)
    if isinstance(fine, bool) or not isinstance(fine, int) or not pieces <= fine <= 400:
        raise ConfigError(f"sim.fine_segments = {fine!r}: must be an integer in "
                          f"[robot.segments = {pieces}, 400]")
    if not isinstance(body_elements, int) or body_elements < 8:
        raise ConfigError(f"body_elements = {body_elements!r}: must be an integer >= 8")
    seg_len = np.full(fine, cfg.robot.length / fine)
    # Robot joint k (1..N) sits at k/pieces of the body: drive the fine joint nearest to it.
    motor_joint = np.array([int(round(k * fine / pieces)) for k in range(1, pieces)], dtype=np.int64)
    if len(set(motor_joint.tolist())) != motor_joint.size or motor_joint.min() < 1 \
            or motor_joint.max() > fine - 1:
        raise ConfigError(f"sim.fine_segments = {fine}: too few to place {pieces - 1} motors")
    piece_of = np.searchsorted(motor_joint, np.arange(fine), side="right").astype(np.int64)
    gl_s, gl_w = quadrature(fine, body_elements)
    return Body(seg_len, motor_joint, piece_of, gl_s, gl_w, pieces)


def seed_body_config(cfg: RunConfig, fine_segments: int = SEED_FINE_SEGMENTS) -> RunConfig:
    """``cfg`` simulated on the seed's fine 49-segment body (the robot's motors driven, the rest locked)."""
    sim = dict(cfg.extra.get("sim") or {})
    sim["fine_segments"] = fine_segments
    return cfg.with_changes(sim=sim)


@dataclass
class SimResult:
    """A simulated run, sampled at ``t`` (T,) s.

    ``joint_cmd`` (T, N) commands as sent (before any effect), ``joint_angle`` (T, N) simulated
    joint angles, ``joint_rate`` (T, N) rad/s, ``segment_pose`` (T, N+1, 3) x, y (m) and heading
    (rad) of each robot segment centre (ground truth), ``body_xy`` (T, 2) centroid of the segment
    centres, ``heading`` (T,) mean segment heading, ``head_xy`` / ``tail_xy`` (T, 2) the mast
    markers' ground points as the camera measures them (S1 and S_{N+1} centres; the
    measurement-stage effects such as ``camera_scale`` apply here only), ``torque`` (T, N) motor torques (N m; the torque motor j exerts on the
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
# Poses, servo law, command hold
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


@njit(cache=True)
def servo_step(s, target, dt, tau, vmax):
    """Exact step of the reference servo (CONTRACT §6): ds/dt = clamp((target-s)/tau, +-vmax)."""
    err = target - s
    a = abs(err)
    sg = 1.0 if err >= 0.0 else -1.0
    if tau <= 0.0:
        return s + sg * min(a, vmax * dt)
    knee = vmax * tau
    if a > knee:
        t1 = (a - knee) / vmax            # time spent at the speed limit
        if t1 >= dt:
            return s + sg * vmax * dt
        s = s + sg * (a - knee)
        return s + sg * knee * (1.0 - math.exp(-(dt - t1) / tau))
    return s + err * (1.0 - math.exp(-dt / tau))


def held_commands(commands_t: np.ndarray, commands: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The command in force at each time ``t`` (zeros before the first)."""
    idx = np.searchsorted(commands_t, t + 1e-9, side="right") - 1
    out = np.zeros((t.size, commands.shape[1]))
    ok = idx >= 0
    out[ok] = commands[idx[ok]]
    return out


def check_commands(cfg: RunConfig, commands_t, commands) -> tuple[np.ndarray, np.ndarray]:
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
