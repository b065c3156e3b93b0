"""DEM material and numerical parameters: one dataclass, filled from a preset YAML.

The defaults live in ``sandswim_core/presets/dem-plastic-6mm.yaml`` (CONTRACT §9); the contact
parameters ``k``, ``G_n``, ``mu_*`` there are *unconfirmed* starting values that the impact-test
calibration replaces (``dem-calibrated.yaml``).

Contact law (every contact: particle-particle, particle-wall, particle-body)::

    F_n = k*delta^1.5 - G_n*v_n*delta^0.5          (clamped at >= 0: no cohesion)
    F_t = -k_t*sqrt(delta)*xi - G_t*sqrt(delta)*v_t,  |F_t| <= mu*F_n
    k_t = kt_ratio * 1.5*k        (tangent stiffness ratio, Mindlin-like)
    G_t = Gt_ratio * G_n

``xi`` is the tangential spring (history) integrated over the contact's life. That is
``tangential = "history"`` (CONTRACT §9's default). The variants a run may choose (CONTRACT §9)::

    tangential = "sliding":  F_t = -mu*F_n * tanh(|v_t|/v_s) * v_t/|v_t|      (the seed group's
        F_s = mu F_n, opposite the slip; v_s = max(slip_v0, mu F_n dt/m_t) so that the
        regularised law never reverses a slip in one step: m_t the pair's tangential mass)
    rolling = "cdt":  M_r = -mu_r R* F_n * tanh(|w_r|/w_s) * w_r/|w_r|       (LIGGGHTS
        rolling_friction cdt, constant directional torque; w_s = max(roll_w0, M_max dt/I_r))
    rolling = "epsd": dM_r = -k_r w_r dt, |M_r| <= mu_r R* F_n, k_r = 2.25 k_n mu_r^2 R*^2
        (LIGGGHTS rolling_friction epsd2: elastic-plastic spring, no viscous part;
        k_n = 1.5 k sqrt(delta) the normal tangent stiffness)

``w_r`` is the relative rotation rate with its normal component removed (w_i - w_j for a
pair, w_i - omega_body at a body, w_i at a wall), ``R* = r_i r_j/(r_i + r_j)`` (``r_i`` at
walls and bodies); the rolling torque acts on i, its reaction on j (or the body).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from sandswim_core.config import load_preset
from sandswim_core.errors import ConfigError, UserError

DEFAULT_PRESET = "dem-plastic-6mm"

#: Largest time step allowed, as a fraction of the Hertz contact time at ``v_ref`` (REFERENCE.md:
#: "time step a fraction (<= 0.2) of the contact time"); beyond it the explicit scheme misses
#: the contact peak and, with damping, can blow up.
MAX_DT_FRACTION = 0.2

#: Tangential laws and rolling-resistance laws (CONTRACT §9); the first is the default.
TANGENTIAL_LAWS = ("history", "sliding")
ROLLING_LAWS = ("none", "cdt", "epsd")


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
        tangential: tangential law, "history" (spring, Coulomb-limited) or "sliding" (mu F_n).
        rolling: rolling resistance, "none", "cdt" or "epsd" (module docstring).
        mu_r: rolling-resistance coefficient (dimensionless; every contact).
        slip_v0: regularisation speed of the sliding law (m/s).
        roll_w0: regularisation rate of the cdt law (rad/s).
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
    tangential: str = "history"
    rolling: str = "none"
    mu_r: float = 0.0
    slip_v0: float = 1.0e-3
    roll_w0: float = 0.1

    # ---------------------------------------------------------------- construction
    @classmethod
    def from_preset(cls, name: str = DEFAULT_PRESET, **overrides) -> "DemParams":
        """Parameters from preset ``name`` (sandswim_core/presets/NAME.yaml), with overrides."""
        raw = load_preset(name)
        if raw.get("model") != "dem":
            raise ConfigError(f"medium.preset = {name!r}: not a DEM preset (model: {raw.get('model')!r})")
        known = {f.name for f in dataclasses.fields(cls)}
        values = {k: v for k, v in raw.items() if k in known}
        # PyYAML reads YAML 1.1, where "2.0e5" (no sign in the exponent) is a string, not a
        # number: take every float field as a number, naming the key if it is not one
        for f in dataclasses.fields(cls):
            if f.type == "float" and f.name in values:
                try:
                    values[f.name] = float(values[f.name])
                except (TypeError, ValueError):
                    raise ConfigError(f"DEM preset {name!r}: {f.name} = {values[f.name]!r} is "
                                      f"not a number") from None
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
        if self.tangential not in TANGENTIAL_LAWS:
            raise ConfigError(f"DEM tangential law {self.tangential!r}: unknown "
                              f"(one of {', '.join(TANGENTIAL_LAWS)})")
        if self.rolling not in ROLLING_LAWS:
            raise ConfigError(f"DEM rolling law {self.rolling!r}: unknown "
                              f"(one of {', '.join(ROLLING_LAWS)})")
        if not (math.isfinite(self.mu_r) and 0.0 <= self.mu_r <= 1.0):
            raise ConfigError(f"DEM parameter mu_r = {self.mu_r!r}: must be between 0 and 1")
        for name in ("slip_v0", "roll_w0"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ConfigError(f"DEM parameter {name} = {v!r}: must be a positive number")
        if not self.size_ratios or min(self.size_ratios) <= 0:
            raise ConfigError(f"DEM parameter size_ratios = {self.size_ratios!r}: must be positive factors")

    # ---------------------------------------------------------------- derived quantities
    @property
    def law_code(self) -> int:
        """Kernel code of the contact law: 0 = CONTRACT §9's law (history, no rolling), which
        runs the original kernels; otherwise tangential index + 2 * rolling index."""
        return TANGENTIAL_LAWS.index(self.tangential) + 2 * ROLLING_LAWS.index(self.rolling)

    @property
    def law_params(self):
        """Float parameters of the law kernels: [slip_v0, roll_w0, mu_r, density]."""
        return np.array([self.slip_v0, self.roll_w0, self.mu_r, self.density])

    @property
    def law(self) -> dict:
        """The contact law, for result files (every DEM result names the law it used)."""
        return {"tangential": self.tangential, "rolling": self.rolling, "mu_r": self.mu_r,
                "mu_pp": self.mu_pp, "mu_pb": self.mu_pb, "mu_pw": self.mu_pw,
                "k": self.k, "G_n": self.G_n}

    @property
    def law_name(self) -> str:
        """Short name of the law, e.g. ``history`` or ``sliding+cdt(0.1)``."""
        name = self.tangential
        if self.rolling != "none":
            name += f"+{self.rolling}({self.mu_r:g})"
        return name

    @property
    def history_width(self) -> int:
        """Floats of contact history per contact: the tangential spring (3), plus the rolling
        spring (3) for epsd."""
        return 6 if self.rolling == "epsd" else 3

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
        # the epsd rolling spring oscillates sqrt(5.6) mu_r times as fast as the normal
        # contact at a wall (k_r / I = 2.25 k_n mu_r^2 r^2 / (0.4 m r^2)): shorten the limit
        roll = max(1.0, math.sqrt(5.625) * self.mu_r) if self.rolling == "epsd" else 1.0
        limit = MAX_DT_FRACTION * tc / roll
        if not (dt > 0 and dt <= limit):
            extra = f" / {roll:.3g} (epsd rolling spring)" if roll > 1.0 else ""
            raise UnstableTimeStep(
                f"time step {dt:.3g} s is too long: the Hertz contact time at {v_impact:g} m/s is "
                f"{tc:.3g} s (k = {self.k:.3g} N/m^1.5), so dt must be <= {MAX_DT_FRACTION:g} x that"
                f"{extra} = {limit:.3g} s")
        return dt
