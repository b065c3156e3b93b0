"""Discovery beyond the library, calibrated intervals and parsimony (issue 15).

* A one-joint deviation made *outside* the simulator's effect hooks (the simulated robot
  executes commands whose joint-3 angles are scaled; the bag holds the commands as sent) must
  come out as a discovered ``joint_gain`` on joint 3, never as a library effect, with the truth
  inside its interval, in report.json's ``discovered`` key and in the HTML report.
* An external force in the container frame: a discovered ``body_force`` with the right
  magnitude and direction.
* Time-varying parameters (the servos slowing during a run, the medium's friction drifting):
  the drift terms, fitted by the discovery's sparse selection from the nominal model.
* Parsimony: a servo speed limit with a spurious joint offset of -0.001 rad next to it (what the
  old diagnosis reported) loses the offset.
* The simulator hooks of the terms agree with independent constructions.
"""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from sandswim_ros.cli import main
from sim2real import diagnose
from sim2real.discovery import default_terms, discover
from sim2real.problem import Problem
from sim2real.replay import Replayer
from sim2real.search import Fit
from sim2real.selection import calibrate_fit, null_members, prune
from sim2real.synthetic import make_recording, make_recordings
from sim2real.library import default_library
from sim2real.uncertainty import long_run_cov
from sim_node.effects import effect

from sim2real_bagutil import write_recording_bag

NOISE = 0.0005


def _gain_transform(joint: int, gain: float):
    def tf(ct, cm):
        cm = np.array(cm, float)
        cm[:, joint - 1] *= gain
        return ct, cm
    return tf


def test_one_joint_gain_outside_the_hooks_is_discovered_and_reported(tmp_path):
    recs = make_recordings(noise=NOISE, seed=11, command_transform=_gain_transform(3, 0.7))
    bags = [str(write_recording_bag(r, tmp_path / f"{r.name}.mcap")) for r in recs]
    out = tmp_path / "out"
    assert main(["diagnose", *bags, "--out", str(out), "--quiet"]) == 0
    rep = json.loads((out / "report.json").read_text())
    assert rep["significant_mismatch"] is True
    assert rep["selected"] == [], rep["explanation"]
    assert [d["term"] for d in rep["discovered"]] == ["joint_gain"], rep["explanation"]
    d = rep["discovered"][0]
    assert d["parameters"]["joint"] == 3
    assert d["parameters"]["gain"] == pytest.approx(0.7, rel=0.05)
    lo, hi = d["ci"]["gain"]
    assert lo <= 0.7 <= hi
    assert d["heldout_error_after"] <= 0.3 * d["heldout_error_before"]
    assert "servo 3 reaches only" in d["description"]
    assert "discovered" in rep["explanation"]
    page = (out / "report.html").read_text()
    assert "Discovered beyond the library" in page and "servo 3 reaches only" in page


def test_external_body_force_is_discovered_with_its_direction():
    fx, fy = 0.05, -0.2
    recs = make_recordings(effects=[effect("body_force", fx=fx, fy=fy)], noise=NOISE, seed=12)
    rep = diagnose(recs).report_dict()
    assert rep["selected"] == [], rep["explanation"]
    assert [d["term"] for d in rep["discovered"]] == ["body_force"], rep["explanation"]
    p = rep["discovered"][0]["parameters"]
    got = (p.get("fx", 0.0), p.get("fy", 0.0))
    assert math.hypot(*got) == pytest.approx(math.hypot(fx, fy), rel=0.2)
    assert abs(math.atan2(got[1], got[0]) - math.atan2(fy, fx)) < math.radians(20)
    assert "towards -y" in rep["discovered"][0]["description"]


@pytest.mark.parametrize("name,rate", [pytest.param("speed_drift", -0.1, id="time_varying"),
                                       pytest.param("friction_drift", 0.15, id="medium_drift")])
