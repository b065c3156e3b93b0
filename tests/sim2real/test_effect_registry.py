"""A new effect is one class: the example of docs/architecture.md, registered, simulated and
fitted by the diagnosis' own machinery with nothing else touched.

The example effect is a slower servo (a longer first-order time constant than the datasheet's
0.03 s): it changes one physics knob of the simulator (sim_node.effects.Knobs.time_constant) and
brings its own fitting prior and explanation. Recordings simulated with it (plus tracking
noise) must be fitted back to within 10 %, and the fit must cut the held-out error.
"""
from __future__ import annotations

import pytest

from sim_node.effects import (REGISTRY, EffectModel, Param, Prior, effect, parse_effects,
                              register, unregister)


# --- the example of docs/architecture.md, verbatim --------------------------------------------
class ServoLag(EffectModel):
    """The servos follow their command with a longer time constant than the datasheet's."""

    name = "servo_lag"
    stage = "servo"
    params = {"time_constant": Param("s", 0.005, 0.5)}
    main = "time_constant"
    doc = "servo time constant (s) replaces servo.time_constant"
    explanation = ("the servos respond more slowly than the datasheet says (a first-order lag: "
                   "a phase delay that grows with frequency, and some amplitude lost)")

    def apply(self, knobs, params):
        knobs.time_constant = params["time_constant"]

    def prior(self, cfg):
        tau = float(cfg.servo.time_constant)
        return Prior("time_constant", 0.01, 0.3, (0.02, 0.06, 0.12, 0.2), neutral=tau,
                     log=True, mean=tau, sd=2.0)
# ----------------------------------------------------------------------------------------------


@pytest.fixture
def servo_lag():
    register(ServoLag)
    try:
        yield REGISTRY["servo_lag"]
    finally:
        unregister("servo_lag")


def test_registered_effect_is_known_everywhere(servo_lag):
    from sandswim_core.config import default_config
    from sim2real.library import default_library, effect_names
    from sim_node.effects import describe_effects

    assert parse_effects("servo_lag=0.1") == [effect("servo_lag", time_constant=0.1)]
    assert "servo_lag: time_constant [0.005, 0.5] s" in describe_effects()
    assert "servo_lag" in effect_names()
    lib = default_library([type("R", (), {"config": default_config()})()])
    assert [c.name for c in lib][-1] == "servo_lag"
    assert lib[-1].explanation == ServoLag.explanation
    with pytest.raises(ValueError, match="already registered"):
        register(ServoLag)


def test_registered_effect_changes_the_simulation(servo_lag):
    import numpy as np

    from sim_node.runs import run_wave
    from sandswim_core.config import default_config

    cfg = default_config()
    nominal, _ = run_wave(cfg, 1.0, cycles=1)
    slow, _ = run_wave(cfg, 1.0, cycles=1, effects=[effect("servo_lag", time_constant=0.12)])
    # a slower servo lags its command: a larger tracking error of the joints
    err = lambda r: float(np.abs(r.joint_angle - r.joint_cmd).max())  # noqa: E731
    assert err(slow) > 1.5 * err(nominal)


def test_registered_effect_is_fitted(servo_lag):
    from sim2real.library import candidate_for
    from sim2real.problem import Problem
    from sim2real.synthetic import make_recordings

    truth = 0.1
    recs = make_recordings((1.0, 2.0), cycles=2, effects=[effect("servo_lag", time_constant=truth)],
                           noise=0.0005, seed=3)
    problem = Problem(recs)
    cand = candidate_for(servo_lag, recs[0].config)
    fit = cand.score(problem, cand.fit(problem))
    value = fit.values["time_constant"]
    assert abs(value - truth) < 0.1 * truth, fit.values
    lo, hi = fit.ci["servo_lag.time_constant"]
    assert lo <= value <= hi
    assert fit.heldout_error_after < 0.5 * fit.heldout_error_before
    assert fit.bic_delta < -10
