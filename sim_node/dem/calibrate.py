"""Impact test: drop a ball into the bed, record its acceleration, fit k and G_n to a measurement.

The seed validated its DEM with an aluminium ball (6.35 cm, 385 g) hitting the bed at 0.5-3 m/s
and fitted the contact law to the acceleration trace at 1.4 m/s (its Fig. 2). Here the ball is a
free rigid sphere (``Body("sphere", free=True)``) released just above the settled surface with
the impact speed; its acceleration (m/s^2, upward positive, gravity excluded: what an
accelerometer on the ball reads) is sampled every step.

The fit minimises the mean squared difference between simulated and measured traces over
(log k, log G_n): a coarse 3x3 grid around the starting values, then Nelder-Mead.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sandswim_core.errors import UserError

from .engine import Body, DemSystem
from .params import DemParams

BALL_DIAMETER = 0.0635   # m
BALL_MASS = 0.385        # kg


class MeasuredTraceError(UserError):
    """A measured acceleration file is missing, malformed or too short."""


def read_trace(path) -> tuple[np.ndarray, np.ndarray]:
    """A CSV with columns ``t`` (s, from first contact) and ``accel`` (m/s^2, upward positive);
    a header line is allowed."""
    try:
        data = np.genfromtxt(path, delimiter=",", names=True)
    except OSError as exc:
        raise MeasuredTraceError(f"{path}: cannot read ({exc})") from None
    names = data.dtype.names or ()
    if data.size < 5 or "t" not in names or "accel" not in names:
        raise MeasuredTraceError(f"{path}: need a header 't,accel' and at least 5 rows "
                                 f"(got columns {names} and {data.size} rows)")
    t, a = np.asarray(data["t"], float), np.asarray(data["accel"], float)
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(a)) and np.all(np.diff(t) > 0)):
        raise MeasuredTraceError(f"{path}: times must increase and all values be finite numbers")
    return t, a


def impact_trace(bed: DemSystem, speed: float, params: DemParams | None = None,
                 duration: float = 0.03, ball_diameter: float = BALL_DIAMETER,
                 ball_mass: float = BALL_MASS, resettle_steps: int = 300):
    """Simulate one impact at ``speed`` (m/s) into a copy of settled ``bed`` (with ``params``
    if given: e.g. trial k and G_n). Returns (t from contact (s), ball acceleration (m/s^2))."""
    p = params or bed.params
    p.check_time_step(v_impact=max(3.0, speed))
    s = DemSystem(bed.positions_by_id(), _radii_by_id(bed), p, threads=bed.threads)
    s.run(resettle_steps)  # let the bed adjust to the trial stiffness
    surface = s.surface_height(0.95)
    lx, ly = p.container
    r_ball = 0.5 * ball_diameter
    gap = 0.2 * p.diameter
    ball = Body("sphere", [r_ball], centre=(lx / 2, ly / 2, surface + r_ball + gap),
                velocity=(0, 0, -speed), free=True, mass=ball_mass, name="ball")
    s.set_bodies([ball])
    pre = int(math.ceil(gap / speed / p.dt))
    steps = pre + int(math.ceil(duration / p.dt))
    trace = np.zeros((steps, 1, 6))
    s.run(steps, trace=trace)
    accel = trace[:, 0, 2] / ball_mass  # contact force only = accelerometer reading
    touching = np.nonzero(np.abs(accel) > 1e-9)[0]
    first = int(touching[0]) if touching.size else pre
    t = (np.arange(steps) - first) * p.dt
    keep = t >= 0
    return t[keep], accel[keep]


def _radii_by_id(s: DemSystem) -> np.ndarray:
    out = np.empty_like(s.rad)
    out[s.ids] = s.rad
    return out


@dataclass
class ImpactFit:
    k: float
    G_n: float
    rms_error: float       # m/s^2
    evaluations: int


def fit_impact(bed: DemSystem, t_meas: np.ndarray, a_meas: np.ndarray, speed: float,
               start: DemParams | None = None, max_evaluations: int = 25,
               progress: bool = False, ball_diameter: float = BALL_DIAMETER,
               ball_mass: float = BALL_MASS) -> ImpactFit:
    """Fit k (N/m^1.5) and G_n (kg/(s m^0.5)) to a measured impact trace (t s, accel m/s^2)
    of a ball of ``ball_diameter`` (m) and ``ball_mass`` (kg) hitting at ``speed`` (m/s)."""
    p0 = start or bed.params
    duration = float(t_meas[-1])
    cache: dict[tuple, float] = {}
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=max_evaluations, desc="impact fit", unit="sim")

    def cost(theta) -> float:
        key = tuple(np.round(theta, 6))
        if key in cache:
            return cache[key]
        k, gn = math.exp(theta[0]), math.exp(theta[1])
        try:
            p = p0.replace(k=k, G_n=gn)
            t, a = impact_trace(bed, speed, p, duration=duration, ball_diameter=ball_diameter,
                                ball_mass=ball_mass)
            sim = np.interp(t_meas, t, a, right=0.0)
            c = float(np.sqrt(np.mean((sim - a_meas) ** 2)))
        except UserError:  # trial stiffness too low/high for the time step
            c = float("inf")
        cache[key] = c
        if bar is not None:
            bar.update(1)
        return c

    base = np.array([math.log(p0.k), math.log(max(p0.G_n, 1e-3))])
    grid = [base + np.array([dk, dg]) for dk in (-0.7, 0.0, 0.7) for dg in (-0.7, 0.0, 0.7)]
    best = min(grid, key=cost)
    simplex = [best, best + [0.25, 0.0], best + [0.0, 0.25]]
    while len(cache) < max_evaluations:
        simplex.sort(key=cost)
        centroid = 0.5 * (simplex[0] + simplex[1])
        worst = simplex[2]
        refl = centroid + (centroid - worst)
        if cost(refl) < cost(simplex[0]):
            exp_ = centroid + 2.0 * (centroid - worst)
            simplex[2] = exp_ if cost(exp_) < cost(refl) else refl
        elif cost(refl) < cost(simplex[1]):
            simplex[2] = refl
        else:
            contr = centroid + 0.5 * (worst - centroid)
            if cost(contr) < cost(worst):
                simplex[2] = contr
            else:
                simplex = [simplex[0], 0.5 * (simplex[0] + simplex[1]), 0.5 * (simplex[0] + simplex[2])]
        if np.abs(np.array(simplex[1:]) - simplex[0]).max() < 0.01:
            break
    if bar is not None:
        bar.close()
    best = min(simplex, key=cost)
    return ImpactFit(k=math.exp(best[0]), G_n=math.exp(best[1]), rms_error=cost(best),
                     evaluations=len(cache))
