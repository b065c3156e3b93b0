"""The RFT medium the simulated body swims in (CONTRACT §6): coefficients from a preset, scaled
with depth. The body itself (the chain) is :mod:`sim_node.robot`.

Forces per unit length in N/m, lengths in m.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from sandswim_core.config import load_preset
from sandswim_core.errors import ConfigError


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
