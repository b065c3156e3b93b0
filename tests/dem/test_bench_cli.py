"""`sandswim bench dem` (CONTRACT §7): the JSON acceptance checks read, on a small bed."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

SANDSWIM = str(Path(sys.executable).with_name("sandswim"))


def test_bench_dem_json_has_the_contract_fields():
    r = subprocess.run([SANDSWIM, "bench", "dem", "--particles", "400", "--steps", "40",
                        "--settle-steps", "40", "--threads", "1", "--json"],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["steps"] == 40 and out["threads"] == 1 and out["threading"] == "team"
    assert 300 <= out["particles"] <= 500     # the recipe rounds to whole lattice columns
    assert out["wall_s"] > 0 and out["cpu_s"] > 0
    # the rate is particles x steps / wall (wall_s is rounded to the microsecond)
    assert abs(out["particle_steps_per_s"] * out["wall_s"] / (out["particles"] * 40) - 1) \
        < 1e-6 / out["wall_s"] + 1e-9
    assert out["cpu_ns_per_particle_step"] > 0


def test_bench_dem_refuses_bad_sizes_clearly():
    r = subprocess.run([SANDSWIM, "bench", "dem", "--particles", "0", "--json"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "Traceback" not in r.stderr and "particles" in r.stderr


def test_bench_dem_names_the_contact_law_and_refuses_unknown_ones():
    r = subprocess.run([SANDSWIM, "bench", "dem", "--particles", "400", "--steps", "40",
                        "--settle-steps", "40", "--threads", "1", "--json",
                        "--dem-param", "tangential=sliding", "--dem-param", "rolling=epsd",
                        "--dem-param", "mu_r=0.1"],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    assert json.loads(r.stdout.strip().splitlines()[-1])["dem_law"] == "sliding+epsd(0.1)"
    bad = subprocess.run([SANDSWIM, "bench", "dem", "--dem-param", "rolling=spring", "--json"],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "Traceback" not in bad.stderr
    assert "rolling law 'spring': unknown" in bad.stderr and len(bad.stderr.strip().splitlines()) == 1
