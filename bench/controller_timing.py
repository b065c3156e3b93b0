#!/usr/bin/env python3
"""Frame timing of /joint_commands: period and jitter over a run, with the other core loaded.

Starts `sandswim controller` in its own process, subscribes from this process over Fast DDS on
localhost (isolated domain), and optionally loads the other core with a busy process. Reports
the receive-side period (interval between consecutive messages), its error from 20 ms, and the
latency from the frame's stamp (its ideal time) to its arrival, as p50 / p99 / max in ms.

    .venv/bin/python bench/controller_timing.py --duration 60          # issue 2's benchmark
    .venv/bin/python bench/controller_timing.py --duration 10 --no-load --json
"""
from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from sandswim_ros.testing import apply_isolated_env  # noqa: E402


def burn(stop_at: float) -> None:
    x = 0
    while time.time() < stop_at:
        x += 1


def percentiles(values_ms: np.ndarray) -> dict[str, float]:
    return {"p50": float(np.percentile(values_ms, 50)), "p99": float(np.percentile(values_ms, 99)),
            "max": float(np.max(values_ms))}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=60.0, help="seconds to measure (default 60)")
    ap.add_argument("--no-load", action="store_true", help="do not load the other core")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--realtime-priority", type=int, default=0,
                    help="SCHED_FIFO priority for the controller's frame thread (0 = normal)")
    args = ap.parse_args()

    env = dict(os.environ, **apply_isolated_env(domain_id=90 + os.getpid() % 10))
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    from sandswim_ros.topics import JOINT_COMMANDS, qos_for

    if args.realtime_priority > 1:
        # The probe too, else it measures its own scheduling delays on the loaded machine.
        from sandswim_core.realtime import set_realtime
        set_realtime(args.realtime_priority - 1)
    rclpy.init()
    node = Node("timing_probe")
    recv_ns, stamp_ns = [], []

    def on_msg(msg):
        recv_ns.append(time.time_ns())
        stamp_ns.append(msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec)

    node.create_subscription(JointState, JOINT_COMMANDS, on_msg, qos_for(JOINT_COMMANDS))
    controller_view = {}

    def on_diag(msg):
        for st in msg.status:
            if st.name == "sandswim: controller":
                controller_view.update({kv.key: kv.value for kv in st.values if kv.key.startswith("lateness")})

    from diagnostic_msgs.msg import DiagnosticArray
    from sandswim_ros.topics import DIAGNOSTICS
    node.create_subscription(DiagnosticArray, DIAGNOSTICS, on_diag, qos_for(DIAGNOSTICS))
    exe = SingleThreadedExecutor()
    exe.add_node(node)
    frames = int(args.duration / 0.02) + 50
    ctl = subprocess.Popen([str(Path(sys.executable).with_name("sandswim")), "controller",
                            "--wait-for-subscribers", "1", "--frames", str(frames),
                            "--realtime-priority", str(args.realtime_priority)],
                           env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    load = None
    if not args.no_load:
        load = mp.Process(target=burn, args=(time.time() + args.duration + 30,), daemon=True)
        load.start()
    deadline = time.monotonic() + args.duration + 30
    try:
        while len(recv_ns) < frames and time.monotonic() < deadline and ctl.poll() is None:
            exe.spin_once(timeout_sec=0.05)
    finally:
        ctl.terminate()
        if load:
            load.terminate()
        node.destroy_node()
        rclpy.shutdown()
    recv = np.array(recv_ns[25:], dtype=np.int64)  # skip discovery warm-up
    stamps = np.array(stamp_ns[25:], dtype=np.int64)
    if len(recv) < 100:
        print(f"only {len(recv)} messages received", file=sys.stderr)
        return 1
    period_ms = np.diff(recv) / 1e6
    result = {
        "messages": int(len(recv)),
        "duration_s": float((recv[-1] - recv[0]) / 1e9),
        "other_core_loaded": not args.no_load,
        "realtime_priority": args.realtime_priority,
        "stamp_spacing_exact": bool(np.all(np.diff(stamps) == 20_000_000)),
        "period_ms": percentiles(period_ms),
        "period_error_ms": percentiles(np.abs(period_ms - 20.0)),
        "stamp_to_receive_latency_ms": percentiles((recv - stamps) / 1e6),
        "controller_wakeup_lateness_ms_last_20s": {k: float(v) for k, v in controller_view.items()},
    }
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(f"/joint_commands over {result['duration_s']:.1f} s, {result['messages']} messages, "
              f"other core {'loaded' if not args.no_load else 'idle'}")
        for key in ("period_ms", "period_error_ms", "stamp_to_receive_latency_ms"):
            v = result[key]
            print(f"  {key:30s} p50 {v['p50']:7.3f}  p99 {v['p99']:7.3f}  max {v['max']:7.3f}")
        print(f"  stamps exactly 20 ms apart: {result['stamp_spacing_exact']}")
        print(f"  controller's own wake-up lateness (last 20 s): {result['controller_wakeup_lateness_ms_last_20s']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
