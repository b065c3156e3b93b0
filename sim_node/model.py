"""The simulated body: a planar chain of rigid segments, and the RFT medium it swims in.

Geometry comes from the run configuration (``sandswim_core.config.RunConfig``): the robot has
``robot.segments`` rigid segments S1 (head) .. S_{N+1} (tail) of equal length joined by N servo
joints. The physics may use a *finer* chain than the robot has segments: with
``sim: {fine_segments: 49}`` in the run configuration the body is simulated as the seed's
49-segment chain, of which only the joints nearest the robot's joint positions are driven
(every 49/(N+1)-th one for the 7-segment robot) and the rest are locked straight. The outputs are
always reported per robot segment and per motor, so callers never see the difference.

Lengths in m, angles in rad.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from sandswim_core.config import RunConfig, load_preset
from sandswim_core.errors import ConfigError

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


# --------------------------------------------------------------------------------------------
# Medium
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RFTMedium:
    """Resistive-force-theory coefficients (CONTRACT §6), forces per unit length (N/m).

    ``F_perp = C_S*sin(beta_0) + C_F*sin(psi)``, ``F_par = C_F*cos(psi) + C_L*(1 - sin(psi))``,
    ``tan(beta_0) = cot_gamma0*sin(psi)``; psi = angle between element velocity and axis.
    """

    C_S: float
    C_F: float
    C_L: float
    cot_gamma0: float
    name: str = ""

    def as_array(self) -> np.ndarray:
        return np.array([self.C_S, self.C_F, self.C_L, self.cot_gamma0])

    def scaled(self, factor: float) -> "RFTMedium":
        """All force coefficients times ``factor`` (depth scaling); the shape of the law is kept."""
        return RFTMedium(self.C_S * factor, self.C_F * factor, self.C_L * factor,
                         self.cot_gamma0, self.name)


@functools.lru_cache(maxsize=32)
def _cached_preset(name: str) -> tuple:
    return tuple(load_preset(name).items())


def _preset(name: str) -> dict:
    """The preset mapping, parsed once per process (a YAML parse per simulated run cost
    ~5 ms, as much as a second of simulated swimming)."""
    return dict(_cached_preset(name))


def medium_from_preset(name: str, robot_depth: float | None = None,
                       robot_height: float = 0.0) -> RFTMedium:
    """The RFT medium of preset ``name``; forces scaled linearly with the depth of the body's
    mid-plane relative to the preset's (granular drag grows with depth like a hydrostatic
    pressure); at the preset's depth the coefficients are used as given."""
    p = _preset(name)
    if p.get("model", "rft") != "rft":
        raise ConfigError(f"medium.preset = {name!r} is a {p.get('model')!r} preset: the RFT "
                          f"physics needs an rft preset (use --physics dem for DEM presets)")
    try:
        med = RFTMedium(float(p["C_S"]), float(p["C_F"]), float(p.get("C_L", 0.0)),
                        float(p["cot_gamma0"]), name)
    except KeyError as exc:
        raise ConfigError(f"medium preset {name!r} lacks coefficient {exc.args[0]}") from None
    if robot_depth is not None and "depth" in p:
        mid, mid0 = robot_depth + 0.5 * robot_height, float(p["depth"]) + 0.5 * robot_height
        med = med.scaled(mid / mid0)
    return med
