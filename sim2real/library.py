"""The candidate library, built from the effect registry (:data:`sim_node.effects.REGISTRY`).

Every registered effect with a fitting prior (:meth:`sim_node.effects.EffectModel.prior`)
becomes a candidate, in registration order: a joint-specific effect a
:class:`~sim2real.candidates.JointCandidate` (its joint searched over 1..N), any other an
:class:`~sim2real.candidates.EffectCandidate`. Its explanation is the effect's own text.
"""
from __future__ import annotations

from typing import Sequence

from sim_node.effects import REGISTRY, EffectModel

from .candidates import Candidate, EffectCandidate, JointCandidate
from .coords import from_prior
from .recording import Recording


def effect_names() -> list[str]:
    """Names of the effects the library can hold (every registered effect with a prior)."""
    from sandswim_core.config import default_config  # noqa: PLC0415

    cfg = default_config()
    return [m.name for m in REGISTRY.values() if m.prior(cfg) is not None]


def candidate_for(model: EffectModel, cfg) -> Candidate | None:
    """The candidate that fits ``model`` for the robot of ``cfg`` (None without a prior)."""
    prior = model.prior(cfg)
    if prior is None:
        return None
    spec = from_prior(prior, model.params[prior.param])
    if model.joint_specific:
        return JointCandidate(cfg.wave.motors, spec, model.explanation,
                                    n_refine=prior.n_refine, name=model.name)
    return EffectCandidate(model.name, spec, model.explanation, n_refine=prior.n_refine,
                           refine=prior.refine)


def default_library(recordings: Sequence[Recording], exclude: Sequence[str] = ()) -> list:
    """The candidate library (every registered effect with a prior: CONTRACT §8 effects and
    torque_limit), bounds from the robot of the first recording, without ``exclude``."""
    cfg = recordings[0].config
    out = []
    for model in REGISTRY.values():
        if model.name in set(exclude):
            continue
        cand = candidate_for(model, cfg)
        if cand is not None:
            out.append(cand)
    return out
