"""The whole graph from a cold start: what a recording of `sandswim run --robot sim` holds.

Runs ``sandswim run --robot sim --duration D --record BAG`` (the hardware-in-the-loop graph:
controller -> bridge -> pty -> emulated microcontroller -> simulated robot -> rendered camera ->
tracker -> recorder) and prints, per topic, the message count, the time of the first message
after the first joint command (s) and the longest gap (s); then the watchdog trips of the
emulated microcontroller, the bridge's heartbeat overruns, the camera and tracking rates and
how far the body swam. Usage::

    .venv/bin/python bench/run_graph.py [--duration 12] [--out out/bench-run]
"""
from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

TOPICS = ("/joint_commands", "/servo_frames", "/joint_states", "/sim/body_pose",
          "/camera/image_raw", "/tracking/head", "/tracking/tail")


def analyse(bag: Path, log_dir: Path) -> dict:
    from sandswim_ros.bag import BagReader

    r = BagReader(bag)
    times = {t: np.array([m.log_time_ns for m in r.raw_messages([t])], dtype=np.int64) for t in TOPICS}
    t_cmd = times["/joint_commands"][0] if times["/joint_commands"].size else None
    out = {"topics": {}}
    for t, ts in times.items():
        out["topics"][t] = {
            "count": int(ts.size),
            "first_after_first_command_s": None if (t_cmd is None or not ts.size) else
            round(float(ts[ts >= t_cmd][0] - t_cmd) / 1e9, 3) if (ts >= t_cmd).any() else None,
            "max_gap_s": round(float(np.diff(ts).max()) / 1e9, 3) if ts.size > 1 else None}
    sim_log = (log_dir / "sim_robot.log").read_text()
    out["watchdog_trips"] = len(re.findall("watchdog tripped", sim_log))
    overruns = 0
    for _, m, _ in r.messages(["/diagnostics"]):
        for st in m.status:
            if "bridge" in st.name:
                vals = {kv.key: kv.value for kv in st.values}
                overruns = int(vals.get("heartbeat_overruns", 0))
    out["bridge_heartbeat_overruns"] = overruns
    body = np.array([[m.pose.position.x, m.pose.position.y]
                     for _, m, _ in r.messages(["/sim/body_pose"])])
    if body.size:
        out["body_x_start_end"] = [round(float(body[0, 0]), 3), round(float(body[-1, 0]), 3)]
    span = (times["/joint_commands"][-1] - t_cmd) / 1e9 if t_cmd is not None else 0
    for t in ("/camera/image_raw", "/tracking/head"):
        ts = times[t]
        n = int(((ts >= t_cmd)).sum()) if t_cmd is not None else 0
        out[f"{t}_rate_hz_during_wave"] = round(n / span, 1) if span else None
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=12.0)
    ap.add_argument("--out", default="out/bench-run")
    a = ap.parse_args()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    bag = out / f"run-{int(time.time())}.mcap"
    exe = str(Path(sys.executable).with_name("sandswim"))
    env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    t0 = time.perf_counter()
    r = subprocess.run([exe, "run", "--robot", "sim", "--duration", str(a.duration), "--record",
                        str(bag)], env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    print(r.stdout + r.stderr)
    if r.returncode:
        return r.returncode
    res = analyse(bag, bag.with_suffix("").parent / (bag.stem + "-logs"))
    res["wall_s"] = round(wall, 1)
    print(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
