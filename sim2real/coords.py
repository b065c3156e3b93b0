"""Parameter coordinates of the diagnosis' fits: bounds, search coordinate, prior.

A :class:`ParamSpec` is built from an effect's fitting prior (:class:`sim_node.effects.Prior`,
:func:`from_prior`) and clipped to the range the simulator accepts.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from sim_node.effects import Param, Prior


@dataclass(frozen=True)
class ParamSpec:
    """A free parameter: bounds (lo, hi) in its unit, the value that is no effect at all
    (``neutral``, or None), search coordinate ``log`` or linear, coarse ``grid`` (in the
    parameter's unit), prior mean and sd in the search coordinate."""

    name: str
    unit: str
    lo: float
    hi: float
    grid: tuple
    neutral: float | None = None
    log: bool = False
    prior_mean: float | None = None
    prior_sd: float | None = None

    def to_u(self, v: float) -> float:
        return math.log(v) if self.log else float(v)

    def from_u(self, u: float) -> float:
        return math.exp(u) if self.log else float(u)

    @property
    def u_lo(self) -> float:
        return self.to_u(self.lo)

    @property
    def u_hi(self) -> float:
        return self.to_u(self.hi)

    def penalty(self, u: float) -> float:
        if self.prior_mean is None or not self.prior_sd:
            return 0.0
        return ((u - self.to_u(self.prior_mean)) / self.prior_sd) ** 2


def from_prior(prior: Prior, param: Param) -> ParamSpec:
    """The search coordinate of ``prior``'s parameter, its bounds and grid clipped to the range
    the simulator accepts (``param``; a log coordinate stays above 1e-3)."""
    lo, hi = max(prior.lo, param.lo), min(prior.hi, param.hi)
    if prior.log:
        lo = max(lo, 1e-3)
    grid = tuple(v for v in prior.grid if lo <= v <= hi)
    return ParamSpec(prior.param, param.unit, lo, hi, grid, prior.neutral, prior.log,
                     prior.mean, prior.sd)
