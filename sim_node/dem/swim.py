"""``simulate(cfg, commands_t, commands, ...)`` with DEM physics: the robot swimming in a bed.

Called lazily by :func:`sim_node.simulate.simulate` (``physics="dem"``) and returns the same
:class:`sim_node.simulate.SimResult`. The bed is prepared once (pour, settle, level, place the
robot, settle again) and saved as .npz; long runs write a checkpoint every
``checkpoint_every`` seconds of simulated time and resume from it when started again with the
same arguments.

Reduced-size default bed (2 cores finish a swim in about an hour, see docs/dem.md): 0.80 x 0.25 m,
0.12 m deep. The full seed-sized bed is ``bed_box=(1.10, 0.36)`` with ``bed_depth=0.14``.
"""
from __future__ import annotations

import hashlib
import json
import logging
import math
import time
from pathlib import Path

import numpy as np

from sandswim_core.config import RunConfig
from sandswim_core.errors import UserError

from .engine import DemSystem
from .params import DemParams
from .robot import DEFAULT_COUPLING_STEPS, DemRobot, carve_robot, level, pour_bed

log = logging.getLogger(__name__)

REDUCED_BOX = (0.80, 0.25)   # m
REDUCED_DEPTH = 0.12         # m, settled bed depth (robot bottom at 9.4 cm)
POUR_STEPS = 30000           # 0.3 s: the lattice falls and settles
RESETTLE_STEPS = 5000        # after levelling and after placing the robot


def default_start(box, cfg: RunConfig) -> tuple[float, float, float]:
    """Body centroid start in a bed of ``box`` (m): robot.start if the body fits there with a
    tail margin, else a quarter body length from the -x wall; centred across."""
    half = 0.5 * cfg.robot.length
    x = cfg.robot.start.x if cfg.robot.start.x - half > 0.03 and cfg.robot.start.x + half < box[0] else half + 0.05
    return (x, 0.5 * box[1], 0.0)


def prepare_robot_bed(cfg: RunConfig, box=REDUCED_BOX, depth: float = REDUCED_DEPTH,
                      params: DemParams | None = None, seed: int = 0, progress: bool = True,
                      pour_steps: int = POUR_STEPS, resettle_steps: int = RESETTLE_STEPS,
                      out: str | Path | None = None):
    """Pour and settle a bed, level it at ``depth``, place the straight robot at
    ``robot.depth`` below the surface, settle again. Returns (system, robot); saves to ``out``."""
    system = pour_bed(box, depth, params, seed=seed)
    log.info("poured %d spheres in a %.2f x %.2f m box", system.n, *box)
    system.run(pour_steps, progress=progress, desc="pour")
    removed = level(system, depth)
    log.info("levelled at %.3f m (removed %d spheres)", depth, removed)
    system.run(resettle_steps, progress=progress, desc="settle")
    surface = system.surface_height(0.9)
    robot = DemRobot(cfg, system, surface, start=default_start(box, cfg))
    removed = carve_robot(system, robot)
    log.info("placed the robot (top %.3f m below the surface at %.3f m), removed %d spheres",
             cfg.robot.depth, surface, removed)
    system.run(resettle_steps, progress=progress, desc="settle robot")
    if out is not None:
        system.save(out, **robot.state())
    return system, robot


def load_robot_bed(cfg: RunConfig, path: str | Path,
                   coupling_steps: int = DEFAULT_COUPLING_STEPS) -> tuple[DemSystem, DemRobot]:
    """Reload a bed saved by :func:`prepare_robot_bed` (or a checkpoint)."""
    system = DemSystem.load(path)
    extra = system.extra
    if "robot_q" not in extra:
        raise UserError(f"{path}: a DEM bed without a robot (prepare it with prepare_robot_bed)")
    robot = DemRobot(cfg, system, float(extra["robot_surface_z"]),
                     coupling_steps=coupling_steps, attach_to=int(extra["robot_first_body"]))
    robot.restore(extra)
    return system, robot


#: Bumped when the robot's DEM model changes, so that older checkpoints are not resumed
#: (2: joint cylinders).
MODEL_VERSION = 2


