"""`sandswim sweep` on a dask LocalCluster: one table and one plot from real RFT runs."""
from __future__ import annotations

import csv
import os
import subprocess
import sys
from pathlib import Path

import pytest

SANDSWIM = [str(Path(sys.executable).with_name("sandswim"))]


def test_sweep_frequency_on_local_cluster(tmp_path):
    out = tmp_path / "sw"
    r = subprocess.run(SANDSWIM + ["sweep", "--param", "frequency", "--values", "0.5,1",
                                   "--cycles", "1", "--workers", "2", "--out", str(out)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    rows = list(csv.DictReader(open(out / "sweep.csv")))
    assert [float(row["value"]) for row in rows] == [0.5, 1.0]
    speeds = [float(row["speed"]) for row in rows]
    etas = [float(row["eta"]) for row in rows]
    # below the servo speed limit, speed ~ eta * lambda * f: doubling f about doubles it
    assert 1.7 < speeds[1] / speeds[0] < 2.3
    assert all(0.2 < e < 0.8 for e in etas)
    assert (out / "sweep.png").stat().st_size > 10_000
    # the cores are shared out between the workers (DEM threads wait for each other each step)
    assert {int(row["numba_threads"]) for row in rows} == {max(1, (os.cpu_count() or 1) // 2)}


def test_sweep_bad_value_is_one_line_error(tmp_path):
    r = subprocess.run(SANDSWIM + ["sweep", "--param", "segments", "--values", "2.5",
                                   "--out", str(tmp_path / "x")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "segments" in r.stderr and "Traceback" not in r.stderr


def test_segments_sweep_holds_the_amplitude_ratio():
    """--param segments keeps A/lambda (beta0 solved per N): a 15-segment body swims forward
    at the 7-segment body's A/lambda. Holding beta0 instead (--hold beta0) bends it too
    little per length, and it swims backwards (eta -0.19: the defect this guards against)."""
    from sandswim_core.wave import amplitude_ratio
    from sandswim_core.config import load_config
    from sandswim_ros.cli.sweep import configure, run_one

    base = load_config(None)
    ratio = amplitude_ratio(base.wave.amplitude, base.wave.motors, base.wave.periods)
    held = configure(base, "segments", 15)
    assert held.wave.motors == 14
    assert amplitude_ratio(held.wave.amplitude, 14, held.wave.periods) == pytest.approx(ratio, abs=1e-6)
    yaml = base.to_yaml()
    assert configure(base, "segments", 15, hold="beta0").wave.amplitude == base.wave.amplitude
    ahead = run_one(yaml, "segments", 15, "rft", 1)
    assert ahead["eta"] > 0.2 and ahead["beta0"] == held.wave.amplitude < base.wave.amplitude
