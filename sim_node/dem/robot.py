"""The robot in a DEM bed: bed preparation, segments as moving boxes, coupling to the chain.

Coupling (as in the seed): every ``coupling_steps`` DEM steps the mean force and torque of the
particles on each segment go to the robot's planar multibody chain, which returns the segment
poses and velocities for the next interval. The joints follow the reference servo model
(CONTRACT §6, :func:`sim_node.robot.servo_step`) towards the commands held per 20 ms frame; the
chain's three free coordinates (head position and heading) follow from its momentum::

    d/dt [P_x, P_y, L_z] = [sum F_x, sum F_y, sum (c_k x F_k + T_k)_z]
    [P_x, P_y, L_z] = A(q, beta) qdot + B(q, beta) betadot

(``A`` the locked 3x3 inertia of the chain, ``B`` the coupling to the shape change, both from
the segment masses and the kinematics of :func:`sim_node.simulate.segment_poses`). The body is
held at its depth, level (roll, pitch and depth are not modelled, CONTRACT §6). Motor torques
are those that hold the distal part of the chain against the medium (quasi-static: the
segments' own inertia is left out of the torque).

Frames: the DEM box has its floor at z = 0; the container frame (CONTRACT §2) has the same x, y
and z = 0 at the levelled sand surface.
"""
from __future__ import annotations

import hashlib
import logging
import math
import time
from pathlib import Path

import numpy as np

from sandswim_core.config import RunConfig
from sandswim_core.errors import UserError

from .bed import LATTICE_JITTER, LATTICE_SPACING
from .engine import Body, DemSystem
from .params import DemParams

log = logging.getLogger(__name__)

#: DEM steps per chain update (2e-4 s at dt = 1e-5 s; the chain's contact period is ~7 ms).
DEFAULT_COUPLING_STEPS = 20
#: Packing fraction of the 6.4 mm lattice the pour starts from, and of the settled bed (approx.).
_LATTICE_PHI = math.pi / 6 * (0.00587 / LATTICE_SPACING) ** 3
_SETTLED_PHI = 0.60