#: Contact constants a run may change on a prepared bed (``dem: {params: {mu_pb: 0.4}}`` in
#: the run config), for sensitivity runs. A bed settled under another ``k`` has other overlaps:
#: for a different stiffness, prepare a bed with it.
CONTACT_OVERRIDES = ("k", "G_n", "mu_pp", "mu_pb", "mu_pw", "kt_ratio", "Gt_ratio", "mu_r",
                     "slip_v0", "roll_w0", "tangential", "rolling")
#: the contact-law choices among them (names, not numbers; CONTRACT §9)
LAW_CHOICES = ("tangential", "rolling")


def contact_overrides(dem_cfg: dict) -> dict[str, float | str]:
    """The ``params`` of the run config's ``dem`` section, checked: names, numbers, law names,
    ranges and the time step's stability under them (UserError names the key), before any bed
    is loaded."""
    raw = dem_cfg.get("params") or {}
    if not isinstance(raw, dict):
        raise UserError(f"dem.params = {raw!r}: must be a mapping such as {{mu_pb: 0.4}}")
    out = {}
    for key, value in raw.items():
        if key not in CONTACT_OVERRIDES:
            raise UserError(f"dem.params.{key}: not a contact parameter a run can change "
                            f"(one of {', '.join(CONTACT_OVERRIDES)})")
        if key in LAW_CHOICES:
            out[key] = str(value)
            continue
        try:
            out[key] = float(value)
        except (TypeError, ValueError):
            raise UserError(f"dem.params.{key} = {value!r}: must be a number") from None
    DemParams().replace(**out).check_time_step()  # ranges, law names, stable time step
    return out


def parse_overrides(items) -> dict[str, float]:
    """``["mu_pb=0.5", ...]`` (command-line NAME=VALUE items) as checked contact overrides."""
    raw = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep:
            raise UserError(f"{item!r}: expected NAME=VALUE, e.g. mu_pb=0.5")
        raw[name.strip()] = value.strip()
    return contact_overrides({"params": raw})


def _run_key(cfg: RunConfig, ct, cm, output_dt, t_end, coupling_steps, bed) -> str:
    h = hashlib.sha256()
    h.update(f"dem-robot-{MODEL_VERSION}".encode())
    h.update(cfg.to_yaml().encode())
    h.update(np.ascontiguousarray(ct).tobytes())
    h.update(np.ascontiguousarray(cm).tobytes())
    h.update(json.dumps([output_dt, t_end, coupling_steps, str(bed)]).encode())
    return h.hexdigest()[:16]


