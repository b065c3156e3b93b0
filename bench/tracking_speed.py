"""Tracking throughput on 1280 x 720 video, one core (target >= 300 frames/s).

Renders a synthetic run with sim_node.render (default camera: 1280 x 720, 1.5 m above the
container), encodes it to MP4 (mp4v), then measures with OpenCV limited to one thread:

* ``track``: the per-frame tracker alone (FrameTracker.update on decoded frames in memory),
* ``decode``: FFmpeg decoding alone (VideoReader),
* ``end_to_end``: decode + track, i.e. what ``sandswim track`` does before writing outputs.

    .venv/bin/python bench/tracking_speed.py [--frames 200] [--hard] [--json]

``--hard`` turns on uneven/flickering light, JPEG, motion blur and the tether wire;
``--independent SEED`` times an H.264 video of the independent generator
(tests/tracking/independent_synth.py, variant SEED) instead, the tracker started as
``sandswim track`` starts it (background learned from the first frames, not timed). Figures
are given per wall-clock second and per CPU-second of this (single-threaded) process: on a
shared, loaded machine the second is the fair one-core figure.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from sandswim_core.config import default_config  # noqa: E402
from sim_node.render import Camera, RenderOptions  # noqa: E402
from tracking import link  # noqa: E402
from sim_node.artificial import make_video  # noqa: E402
from tracking.calibration import load_calibration  # noqa: E402
from tracking.video import VideoReader  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=200, help="frames to render and track (1 s = 100)")
    ap.add_argument("--hard", action="store_true", help="hard-case rendering options on")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--independent", type=int, default=None, metavar="SEED",
                    help="time a variant of the independent generator (H.264) instead")
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)
    try:  # pin to one core where the OS allows it
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    except (AttributeError, OSError):
        pass
    cfg = default_config().with_changes(wave={"ramp_cycles": 0.0})
    cam = Camera.default_for(cfg)
    opts = RenderOptions(seed=1, light_gradient=0.4, flicker=0.1, jpeg_quality=70,
                         motion_blur=0.5, tether=True) if args.hard else RenderOptions(seed=1)
    with tempfile.TemporaryDirectory() as tmp:
        if args.independent is not None:
            sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "tracking"))
            import independent_synth as synth

            v = synth.random_variant(args.independent, 1280, 720, args.frames / 100.0)
            sv = synth.make(v, Path(tmp) / "bench.mp4")
            cfg = default_config().with_changes(**synth.run_config_mapping(v))
        else:
            sv = make_video(Path(tmp) / "bench.mp4", cfg, cam, opts,
                            duration=args.frames / 100.0, speed=0.05, progress=not args.json)
        calib = load_calibration(sv.calibration)

        t0, c0 = time.perf_counter(), time.process_time()
        frames = [(f.t, f.image) for f in VideoReader(sv.video)]
        decode_s, decode_cpu = time.perf_counter() - t0, time.process_time() - c0

        # Warm-up (numba compilation is cached on disk, but the first call loads it).
        warm = link.FrameTracker(calib, cfg)
        for t, img in frames[:3]:
            warm.update(img, t)

        tracker = link.FrameTracker(calib, cfg)
        tracker.prime(frames[:300])
        per = []
        c0 = time.process_time()
        for t, img in frames:
            a = time.perf_counter()
            obs = tracker.update(img, t)
            per.append(time.perf_counter() - a)
        track_cpu = time.process_time() - c0
        per = np.array(per)
        detected = sum(o.status == link.DETECTED for o in obs.values())

        tracker = link.FrameTracker(calib, cfg)
        tracker.prime(frames[:300])
        t0, c0 = time.perf_counter(), time.process_time()
        n = 0
        for fr in VideoReader(sv.video):
            tracker.update(fr.image, fr.t)
            n += 1
        e2e_s, e2e_cpu = time.perf_counter() - t0, time.process_time() - c0

    steady = per[1:]
    out = {
        "resolution": [cam.width, cam.height],
        "frames": len(frames),
        "hard_case": bool(args.hard),
        "independent_seed": args.independent,
        "opencv_threads": cv2.getNumThreads(),
        "track_fps": float(1.0 / steady.mean()),
        "track_ms_median": float(np.median(steady) * 1e3),
        "track_ms_p99": float(np.percentile(steady, 99) * 1e3),
        "first_frame_ms": float(per[0] * 1e3),
        "track_fps_cpu": float(len(frames) / track_cpu),
        "decode_fps": float(len(frames) / decode_s),
        "decode_fps_cpu": float(len(frames) / decode_cpu),
        "end_to_end_fps": float(n / e2e_s),
        "end_to_end_fps_cpu": float(n / e2e_cpu),
        "load_average_1min": float(os.getloadavg()[0]),
        "cpu_count": os.cpu_count(),
        "markers_detected_last_frame": int(detected),
        "target_fps": 300,
    }
    if args.json:
        print(json.dumps(out))
    else:
        what = (f", independent variant {args.independent} (H.264)" if args.independent is not None
                else ", hard case" if args.hard else "")
        print(f"1280x720, {out['frames']} frames, one OpenCV thread{what}"
              f" (load average {out['load_average_1min']:.1f} on {out['cpu_count']} CPUs)")
        print("                  wall-clock      per CPU-second")
        print(f"  tracker alone : {out['track_fps']:8.1f} fps    {out['track_fps_cpu']:8.1f} fps  "
              f"(median {out['track_ms_median']:.2f} ms, p99 {out['track_ms_p99']:.2f} ms, "
              f"first frame {out['first_frame_ms']:.1f} ms)")
        print(f"  decode alone  : {out['decode_fps']:8.1f} fps    {out['decode_fps_cpu']:8.1f} fps  (FFmpeg)")
        print(f"  decode + track: {out['end_to_end_fps']:8.1f} fps    {out['end_to_end_fps_cpu']:8.1f} fps")
        print(f"  target        : {out['target_fps']} frames/s for the tracker")
    return 0


if __name__ == "__main__":
    sys.exit(main())
