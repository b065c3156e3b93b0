"""DEM material and numerical parameters: one dataclass, filled from a preset YAML.

The defaults live in ``sandswim_core/presets/dem-plastic-6mm.yaml`` (CONTRACT §9); the contact
parameters ``k``, ``G_n``, ``mu_*`` there are *unconfirmed* starting values that the impact-test
calibration replaces (``dem-calibrated.yaml``).

Contact law (every contact: particle-particle, particle-wall, particle-body)::

    F_n = k*delta^1.5 - G_n*v_n*delta^0.5          (clamped at >= 0: no cohesion)
    F_t = -k_t*sqrt(delta)*xi - G_t*sqrt(delta)*v_t,  |F_t| <= mu*F_n
    k_t = kt_ratio * 1.5*k        (tangent stiffness ratio, Mindlin-like)
    G_t = Gt_ratio * G_n

``xi`` is the tangential spring (history) integrated over the contact's life.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from sandswim_core.config import load_preset
from sandswim_core.errors import ConfigError, UserError

DEFAULT_PRESET = "dem-plastic-6mm"

#: Largest time step allowed, as a fraction of the Hertz contact time at ``v_ref`` (REFERENCE.md:
#: "time step a fraction (<= 0.2) of the contact time"); beyond it the explicit scheme misses
#: the contact peak and, with damping, can blow up.
MAX_DT_FRACTION = 0.2


class UnstableTimeStep(UserError):
    """The requested time step is too long for the contact stiffness (explicit scheme unstable)."""


@dataclass(frozen=True)
class DemParams:
    """Material and numerical parameters (SI units).

    Attributes:
        diameter: mean sphere diameter (m).
        size_ratios: diameter factors of the species (bi-disperse: two, equal numbers).
        density: sphere material density (kg/m^3).
        k: Hertz normal stiffness (N/m^1.5).
        G_n: normal damping (kg/(s m^0.5)).
        mu_pp, mu_pb, mu_pw: Coulomb friction particle-particle, particle-body, particle-wall.
        kt_ratio: tangential / normal tangent stiffness ratio (dimensionless).
        Gt_ratio: tangential / normal damping ratio (dimensionless).
        dt: time step (s).
        skin: neighbour-list skin (m).
        gravity: gravitational acceleration magnitude (m/s^2), acting along -z.
        container: (x, y) size of the box (m); floor at z = 0, open top.
    """

    diameter: float = 0.00587
    size_ratios: tuple[float, ...] = (0.95, 1.05)
    density: float = 1060.0
    k: float = 2.0e5
    G_n: float = 5.0
    mu_pp: float = 0.1
    mu_pb: float = 0.27
    mu_pw: float = 0.27
    kt_ratio: float = 0.8235
    Gt_ratio: float = 1.0
    dt: float = 1.0e-5
    skin: float = 0.0006
    gravity: float = 9.81
    container: tuple[float, float] = (0.18, 0.18)
    name: str = "custom"

    # ---------------------------------------------------------------- construction
    @classmethod
    def from_preset(cls, name: str = DEFAULT_PRESET, **overrides) -> "DemParams":
        """Parameters from preset ``name`` (sandswim_core/presets/NAME.yaml), with overrides."""
        raw = load_preset(name)
        if raw.get("model") != "dem":
            raise ConfigError(f"medium.preset = {name!r}: not a DEM preset (model: {raw.get('model')!r})")
        known = {f.name for f in dataclasses.fields(cls)}
        values = {k: v for k, v in raw.items() if k in known}
        values.update(overrides)
        for key in ("size_ratios", "container"):
            if key in values:
                values[key] = tuple(float(x) for x in values[key])
        p = cls(**values)
        p.validate()
        return p

    def replace(self, **changes) -> "DemParams":
        p = dataclasses.replace(self, **changes)
        p.validate()
        return p

    def validate(self) -> None:
        """Raise ConfigError naming the first out-of-range value."""
        positive = ("diameter", "density", "k", "dt", "skin")
        for name in positive:
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ConfigError(f"DEM parameter {name} = {v!r}: must be a positive number")
        for name in ("G_n", "mu_pp", "mu_pb", "mu_pw", "kt_ratio", "Gt_ratio", "gravity"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ConfigError(f"DEM parameter {name} = {v!r}: must be >= 0")
        if not self.size_ratios or min(self.size_ratios) <= 0:
            raise ConfigError(f"DEM parameter size_ratios = {self.size_ratios!r}: must be positive factors")

    # ---------------------------------------------------------------- derived quantities
    @property
    def kt(self) -> float:
        """Tangential stiffness coefficient (N/m^1.5): F_t,spring = -kt*sqrt(delta)*xi."""
        return self.kt_ratio * 1.5 * self.k

    @property
    def G_t(self) -> float:
        """Tangential damping coefficient (kg/(s m^0.5))."""
        return self.Gt_ratio * self.G_n

    def sphere_mass(self, diameter: float) -> float:
        """Mass (kg) of one sphere of ``diameter`` (m)."""
        return self.density * math.pi / 6.0 * diameter ** 3

    def contact_time(self, v_impact: float = 3.0, effective_mass: float | None = None) -> float:
        """Undamped Hertz contact duration (s) of a head-on impact at ``v_impact`` (m/s).

        For ``m* x'' = -k x^1.5``: max overlap ``d_m = (5 m* v^2 / (4 k))^(2/5)`` and
        ``t_c = 2.9432 d_m / v``. Default ``m*`` = half the smallest sphere's mass (the shortest
        particle-particle contact). Harder impacts are shorter (t_c ~ v^-1/5).
        """
        if effective_mass is None:
            effective_mass = 0.5 * self.sphere_mass(self.diameter * min(self.size_ratios))
        d_max = (5.0 * effective_mass * v_impact ** 2 / (4.0 * self.k)) ** 0.4
        return 2.9432 * d_max / v_impact

    def check_time_step(self, dt: float | None = None, v_impact: float = 3.0) -> float:
        """Return ``dt`` (default ``self.dt``) or raise UnstableTimeStep if it exceeds
        MAX_DT_FRACTION of the contact time at ``v_impact`` (m/s)."""
        dt = self.dt if dt is None else dt
        tc = self.contact_time(v_impact)
        if not (dt > 0 and dt <= MAX_DT_FRACTION * tc):
            raise UnstableTimeStep(
                f"time step {dt:.3g} s is too long: the Hertz contact time at {v_impact:g} m/s is "
                f"{tc:.3g} s (k = {self.k:.3g} N/m^1.5), so dt must be <= {MAX_DT_FRACTION:g} x that "
                f"= {MAX_DT_FRACTION * tc:.3g} s")
        return dt