def simulate(cfg: RunConfig, commands_t, commands, effects=(), output_dt: float = 0.01,
             t_end: float | None = None, bed: str | Path | None = None,
             bed_box=REDUCED_BOX, bed_depth: float = REDUCED_DEPTH,
             params: DemParams | None = None, coupling_steps: int = DEFAULT_COUPLING_STEPS,
             checkpoint: str | Path | None = None, checkpoint_every: float = 0.1,
             progress: bool = True, seed: int = 0):
    """Simulate the robot of ``cfg`` swimming in a DEM bed under joint ``commands`` (K, N) rad
    held from ``commands_t`` (K,) s; returns :class:`sim_node.simulate.SimResult`.

    ``bed``: a prepared bed .npz (made and saved there if it does not exist yet);
    ``checkpoint``: .npz written every ``checkpoint_every`` s of simulated time and resumed
    from if present and made by the same run. Torques in the result are quasi-static motor
    torques (N m); ``residual`` is zero (no force balance is solved in DEM).
    """
    from sim_node.robot import SimResult, held_commands

    if effects:
        raise UserError("effects are not modelled with physics 'dem' (use physics 'rft' for "
                        f"{', '.join(getattr(e, 'name', str(e)) for e in effects)})")
    dem_cfg = cfg.extra.get("dem") or {}
    overrides = contact_overrides(dem_cfg)
    if bed is None:
        bed = cfg.medium.extra.get("bed") or dem_cfg.get("bed")
    prepare = bool(dem_cfg.get("prepare", False))
    if (bed is None or not Path(bed).is_file()) and not prepare:
        raise UserError(
            "physics 'dem' needs a prepared bed (pouring one takes hours on 2 cores): make it with "
            "`python -m sim_node.dem.prepare --config RUN.yaml --out bed.npz` and set "
            "`medium: {model: dem, preset: dem-plastic-6mm, bed: bed.npz}` in the run config "
            "(or `dem: {prepare: true}` to pour it inside this run)")
    ct = np.asarray(commands_t, float)
    cm = np.asarray(commands, float)
    if t_end is None:
        t_end = float(ct[-1]) + 0.02
    wall0 = time.perf_counter()
    key = _run_key(cfg, ct, cm, output_dt, t_end, coupling_steps, bed)
    resumed = None
    if checkpoint is not None and Path(checkpoint).is_file():
        system, robot = load_robot_bed(cfg, checkpoint, coupling_steps)
        if str(system.extra.get("run_key", "")) == key:
            resumed = system.extra
            log.info("resuming from %s at t = %.3f s", checkpoint, robot.t)
    if resumed is None:
        if bed is not None and Path(bed).is_file():
            system, robot = load_robot_bed(cfg, bed, coupling_steps)
        else:
            system, robot = prepare_robot_bed(cfg, bed_box, bed_depth, params, seed=seed,
                                              progress=progress, out=bed)
            robot.coupling_steps = coupling_steps
        robot.t = 0.0
    if overrides:
        system.params = system.params.replace(**overrides)
        log.info("contact parameters for this run: %s",
                 ", ".join(f"{k} = {v:g}" for k, v in overrides.items()))
    interval = system.params.dt * coupling_steps
    n_intervals = int(math.ceil(t_end / interval - 1e-9))
    out_every = max(1, int(round(output_dt / interval)))
    ck_every = max(1, int(round(checkpoint_every / interval)))
    fields = ("t", "joint_cmd", "joint_angle", "joint_rate", "segment_pose", "torque")
    rec = {k: [] for k in fields}
    if resumed is not None:
        for k in fields:
            rec[k] = list(resumed[f"rec_{k}"])
    start = int(round(robot.t / interval))

    def sample(target):
        pose = robot.poses()
        pose = pose.copy()
        rec["t"].append(robot.t)
        rec["joint_cmd"].append(np.asarray(target, float))
        rec["joint_angle"].append(robot.beta.copy())
        rec["joint_rate"].append(robot.betadot.copy())
        rec["segment_pose"].append(pose)
        rec["torque"].append(robot.joint_torques(robot.last_wrench))

    if start == 0 and not rec["t"]:
        sample(held_commands(ct, cm, np.array([0.0]))[0])
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=n_intervals, initial=start, desc="DEM swim", unit="interval")
    for k in range(start, n_intervals):
        target = held_commands(ct, cm, np.array([robot.t]))[0]
        robot.step(target)
        if (k + 1) % out_every == 0:
            sample(target)
        if checkpoint is not None and (k + 1) % ck_every == 0:
            tmp = Path(str(checkpoint) + ".tmp.npz")
            system.save(tmp, run_key=key, **robot.state(),
                        **{f"rec_{f}": np.asarray(rec[f]) for f in fields})
            tmp.replace(checkpoint)
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    arr = {k: np.asarray(v, float) for k, v in rec.items()}
    pose = arr["segment_pose"]
    return SimResult(
        t=arr["t"], joint_cmd=arr["joint_cmd"], joint_angle=arr["joint_angle"],
        joint_rate=arr["joint_rate"], segment_pose=pose, body_xy=pose[:, :, :2].mean(axis=1),
        heading=pose[:, :, 2].mean(axis=1), head_xy=pose[:, 0, :2], tail_xy=pose[:, -1, :2],
        torque=arr["torque"], residual=np.zeros(len(arr["t"])), cfg=cfg, effects=[],
        physics="dem", wall_time_s=time.perf_counter() - wall0)
