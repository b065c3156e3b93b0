"""`sandswim wave` as a user runs it: values, CSV exactness, clear one-line errors."""
import math
import subprocess
import sys
from pathlib import Path

import pytest

SANDSWIM = str(Path(sys.executable).with_name("sandswim"))


def sandswim(*args):
    return subprocess.run([SANDSWIM, *args], capture_output=True, text=True, timeout=60)


def test_amplitude_ratio_gives_beta0_1_15():
    r = sandswim("wave", "--motors", "6", "--periods", "1", "--frequency", "1", "--amplitude-ratio", "0.2")
    assert r.returncode == 0, r.stderr
    line = next(l for l in r.stdout.splitlines() if l.startswith("beta0 = "))
    beta0 = float(line.split()[2])
    assert beta0 == pytest.approx(1.15, abs=0.01)
    assert "A/lambda = 0.2000" in r.stdout


def test_csv_frames_are_eq3_exactly():
    r = sandswim("wave", "--motors", "6", "--periods", "1", "--frequency", "1", "--amplitude-ratio", "0.2",
                 "--frames", "50", "--csv")
    assert r.returncode == 0, r.stderr
    lines = r.stdout.strip().splitlines()
    assert lines[0] == "t,joint_1,joint_2,joint_3,joint_4,joint_5,joint_6"
    assert len(lines) == 51
    beta0 = float(next(l for l in r.stderr.splitlines() if l.startswith("beta0")).split()[2])
    rows = [list(map(float, l.split(","))) for l in lines[1:]]
    # the CSV's amplitude is the full-precision beta0: recover it from the frames themselves
    b = max(abs(v) for row in rows for v in row[1:])
    assert b == pytest.approx(beta0, abs=1e-3)
    for k, row in enumerate(rows):
        t = row[0]
        assert t == pytest.approx(0.02 * k, abs=1e-12)
    # exact Eq. 3 to 1e-9 given beta0: solve beta0 from frame 0 joint 1 = beta0*sin(2*pi/6)
    beta0_exact = rows[0][1] / math.sin(2 * math.pi / 6)
    for k, row in enumerate(rows):
        for i in range(1, 7):
            want = beta0_exact * math.sin(2 * math.pi * i / 6 - 2 * math.pi * 1.0 * (0.02 * k))
            assert abs(row[i] - want) < 1e-9


@pytest.mark.parametrize("args,fragment", [
    (["--frequency", "-1"], "wave.frequency = -1.0"),
    (["--frequency", "nan"], "not a finite number"),
    (["--motors", "0"], "--motors = 0"),
    (["--amplitude", "2.0"], "wave.amplitude = 2.0"),
    (["--frequency", "3", "--amplitude", "1"], "peak joint speed"),
    (["--amplitude-ratio", "0.9"], "not reachable"),
])
def test_bad_input_one_line_error_nonzero_exit(args, fragment):
    r = sandswim("wave", *args)
    assert r.returncode != 0
    assert fragment in r.stderr
    assert "Traceback" not in r.stderr
    err_lines = [l for l in r.stderr.splitlines() if "error" in l]
    assert len(err_lines) == 1


@pytest.mark.parametrize("content,fragment", [
    ("medium: {preset: nonexistent}\n", "unknown preset"),
    ("wave: {frequency: 1.0\n", "malformed YAML"),
    ("servo: {calibration: {center_us: 1500, us_per_rad: 572.96, min_us: 1200, max_us: 1800}}\n",
     "exceeds the servo range"),
])
def test_bad_config_files(tmp_path, content, fragment):
    p = tmp_path / "run.yaml"
    p.write_text(content)
    r = sandswim("wave", "--config", str(p))
    assert r.returncode != 0 and fragment in r.stderr and "Traceback" not in r.stderr