def test_drift_is_found_by_the_sparse_term_selection(name, rate):
    recs = make_recordings(effects=[effect(name, rate=rate)], noise=NOISE, seed=13)
    pb = Problem(recs, Replayer(recs))
    pb.replayer.set_workers(2)
    try:
        nom = pb.nominal()
        kept = discover(pb, [], float(np.sqrt(np.mean(nom.ms))), float(np.sum(nom.chi2)),
                        default_terms(recs))
    finally:
        pb.replayer.close()
    assert [d.term for d in kept] == [name]
    assert kept[0].effect.params["rate"] == pytest.approx(rate, rel=0.1)
    assert kept[0].heldout_after <= 0.3 * kept[0].heldout_before


def test_spurious_joint_offset_next_to_a_speed_limit_is_dropped():
    recs = make_recordings(effects=[effect("servo_speed_limit", max_speed=4.6)], noise=NOISE,
                           seed=14)
    pb = Problem(recs, Replayer(recs))
    cands = {c.name: c for c in default_library(recs)}
    fx = [effect("servo_speed_limit", max_speed=4.6), effect("joint_offset", joint=1,
                                                             offset=-0.001)]
    ev = pb.evaluate(fx)
    parts = [{"effect": "servo_speed_limit", "parameters": {"max_speed": 4.6},
              "ci": {"max_speed": [4.5, 4.7]}},
             {"effect": "joint_offset", "parameters": {"joint": 1, "offset": -0.001},
              "ci": {"joint": [1, 1], "offset": [-0.0011, -0.0009]}}]
    pair = Fit("servo_speed_limit+joint_offset", fx, parts, [], float(np.sum(ev.chi2)), ev.ms,
               ev.ms, heldout_error_after=float(np.sqrt(np.mean(ev.ms))))
    notes: list = []
    assert prune(pb, pair, cands, notes) == ["joint_offset"], notes
    calibrate_fit(pb, pair, cands, [0.002] * 3)
    assert null_members(pair, cands) == ["joint_offset"]
    lo, hi = pair.parts[0]["ci"]["max_speed"]
    assert lo <= 4.6 <= hi


def test_long_run_covariance_of_correlated_scores():
    """Newey-West on an AR(1) series: the long-run variance (1 + rho) / (1 - rho) x the
    variance, not the white-noise value."""
    rng = np.random.default_rng(0)
    rho, n = 0.6, 200_000
    e = rng.normal(size=n)
    x = np.empty(n)
    x[0] = e[0]
    for t in range(1, n):
        x[t] = rho * x[t - 1] + e[t]
    lr = long_run_cov(x[:, None], lag=60)[0, 0] / n
    var = 1.0 / (1 - rho ** 2)
    assert lr == pytest.approx(var * (1 + rho) / (1 - rho), rel=0.1)
    assert long_run_cov(e[:, None], lag=60)[0, 0] / n == pytest.approx(1.0, rel=0.1)


def test_term_hooks_agree_with_independent_constructions():
    base = dict(frequency=1.5, cycles=1, noise=0.0, seed=0)
    tether = make_recording(effects=[effect("tether_drag", force=0.8)], **base)
    force = make_recording(effects=[effect("body_force", fx=-0.8)], **base)
    assert np.abs(tether.head - force.head).max() < 1e-9
    # joint_lag (simulator hook) against the commands shifted by hand on a 1 ms grid
    lag = 0.05

    def shifted(ct, cm):
        t = np.arange(0.0, float(ct[-1]) + lag + 0.02, 0.001)
        out = np.empty((t.size, cm.shape[1]))
        for j in range(cm.shape[1]):
            idx = np.searchsorted(ct, t - (lag if j == 1 else 0.0) + 1e-9, side="right") - 1
            out[:, j] = np.where(idx >= 0, cm[np.maximum(idx, 0), j], 0.0)
        return t, out

    hook = make_recording(effects=[effect("joint_lag", joint=2, delay=lag)], **base)
    hand = make_recording(command_transform=shifted, **base)
    nominal = make_recording(**base)
    assert np.abs(hook.head - hand.head).max() < 2e-5
    assert np.abs(hook.head - nominal.head).max() > 1e-3
    # a drift of (almost) zero goes through the chunked integration and changes nothing
    still = make_recording(effects=[effect("friction_drift", rate=1e-12)], **base)
    assert np.abs(still.head - nominal.head).max() < 2e-5
