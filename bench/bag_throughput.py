#!/usr/bin/env python3
"""Record and play throughput with the full graph, 100 fps camera images included.

Phase 1 (record): a publisher process emits the graph's streams at their real rates
    /joint_commands, /servo_frames, /joint_states 50 Hz; /tracking/head, /tracking/tail 100 Hz;
    /diagnostics 1 Hz; /sandswim/run_config once (transient local);
    /camera/image_raw at --fps (default 100) bgr8 WxH (default 640x480, sensor-data QoS)
while `sandswim record` (a separate process) records everything. Reported per topic: sent vs
recorded messages, and the sustained recorded message rate and MB/s.
Phase 2 (play): `sandswim play` replays the bag while a counting subscriber (raw) receives it:
received messages and MB/s, and the player's worst lateness behind schedule.

    .venv/bin/python bench/bag_throughput.py                      # 640x480, 100 fps, 10 s
    .venv/bin/python bench/bag_throughput.py --size 1280x720 --duration 5 --compression lz4
    .venv/bin/python bench/bag_throughput.py --json
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
SANDSWIM = str(Path(sys.executable).with_name("sandswim"))

RATES = {"/joint_commands": 50, "/servo_frames": 50, "/joint_states": 50,
         "/tracking/head": 100, "/tracking/tail": 100, "/diagnostics": 1}


def _image(width: int, height: int, kind: str):
    """A camera frame: ``rendered`` (the simulator's overhead view: textured bed, masts, sensor
    noise; compresses about 10 %) or ``random`` (incompressible noise)."""
    import numpy as np

    if kind == "random":
        return np.random.default_rng(0).integers(0, 255, (height, width, 3), dtype=np.uint8)
    from sandswim_core.config import default_config
    from sim_node.render import Camera, Renderer, RenderOptions
    from sim_node.artificial import wave_poses

    cfg = default_config()
    ren = Renderer(cfg, Camera.default_for(cfg).with_resolution(width, height),
                   RenderOptions(seed=1))
    return ren.render(wave_poses(cfg, np.zeros(1), 0.0)[0], 0.0)


def _payloads(width: int, height: int, image_kind: str = "rendered"):
    """Exact-length CDR of one message per topic (stamps patched per send)."""
    import numpy as np
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from rclpy.serialization import serialize_message

    from sandswim_core.config import DEFAULT_CONFIG_YAML
    from sandswim_ros import msgconv as mc
    from sandswim_ros import topics as T
    from sandswim_ros.bag.schema import exact_cdr

    def cdr(msg, topic):
        return exact_cdr(serialize_message(msg), T.TOPICS[topic].type)

    diag = DiagnosticArray()
    diag.status = [DiagnosticStatus(level=b"\x00", name=f"sandswim: node{i}", message="ok",
                                    values=[KeyValue(key="frames_per_s", value="50.0")])
                   for i in range(4)]
    img = _image(width, height, image_kind)
    return {
        T.JOINT_COMMANDS: cdr(mc.joint_state(T.joint_names(6), np.ones(6), 1), T.JOINT_COMMANDS),
        T.SERVO_FRAMES: cdr(mc.uint16_array([1500] * 6), T.SERVO_FRAMES),
        T.JOINT_STATES: cdr(mc.joint_state(T.joint_names(6), np.ones(6), 1), T.JOINT_STATES),
        T.TRACKING_HEAD: cdr(mc.point_stamped(0.3, 0.18, 0.08, 1), T.TRACKING_HEAD),
        T.TRACKING_TAIL: cdr(mc.point_stamped(0.1, 0.18, 0.08, 1), T.TRACKING_TAIL),
        T.DIAGNOSTICS: cdr(diag, T.DIAGNOSTICS),
        T.CAMERA_IMAGE: cdr(mc.image_msg(img, 1), T.CAMERA_IMAGE),
        T.RUN_CONFIG: cdr(mc.string_msg(DEFAULT_CONFIG_YAML), T.RUN_CONFIG),
    }


def _stamped(data: bytes, ns: int, has_header: bool) -> bytes:
    if not has_header:
        return data
    import struct

    return data[:4] + struct.pack("<iI", ns // 1_000_000_000, ns % 1_000_000_000) + data[12:]


def role_publisher(args) -> int:
    """Publish the graph for --duration s after every topic has a subscriber; print counts."""
    import rclpy

    from sandswim_ros import topics as T

    rclpy.init()
    node = rclpy.create_node("bench_graph")
    payloads = _payloads(*args.size, args.image)
    rates = dict(RATES, **{T.CAMERA_IMAGE: args.fps})
    pubs = {t: node.create_publisher(T.msg_class(T.TOPICS[t].type), t, T.qos_for(t))
            for t in payloads}
    pubs[T.RUN_CONFIG].publish(payloads[T.RUN_CONFIG])
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and any(p.get_subscription_count() == 0
                                              for p in pubs.values()):
        time.sleep(0.02)
    time.sleep(0.5)
    # one schedule of (due time, topic) over the run, sent in time order
    events = sorted((k / rate, topic) for topic, rate in rates.items()
                    for k in range(int(args.duration * rate)))
    headers = {t: t not in (T.SERVO_FRAMES, T.DIAGNOSTICS, T.RUN_CONFIG) for t in payloads}
    sent = {t: 0 for t in payloads}
    sent[T.RUN_CONFIG] = 1
    nbytes = 0
    t0 = time.perf_counter()
    for due, topic in events:
        wait = t0 + due - time.perf_counter()
        if wait > 0:
            time.sleep(wait)
        data = _stamped(payloads[topic], time.time_ns(), headers[topic])
        pubs[topic].publish(data)
        sent[topic] += 1
        nbytes += len(data)
    wall = time.perf_counter() - t0
    time.sleep(0.5)
    print(json.dumps({"sent": sent, "bytes": nbytes, "wall_s": wall}), flush=True)
    node.destroy_node()
    rclpy.shutdown()
    return 0


def role_counter(args) -> int:
    """Count raw messages per topic until SIGINT; print counts and bytes."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    from sandswim_ros import topics as T

    stop = []
    signal.signal(signal.SIGINT, lambda *_: stop.append(1))
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("bench_counter")
    counts = {t: 0 for t in list(RATES) + [T.CAMERA_IMAGE, T.RUN_CONFIG]}
    stats = {"bytes": 0, "first": None, "last": None}

    def make_cb(topic):
        def cb(data):
            counts[topic] += 1
            stats["bytes"] += len(data)
            now = time.perf_counter()
            stats["first"] = stats["first"] or now
            stats["last"] = now
        return cb

    subs = []
    for t in counts:
        qos = T.qos_for(t)
        qos.depth = max(qos.depth, 100)
        subs.append(node.create_subscription(T.msg_class(T.TOPICS[t].type), t, make_cb(t), qos,
                                             raw=True))
    print("ready", flush=True)
    while not stop:
        rclpy.spin_once(node, timeout_sec=0.05)
    span = (stats["last"] - stats["first"]) if stats["first"] else 0.0
    print(json.dumps({"received": counts, "bytes": stats["bytes"], "span_s": span}), flush=True)
    node.destroy_node()
    rclpy.shutdown()
    return 0


