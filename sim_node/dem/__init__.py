"""Discrete element model (DEM) of the granular bed and the robot in it.

Public API: :class:`DemParams` (material/numerics), :class:`DemSystem` (the engine),
:class:`Body` (rigid cuboids/spheres touching the particles), :func:`standard_bed`.
"""
from .params import DemParams, UnstableTimeStep
from .engine import Body, DemSystem, BedFileError
from .analysis import packing_fraction
from .bed import standard_bed

__all__ = ["DemParams", "UnstableTimeStep", "DemSystem", "Body", "BedFileError",
           "standard_bed", "packing_fraction"]


def simulate(cfg, commands_t, commands, **kwargs):
    """DEM physics for :func:`sim_node.simulate.simulate` (``physics="dem"``): see
    :func:`sim_node.dem.swim.simulate` for the options (bed, checkpoint, coupling_steps, ...)."""
    from .swim import simulate as _simulate
    return _simulate(cfg, commands_t, commands, **kwargs)