# --------------------------------------------------------------------------------------------
# Bed preparation
# --------------------------------------------------------------------------------------------
def pour_bed(box: tuple[float, float], depth: float, params: DemParams | None = None,
             seed: int = 0) -> DemSystem:
    """Spheres on the 6.4 mm lattice (CONTRACT §9 recipe) filling ``box`` (x, y m), enough of
    them for a settled bed about ``depth`` (m) deep, released from rest (not yet settled)."""
    p = (params or DemParams()).replace(container=tuple(box))
    a = LATTICE_SPACING
    nx = max(1, int((box[0] - a / 2) // a))
    ny = max(1, int((box[1] - a / 2) // a))
    nz = int(math.ceil(depth * _SETTLED_PHI / _LATTICE_PHI / a)) + 2
    g = np.stack(np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij"), -1).reshape(-1, 3)
    x = g * a + a / 2
    rng = np.random.default_rng(seed)
    x[:, :2] += rng.uniform(-LATTICE_JITTER, LATTICE_JITTER, (len(x), 2))
    ratios = np.asarray(p.size_ratios)
    rad = 0.5 * p.diameter * ratios[g.sum(1) % len(ratios)]
    return DemSystem(x, rad, p)


def level(system: DemSystem, height: float) -> int:
    """Scrape the bed flat: remove spheres whose centre is above ``height`` (m). Returns how many."""
    keep = system.x[:, 2] <= height
    removed = int((~keep).sum())
    _keep_particles(system, keep)
    return removed


def _keep_particles(system: DemSystem, keep: np.ndarray) -> None:
    """Remove particles (in the current order) where ``keep`` is False; rebuild the lists."""
    for name in ("x", "v", "w", "rad", "inv_m", "inv_i", "ids", "whist", "bhist"):
        setattr(system, name, np.ascontiguousarray(getattr(system, name)[keep]))
    n = len(system.x)
    system.ids = np.arange(n, dtype=np.int64)[np.argsort(np.argsort(system.ids))]
    system._clear_lists()
    system._resize_particle_buffers()
    system.rebuild()


def settle(system: DemSystem, steps: int, progress: bool = False, desc: str = "settle") -> None:
    system.run(steps, progress=progress, desc=desc)


# --------------------------------------------------------------------------------------------
# The robot
# --------------------------------------------------------------------------------------------
def _rot_z(h: float) -> np.ndarray:
    c, s = math.cos(h), math.sin(h)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class DemRobot:
    """The robot's segments as boxes in ``system``, driven by the servo model and the chain.

    ``cfg`` run configuration (geometry, servo); ``surface_z`` the levelled surface height in
    the DEM box (m); ``start`` (x, y, heading) of the body centroid (default ``robot.start``).
    """

    def __init__(self, cfg: RunConfig, system: DemSystem, surface_z: float,
                 start: tuple[float, float, float] | None = None,
                 coupling_steps: int = DEFAULT_COUPLING_STEPS, attach_to: int | None = None):
        from sim_node.robot import body_from_config, head_pose_for_start

        self.cfg = cfg
        self.system = system
        self.chain = body_from_config(cfg)
        r = cfg.robot
        self.n_seg = self.chain.n_pieces
        self.n_joints = self.chain.n_motors
        self.seg_len = r.length / self.n_seg
        self.seg_mass = np.full(self.n_seg, r.mass / self.n_seg)
        self.seg_inertia = self.seg_mass * (self.seg_len ** 2 + r.width ** 2) / 12.0
        self.surface_z = float(surface_z)
        #: segment centre height (m, DEM frame): top of the robot ``robot.depth`` below the surface
        self.z = self.surface_z - r.depth - 0.5 * r.height
        sx, sy, sh = start if start is not None else (r.start.x, r.start.y, r.start.heading)
        self.q = head_pose_for_start(self.chain, sx, sy, sh)  # head tip (x, y, heading)
        self.beta = np.zeros(self.n_joints)
        self.qdot = np.zeros(3)
        self.betadot = np.zeros(self.n_joints)
        self.coupling_steps = int(coupling_steps)
        self.t = 0.0
        poses = self.poses()
        if attach_to is None:
            bodies = [Body("box", (self.seg_len, r.width, r.height), centre=(px, py, self.z),
                           rot=_rot_z(h), name=f"S{k + 1}") for k, (px, py, h) in enumerate(poses)]
            self.first_body = len(system.bodies)
            system.set_bodies(list(system.bodies) + bodies + self._joint_bodies(poses))
        else:  # the segments are already in the (reloaded) system
            self.first_body = int(attach_to)
            have = len(system.bodies) - self.first_body
            if have == self.n_seg:
                # a bed saved before the joints were modelled: add them (in a straight robot
                # they lie inside the two boxes they join, so they touch no sphere)
                saved_beta = getattr(system, "extra", {}).get("robot_beta", self.beta)
                if np.abs(np.asarray(saved_beta, float)).max(initial=0.0) > 1e-9:
                    raise UserError("this DEM state has no joint bodies and a bent robot: "
                                    "start the swim again from its bed")
                system.set_bodies(list(system.bodies) + self._joint_bodies(poses))
        self.first_joint = self.first_body + self.n_seg
        self.momentum = self._momentum_matrices()[0] @ self.qdot
        self.last_wrench = np.zeros((self.n_seg, 3))

    def _joint_bodies(self, poses) -> list[Body]:
        """Vertical cylinders (diameter = body width, full height) on the joint axes. They fill
        the wedge that opens between two box ends on the outside of a bent joint, so that the
        body outline stays closed (the real robot is one sleeve); without them spheres enter
        the wedge and are crushed out at high speed when the joint straightens."""
        r = self.cfg.robot
        return [Body("cylinder", (0.5 * r.width, r.height), centre=(*self._joint_xy(poses, j), self.z),
                     name=f"J{j + 1}") for j in range(self.n_joints)]

    def _joint_xy(self, poses, j: int) -> tuple[float, float]:
        """Joint j+1 (0-based j): the tail-side end of segment j."""
        h = poses[j, 2]
        return (poses[j, 0] - 0.5 * self.seg_len * math.cos(h),
                poses[j, 1] - 0.5 * self.seg_len * math.sin(h))

    # ---------------------------------------------------------------- kinematics
    def poses(self, q=None, beta=None) -> np.ndarray:
        """Segment centre poses (n_seg, 3): x, y (m) and heading (rad)."""
        from sim_node.robot import segment_poses
        q = self.q if q is None else q
        beta = self.beta if beta is None else beta
        return segment_poses(self.chain, np.asarray(q, float)[None], np.asarray(beta, float)[None])[0]

    def _jacobians(self) -> tuple[np.ndarray, np.ndarray]:
        """d(pose_k)/dq (n_seg, 3, 3) and d(pose_k)/dbeta (n_seg, 3, N) by central differences."""
        eps = 1e-6
        jq = np.empty((self.n_seg, 3, 3))
        jb = np.empty((self.n_seg, 3, self.n_joints))
        for a in range(3):
            dq = np.zeros(3)
            dq[a] = eps
            jq[:, :, a] = (self.poses(self.q + dq) - self.poses(self.q - dq)) / (2 * eps)
        for j in range(self.n_joints):
            db = np.zeros(self.n_joints)
            db[j] = eps
            jb[:, :, j] = (self.poses(beta=self.beta + db) - self.poses(beta=self.beta - db)) / (2 * eps)
        return jq, jb

    def _momentum_matrices(self, jq=None, jb=None) -> tuple[np.ndarray, np.ndarray]:
        """A (3x3), B (3xN): [P_x, P_y, L_z] = A qdot + B betadot (about the world origin)."""
        if jq is None:
            jq, jb = self._jacobians()
        pose = self.poses()
        m = self.seg_mass[:, None]
        i = self.seg_inertia[:, None]

        def rows(j):
            px = (m * j[:, 0, :]).sum(0)
            py = (m * j[:, 1, :]).sum(0)
            lz = (m * (pose[:, 0:1] * j[:, 1, :] - pose[:, 1:2] * j[:, 0, :]) + i * j[:, 2, :]).sum(0)
            return np.stack([px, py, lz])

        return rows(jq), rows(jb)

    def _segment_velocities(self, jq, jb) -> np.ndarray:
        """(n_seg, 3): vx, vy (m/s), heading rate (rad/s) of each segment centre."""
        return jq @ self.qdot + jb @ self.betadot

    def _push_bodies(self, jq=None, jb=None) -> None:
        """Give the DEM bodies the chain's current poses and velocities."""
        poses = self.poses()
        if jq is None:
            jq, jb = self._jacobians()
        vel = self._segment_velocities(jq, jb)
        s = self.system
        for k in range(self.n_seg):
            b = self.first_body + k
            s.bcen[b] = (poses[k, 0], poses[k, 1], self.z)
            s.brot[b] = _rot_z(poses[k, 2])
            s.bvel[b] = (vel[k, 0], vel[k, 1], 0.0)
            s.bomega[b] = (0.0, 0.0, vel[k, 2])
        for j in range(self.n_joints):
            b = self.first_joint + j
            px, py = self._joint_xy(poses, j)
            # the joint axis moves with segment j (rigid link): v = v_j + w_j x (p - c_j)
            om = vel[j, 2]
            s.bcen[b] = (px, py, self.z)
            s.bvel[b] = (vel[j, 0] - om * (py - poses[j, 1]), vel[j, 1] + om * (px - poses[j, 0]), 0.0)
            # half of its surface belongs to each segment: turn at their mean rate
            s.bomega[b] = (0.0, 0.0, 0.5 * (vel[j, 2] + vel[j + 1, 2]))

    # ---------------------------------------------------------------- coupling
    def segment_wrench(self) -> np.ndarray:
        """Mean planar wrench (n_seg, 3) of the particles on each segment over the last interval:
        F_x, F_y (N) and T_z (N m) about the segment centre."""
        s = self.system
        steps = max(self._steps_in_interval, 1)
        b0, b1 = self.first_body, self.first_body + self.n_seg
        out = s.bforce_sum[b0:b1][:, [0, 1, 5]] / steps
        # each joint cylinder's wrench (about the joint axis) is shared by the two segments it
        # joins, half each, moved to the segment centres (total force and moment unchanged)
        poses = self.poses()
        for j in range(self.n_joints):
            fx, fy, tz = s.bforce_sum[self.first_joint + j][[0, 1, 5]] / steps * 0.5
            px, py = self._joint_xy(poses, j)
            for k in (j, j + 1):
                out[k, 0] += fx
                out[k, 1] += fy
                out[k, 2] += tz + (px - poses[k, 0]) * fy - (py - poses[k, 1]) * fx
        return out

    def joint_torques(self, wrench: np.ndarray) -> np.ndarray:
        """Motor torques (N m, counter-clockwise positive, on the distal part) that hold the distal
        chain against the medium's wrench (quasi-static)."""
        pose = self.poses()
        out = np.zeros(self.n_joints)
        for j in range(self.n_joints):
            h = pose[j, 2]
            # joint j+1 is the tail-side end of segment j (the chain runs along -heading)
            px = pose[j, 0] - 0.5 * self.seg_len * math.cos(h)
            py = pose[j, 1] - 0.5 * self.seg_len * math.sin(h)
            d = pose[j + 1:, :2] - (px, py)
            f = wrench[j + 1:]
            moment = (d[:, 0] * f[:, 1] - d[:, 1] * f[:, 0] + f[:, 2]).sum()
            out[j] = -moment
        return out

    def step(self, target: np.ndarray) -> None:
        """One coupling interval towards joint targets ``target`` (rad) held constant."""
        from sim_node.robot import servo_step

        s = self.system
        dt = s.params.dt * self.coupling_steps
        srv = self.cfg.servo
        new_beta = np.array([servo_step(float(b), float(tg), dt, srv.time_constant, srv.max_speed)
                             for b, tg in zip(self.beta, target)])
        self.betadot = (new_beta - self.beta) / dt
        # the medium's impulse on the chain over the interval just finished
        wrench = self.last_wrench
        pose = self.poses()
        fx, fy = wrench[:, 0].sum(), wrench[:, 1].sum()
        lz = (pose[:, 0] * wrench[:, 1] - pose[:, 1] * wrench[:, 0] + wrench[:, 2]).sum()
        self.momentum = self.momentum + dt * np.array([fx, fy, lz])
        # predictor with the matrices of the current configuration (kept from the last interval),
        # then solve for qdot at the new configuration (one Jacobian evaluation per interval)
        if self._ab is None:
            self._ab = self._momentum_matrices()
        a, b = self._ab
        self.qdot = np.linalg.solve(a, self.momentum - b @ self.betadot)
        self.q = self.q + self.qdot * dt
        self.beta = new_beta
        jq, jb = self._jacobians()
        self._ab = a, b = self._momentum_matrices(jq, jb)
        self.qdot = np.linalg.solve(a, self.momentum - b @ self.betadot)
        self._push_bodies(jq, jb)
        s.bforce_sum[:] = 0.0
        s.run(self.coupling_steps)
        self._steps_in_interval = self.coupling_steps
        self.last_wrench = self.segment_wrench()
        self.t += dt

    _steps_in_interval = 0
    _ab = None

    # ---------------------------------------------------------------- checkpoints
    def state(self) -> dict:
        """Chain state for a checkpoint (arrays; restore with :meth:`restore`)."""
        return {"robot_q": self.q, "robot_beta": self.beta, "robot_qdot": self.qdot,
                "robot_betadot": self.betadot, "robot_momentum": self.momentum,
                "robot_t": self.t, "robot_wrench": self.last_wrench,
                "robot_first_body": self.first_body, "robot_surface_z": self.surface_z}

    def restore(self, d: dict) -> None:
        self.q = np.array(d["robot_q"], float)
        self.beta = np.array(d["robot_beta"], float)
        self.qdot = np.array(d["robot_qdot"], float)
        self.betadot = np.array(d["robot_betadot"], float)
        self.momentum = np.array(d["robot_momentum"], float)
        self.t = float(d["robot_t"])
        self.last_wrench = np.array(d["robot_wrench"], float)
        self._steps_in_interval = self.coupling_steps


def carve_robot(system: DemSystem, robot: DemRobot) -> int:
    """Remove the spheres that overlap the robot's segments (it is placed into a settled bed).
    Returns how many were removed."""
    return carve_bodies(system, range(robot.first_body, robot.first_body + robot.n_seg))


def carve_bodies(system: DemSystem, bodies) -> int:
    """Remove the spheres that overlap the given box bodies (indices). Returns how many."""
    keep = np.ones(system.n, bool)
    for b in bodies:
        d = _box_distance(system.x, system.bhalf[b], system.brot[b], system.bcen[b])
        keep &= d > system.rad
    removed = int((~keep).sum())
    _keep_particles(system, keep)
    return removed


def _box_distance(x: np.ndarray, half: np.ndarray, rot: np.ndarray, cen: np.ndarray) -> np.ndarray:
    """Distance (m) from points ``x`` (M, 3) to a box (0 inside)."""
    local = (x - cen) @ rot
    q = np.clip(local, -half, half)
    return np.linalg.norm(local - q, axis=1)