def _self(role: str, args, env) -> subprocess.Popen:
    if role == "publisher" and args.publisher_default_dds:
        env = {k: v for k, v in env.items() if k != "FASTRTPS_DEFAULT_PROFILES_FILE"}
    w, h = args.size
    return subprocess.Popen([sys.executable, __file__, "--role", role, "--duration",
                             str(args.duration), "--fps", str(args.fps), "--size", f"{w}x{h}",
                             "--image", args.image],
                            env=env, stdout=subprocess.PIPE, text=True)


def _last_json(text: str) -> dict:
    return json.loads([ln for ln in text.splitlines() if ln.startswith("{")][-1])


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of a live process (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--duration", type=float, default=10.0, help="seconds of traffic")
    parser.add_argument("--fps", type=float, default=100.0, help="camera frames per second")
    parser.add_argument("--size", type=lambda s: tuple(int(v) for v in s.split("x")),
                        default=(640, 480), help="image WxH (bgr8), default 640x480")
    parser.add_argument("--compression", choices=("zstd", "lz4", "none"), default=None,
                        help="recorder chunk compression (default: sandswim record's default)")
    parser.add_argument("--image", choices=("rendered", "random"), default="rendered",
                        help="camera frame content: the simulator's rendered view (default) or "
                             "incompressible noise")
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--publisher-default-dds", action="store_true",
                        help="run the graph publisher with Fast DDS's built-in transports (shows the "
                             "image loss the large-sample profile avoids)")
    parser.add_argument("--role", choices=("publisher", "counter"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.role == "publisher":
        return role_publisher(args)
    if args.role == "counter":
        return role_counter(args)

    from sandswim_ros.bag import BagReader
    from sandswim_ros.testing import isolated_ros_env

    env = dict(os.environ, **isolated_ros_env(1 + (os.getpid() + 37) % 100))
    if not args.publisher_default_dds:
        # the graph's image publishers use the large-sample profile, as docs/bags.md says
        from sandswim_ros.bag.dds import apply_large_sample_profile

        apply_large_sample_profile(env)
    w, h = args.size
    result = {"image": f"{w}x{h} bgr8 {args.image}", "fps": args.fps,
              "duration_s": args.duration, "compression": args.compression or "default"}
    with tempfile.TemporaryDirectory() as tmp:
        bag = Path(tmp) / "bench.mcap"
        comp = ["--compression", args.compression] if args.compression else []
        rec = subprocess.Popen([SANDSWIM, "record", *comp, str(bag),
                                *RATES, "/camera/image_raw", "/sandswim/run_config"],
                               env=env, stdout=subprocess.PIPE, text=True)
        pub = _self("publisher", args, env)
        pub_out = pub.communicate(timeout=args.duration + 120)[0]
        rec_cpu = _cpu_s(rec.pid)
        rec.send_signal(signal.SIGINT)
        rec.communicate(timeout=120)
        sent = _last_json(pub_out)
        reader = BagReader(bag)
        recorded = {t: c for t, (_, c) in reader.topics().items()}
        n_rec = reader.message_count
        # rates over the streaming window (the latched config arrives before the stream starts)
        stream = [(m.log_time_ns, len(m.data)) for m in reader.raw_messages()
                  if m.topic != "/sandswim/run_config"]
        span_s = (stream[-1][0] - stream[0][0]) / 1e9
        rec_bytes = sum(n for _, n in stream)
        result["record"] = {
            "sent": sent["sent"], "recorded": recorded,
            "sent_msgs_per_s": sum(sent["sent"].values()) / sent["wall_s"],
            "recorded_msgs_per_s": len(stream) / max(span_s, 1e-9),
            "recorded_MB_per_s": rec_bytes / 1e6 / max(span_s, 1e-9),
            "file_MB": bag.stat().st_size / 1e6,
            "recorder_cpu_s_per_s": rec_cpu / sent["wall_s"],
            "lost_fraction": 1 - n_rec / max(sum(sent["sent"].values()), 1),
        }
        counter = _self("counter", args, env)
        counter.stdout.readline()  # "ready"
        play = subprocess.run([SANDSWIM, "play", str(bag), "--wait-for-subscribers", "30"],
                              env=env, capture_output=True, text=True, timeout=args.duration + 120)
        time.sleep(0.5)
        counter.send_signal(signal.SIGINT)
        got = _last_json(counter.communicate(timeout=60)[0])
        played = [ln for ln in play.stdout.splitlines() if ln.startswith("played")]
        result["play"] = {
            "received": got["received"],
            "received_msgs_per_s": sum(got["received"].values()) / max(got["span_s"], 1e-9),
            "received_MB_per_s": got["bytes"] / 1e6 / max(got["span_s"], 1e-9),
            "player": played[-1] if played else play.stderr.strip()[-300:],
            "lost_fraction": 1 - sum(got["received"].values()) / max(n_rec, 1),
        }
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    r, p = result["record"], result["play"]
    dds = "built-in" if args.publisher_default_dds else "large-sample profile"
    print(f"graph: {result['image']} at {args.fps:g} fps + control/tracking topics, "
          f"{args.duration:g} s, chunk compression {result['compression']}, publisher DDS {dds}")
    print(f"record: sent {r['sent_msgs_per_s']:.0f} msg/s; recorded {r['recorded_msgs_per_s']:.0f} "
          f"msg/s, {r['recorded_MB_per_s']:.1f} MB/s; lost {r['lost_fraction'] * 100:.2f} %; "
          f"recorder CPU {r['recorder_cpu_s_per_s'] * 100:.0f} % of a core; file "
          f"{r['file_MB']:.0f} MB")
    for topic in sorted(r["sent"]):
        print(f"    {topic}: sent {r['sent'][topic]}, recorded {r['recorded'].get(topic, 0)}")
    print(f"play: received {p['received_msgs_per_s']:.0f} msg/s, {p['received_MB_per_s']:.1f} MB/s;"
          f" lost {p['lost_fraction'] * 100:.2f} %; {p['player']}")
    for topic in sorted(p["received"]):
        print(f"    {topic}: received {p['received'][topic]} of {r['recorded'].get(topic, 0)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
