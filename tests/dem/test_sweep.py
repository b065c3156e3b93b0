"""`sandswim sweep` on a dask LocalCluster: one table and one plot from real RFT runs."""
from __future__ import annotations

import csv
import os
import subprocess
import sys
from pathlib import Path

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
