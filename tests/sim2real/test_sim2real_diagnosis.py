"""The proof: sim-to-sim recordings with one known effect (plus tracking noise) go in as bags;
``sandswim diagnose`` must name the effect, recover its parameters (within 20 %, joint index
exact) and cut the held-out error at least in half; with no effect it must find nothing; with a
disturbance outside its library it must say "unexplained", not pick a wrong effect; with two
effects at once it must compose them.

Runs: 3 frequencies (1, 1.5, 2 Hz) x 3 cycles, 0.5 mm tracking noise. Every CONTRACT §8 effect
runs by default: the servo speed limit from ``sandswim sim-run`` bags with tracking noise added,
the other six from in-process simulations written as bags (the end-to-end video cases are in
test_sim2real_end_to_end.py). Each case is a full diagnosis from the bags; the replays of the
same commands are simulated once per test process (``sim2real.replay``'s content-keyed cache),
so the later cases only simulate what their own fits need.
"""
from __future__ import annotations

import json

import numpy as np
import pytest

from sandswim_ros.cli import main
from sim2real.synthetic import make_recordings
from sim_node.effects import effect

from sim2real_bagutil import write_recording_bag

NOISE = 0.0005  # m, per coordinate

EFFECT_CASES = [
    pytest.param("joint_offset", {"joint": 4, "offset": 0.12}, id="joint_offset"),
    pytest.param("command_latency", {"delay": 0.06}, id="command_latency"),
    pytest.param("backlash", {"width": 0.12}, id="backlash"),
    pytest.param("tether_drag", {"force": 1.0}, id="tether_drag"),
    pytest.param("friction_scale", {"scale": 1.5}, id="friction_scale"),
    pytest.param("camera_scale", {"scale": 1.04}, id="camera_scale"),
]


def _diagnose_bags(tmp_path, recs) -> dict:
    bags = [str(write_recording_bag(r, tmp_path / f"{r.name}.mcap")) for r in recs]
    out = tmp_path / "out"
    assert main(["diagnose", *bags, "--out", str(out), "--quiet"]) == 0
    assert (out / "report.html").stat().st_size > 1000
    assert (out / "residuals.png").stat().st_size > 1000
    return json.loads((out / "report.json").read_text())


def _check_contract_shape(rep: dict) -> None:
    assert set(rep) == {"significant_mismatch", "located", "selected", "candidates", "explanation",
                        "discovered"}
    for d in rep["discovered"]:
        assert set(d) == {"term", "parameters", "ci", "description", "heldout_error_before",
                          "heldout_error_after"}
    assert set(rep["located"]) == {"observable", "runs", "frequency_hz", "joints", "time_s"}
    for c in rep["candidates"]:
        assert set(c) == {"effect", "parameters", "heldout_error_before", "heldout_error_after",
                          "bic_delta"}
    for s in rep["selected"]:
        assert set(s) == {"effect", "parameters", "ci"}
    assert isinstance(rep["explanation"], str) and rep["explanation"]


def _check_named(rep: dict, name: str, params: dict, covered: bool = True) -> None:
    """``name`` alone selected, parameters within 20 % (joint exact), the true value inside
    the 95 % interval (``covered``), held-out error at least halved, nothing discovered, the
    effect named in the explanation."""
    _check_contract_shape(rep)
    assert rep["significant_mismatch"] is True
    assert [s["effect"] for s in rep["selected"]] == [name], rep["explanation"]
    sel = rep["selected"][0]
    for key, true in params.items():
        got = sel["parameters"][key]
        if key == "joint":
            assert got == true
        else:
            assert abs(got - true) <= 0.2 * abs(true), (key, got, true)
            lo, hi = sel["ci"][key]
            assert lo <= got <= hi
            if covered:
                assert lo <= true <= hi, (key, true, [lo, hi])
    assert rep["discovered"] == []
    cand = next(c for c in rep["candidates"] if c["effect"] == name)
    assert cand["heldout_error_after"] <= 0.5 * cand["heldout_error_before"]
    if name == "joint_offset":
        assert rep["located"]["joints"] == [params["joint"]]
    assert name.split("_")[0] in rep["explanation"]


@pytest.mark.parametrize("name,params", EFFECT_CASES)
def test_names_effect_recovers_parameters_and_halves_heldout_error(tmp_path, name, params):
    recs = make_recordings(effects=[effect(name, **params)], noise=NOISE, seed=1)
    _check_named(_diagnose_bags(tmp_path, recs), name, params)


def test_servo_speed_limit_from_sim_run_bags_with_added_noise(tmp_path):
    """The servo_speed_limit case: the simulator's own CLI makes the "real" bags (servo speed
    limit 4.6 rad/s); tracking noise is added to them; the diagnosis gets only the bags."""
    from sandswim_ros.bag import load_run
    from sim2real import from_run_data

    sim_dir = tmp_path / "sim"
    assert main(["sim-run", "--frequency", "1,1.5,2", "--cycles", "3", "--effect",
                 "servo_speed_limit=4.6", "--out", str(sim_dir), "--quiet"]) == 0
    rng = np.random.default_rng(12)
    recs = []
    for bag in sorted(sim_dir.glob("*.mcap")):
        rec = from_run_data(load_run(bag))
        rec.head = rec.head + rng.normal(0, NOISE, rec.head.shape)
        rec.tail = rec.tail + rng.normal(0, NOISE, rec.tail.shape)
        recs.append(rec)
    assert len(recs) == 3
    # sim-run simulates at the simulator's default 4 ms step, coarser than the fits: its "truth"
    # is not the nominal 4.6 rad/s to the intervals' precision, so coverage is not checked here
    _check_named(_diagnose_bags(tmp_path, recs), "servo_speed_limit", {"max_speed": 4.6},
                 covered=False)


@pytest.mark.parametrize("seed", [pytest.param(2, id="seed2"), pytest.param(3, id="seed3")])
def test_no_effect_finds_nothing(tmp_path, seed):
    recs = make_recordings(noise=NOISE, seed=seed)
    rep = _diagnose_bags(tmp_path, recs)
    _check_contract_shape(rep)
    assert rep["significant_mismatch"] is False, rep["explanation"]
    assert rep["selected"] == []
    assert "No significant mismatch" in rep["explanation"]


def test_disturbance_outside_library_is_unexplained(tmp_path):
    # a lateral wobble of the tracked markers at 0.37 Hz: no effect in the library makes it
    recs = make_recordings(noise=NOISE, seed=4, wobble_amplitude=0.004, wobble_frequency=0.37)
    rep = _diagnose_bags(tmp_path, recs)
    _check_contract_shape(rep)
    assert rep["significant_mismatch"] is True
    assert rep["selected"] == [], rep["selected"]
    assert rep["discovered"] == [], rep["discovered"]
    assert "Unexplained" in rep["explanation"]


def test_two_effects_are_composed_when_one_is_not_enough(tmp_path):
    truth = {"backlash": {"width": 0.12}, "friction_scale": {"scale": 1.4}}
    recs = make_recordings(effects=[effect(n, **p) for n, p in truth.items()], noise=NOISE,
                           seed=7)
    rep = _diagnose_bags(tmp_path, recs)
    _check_contract_shape(rep)
    assert sorted(s["effect"] for s in rep["selected"]) == sorted(truth), rep["explanation"]
    for s in rep["selected"]:
        for key, true in truth[s["effect"]].items():
            assert s["parameters"][key] == pytest.approx(true, rel=0.2)
            lo, hi = s["ci"][key]
            assert lo <= true <= hi, (s["effect"], key, true, [lo, hi])
    assert rep["discovered"] == []
