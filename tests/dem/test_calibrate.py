"""Impact calibration: a synthetic 'measured' trace with known k, G_n is fitted back."""
from __future__ import annotations

import numpy as np
import pytest

from sim_node.dem import DemSystem, standard_bed
from sim_node.dem.calibrate import MeasuredTraceError, fit_impact, impact_trace, read_trace


@pytest.fixture(scope="module")
def small_bed():
    x, r, p = standard_bed(1600, layers=8, seed=4)
    s = DemSystem(x, r, p, threads=1)
    s.run(9000)
    return s


def test_impact_fit_recovers_known_stiffness(small_bed, tmp_path):
    true = small_bed.params.replace(k=3.5e5, G_n=8.0)
    kw = dict(duration=0.006, ball_diameter=0.02, ball_mass=0.02)
    t, a = impact_trace(small_bed, 1.0, true, **kw)
    assert a.max() > 50.0  # m/s^2: the bed really decelerates the ball
    csv = tmp_path / "accel.csv"
    np.savetxt(csv, np.c_[t[::5], a[::5]], delimiter=",", header="t,accel", comments="")
    tm, am = read_trace(csv)
    fit = fit_impact(small_bed, tm, am, 1.0, max_evaluations=16, ball_diameter=0.02,
                     ball_mass=0.02)
    assert fit.k == pytest.approx(3.5e5, rel=0.25)
    assert fit.rms_error < 0.2 * np.abs(am).max()


def test_bad_trace_is_a_clear_error(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("time,a\n0,1\n")
    with pytest.raises(MeasuredTraceError, match="t,accel"):
        read_trace(bad)
