"""``sandswim track``: the overhead video tracker for the mast markers (CONTRACT §7)."""
from __future__ import annotations

import argparse
import logging
import math
import sys

from ._common import add_config_arg, finite_float

DESCRIPTION = """\
Track the head (S1) and tail (S7) mast markers through an overhead video and measure the swim.

Reads every frame in order with its real presentation timestamp (dropped frames leave gaps),
maps marker pixels to the container frame with the calibration (homography from >= 4 surface
points, lens undistortion when camera_matrix/dist_coeffs are given, parallax correction
H/(H-h) for the marker height), keeps head/tail identity by continuity and direction of travel,
and gives each point a status: detected, predicted (short extrapolation at the end),
interpolated (short gap between detections) or lost (long gap: no position is invented).

Writes into DIR:
  tracks.csv     t,head_x,head_y,tail_x,tail_y,head_status,tail_status  (s, m; lost = empty)
  summary.json   status counts, scores, identity swaps, dropped frames, warnings, and the
                 kinematics: forward speed over whole cycles (m/s), lateral amplitudes (m),
                 wavelength from the configuration (m), eta = v/(f*lambda) with uncertainty,
                 per-cycle values
  overlay.mp4    the video with markers (colour = status), labels and 1 s trails
  tracks.png     the tracks in the plane and against time
With --bag OUT.mcap also writes /tracking/head and /tracking/tail (geometry_msgs/PointStamped,
frame_id container, z = marker height, stamp = frame time) and /sandswim/run_config.
"""

EPILOG = """\
calibration file (YAML, CONTRACT §7):
  image_points: [[u, v], ...]      >= 4 pixels of known points on the sand surface
  world_points: [[x, y], ...]      the same points in the container frame (m, z = 0)
  camera_position: [x, y, height]  camera centre (m)
  marker_height: 0.08              marker ball centre above the surface (m)
  camera_matrix / dist_coeffs      optional lens calibration (OpenCV convention)
  marker_diameter: 0.02            optional (m); marker_colors: {head: "#ff6600", tail: ...}
                                   optional colour hint (r, g, b)
"""


def register(sub) -> None:
    p = sub.add_parser("track", help="track the mast markers in an overhead video",
                       description=DESCRIPTION, epilog=EPILOG,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("video", metavar="VIDEO",
                   help="video file (any FFmpeg-readable format), or an MCAP bag with "
                        "/camera/image_raw or /camera/image_raw/compressed (frame times = "
                        "image header stamps)")
    p.add_argument("--calibration", required=True, metavar="CALIB.yaml",
                   help="tracking calibration (CONTRACT §7)")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory (created)")
    add_config_arg(p)
    p.add_argument("--bag", metavar="OUT.mcap", default=None,
                   help="also write /tracking/head and /tracking/tail into this MCAP bag")
    p.add_argument("--start-time", type=finite_float, default=None, metavar="S",
                   help="video time (s) where whole-cycle analysis starts; default: first frame "
                        "+ wave.ramp_cycles / wave.frequency")
    p.add_argument("--stamp-offset", type=finite_float, default=0.0, metavar="S",
                   help="seconds added to video times for bag stamps (e.g. the recording's "
                        "epoch start); default 0")
    p.add_argument("--max-gap", type=finite_float, default=None, metavar="S",
                   help="longest gap (s) that is interpolated, (0, 2]; default 0.25, and never "
                        "more than 0.15 wave cycle")
    p.add_argument("--seed-head", type=_pixel, default=None, metavar="U,V",
                   help="pixel position of the head marker in the first frame (optional)")
    p.add_argument("--seed-tail", type=_pixel, default=None, metavar="U,V",
                   help="pixel position of the tail marker in the first frame (optional)")
    p.add_argument("--head-colour", default=None, metavar="#RRGGBB",
                   help="optional colour hint for the head marker (else learned)")
    p.add_argument("--tail-colour", default=None, metavar="#RRGGBB",
                   help="optional colour hint for the tail marker (else learned)")
    p.add_argument("--marker-diameter", type=finite_float, default=None, metavar="M",
                   help="optional marker diameter hint (m); the size is searched 0.4-3x "
                        "around it (default 0.02) and measured")
    p.add_argument("--preview", action="store_true",
                   help="only write DIR/preview.png: the first frames with every candidate "
                        "blob, its contrast and size, and the chosen pair (or why none)")
    p.add_argument("--strict", action="store_true",
                   help="exit with status 3 when a marker has no usable track (a position in "
                        "fewer than half of the frames)")
    p.add_argument("--no-overlay", action="store_true", help="skip overlay.mp4 (faster)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.set_defaults(func=run)

    live = sub.add_parser("track-live", help="run the live tracker node on the camera topics",
                          description="Run the tracker node: subscribes to /camera/image_raw and "
                          "/camera/image_raw/compressed, publishes /tracking/head and "
                          "/tracking/tail (geometry_msgs/PointStamped, m, frame_id container, "
                          "z = marker height, stamp = image stamp). Ctrl-C stops.")
    live.add_argument("--calibration", required=True, metavar="CALIB.yaml",
                      help="tracking calibration (CONTRACT §7)")
    add_config_arg(live)
    live.add_argument("--no-predicted", action="store_true",
                      help="publish detected points only (no short predictions while hidden)")
    live.add_argument("--use-sim-time", action="store_true", help="follow /clock")
    live.set_defaults(func=run_live)


def run_live(args) -> int:
    from rclpy.parameter import Parameter

    from sandswim_core.config import load_config
    from tracking.calibration import load_calibration

    calib = load_calibration(args.calibration)   # refuse a bad file before touching ROS
    cfg = load_config(args.config)
    from sandswim_ros.node_util import init_ros, run_nodes
    from tracking.node import TrackerNode

    init_ros()
    node = TrackerNode(calib, cfg, parameter_overrides=[
        Parameter("calibration", value=str(args.calibration)),
        Parameter("publish_predicted", value=not args.no_predicted),
        Parameter("use_sim_time", value=bool(args.use_sim_time))])
    run_nodes([node])
    return 0


def run(args) -> int:
    from pathlib import Path

    from sandswim_core.config import load_config
    from sandswim_core.errors import UserError
    from tracking import link, pipeline
    from tracking.calibration import load_calibration

    log = logging.getLogger("sandswim.track")
    calib = load_calibration(args.calibration)
    _apply_hints(calib, args)
    cfg = load_config(args.config)
    seeds = {n: s for n, s in (("head", args.seed_head), ("tail", args.seed_tail)) if s}
    params = link.TrackerParams()
    if args.max_gap is not None:
        if not 0 < args.max_gap <= 2:
            raise UserError(f"--max-gap = {args.max_gap:g}: must be in (0, 2] s")
        params.max_gap_s = args.max_gap
    progress = not args.no_progress
    out = Path(args.out)
    is_bag = Path(args.video).suffix == ".mcap"
    frames = (lambda: bag_frames(args.video, calib)) if is_bag else None  # noqa: E731
    if seeds:
        first = next(iter(frames())) if is_bag else None
        if first is not None:
            h, w = first[1].shape[:2]
        else:
            from tracking.video import VideoReader
            with VideoReader(args.video) as r:
                w, h = r.width, r.height
        _check_seeds(seeds, w, h)
    if args.preview:
        png = pipeline.write_preview(frames() if is_bag else args.video, calib, cfg,
                                     out / "preview.png", seeds=seeds)
        print(f"wrote {png}")
        return 0
    if is_bag:
        bar = None
        if progress:
            from tqdm import tqdm
            bar = tqdm(desc="track", unit="frame")
        try:
            result = pipeline.track_sequence(frames(), calib, cfg, params, source=str(args.video),
                                             progress=bar, start_time=args.start_time,
                                             prime=frames(), seeds=seeds)
        finally:
            if bar is not None:
                bar.close()
        paths = pipeline.write_outputs(result, out, overlay=not args.no_overlay,
                                       progress=progress, frames=frames())
    else:
        result = pipeline.track_video(args.video, calib, cfg, params, progress=progress,
                                      start_time=args.start_time, seeds=seeds)
        paths = pipeline.write_outputs(result, out, overlay=not args.no_overlay,
                                       progress=progress)
    if args.bag:
        from sandswim_ros.sim_bag import write_tracks_bag

        paths["bag"] = write_tracks_bag(result, args.bag, cfg, args.stamp_offset)
    for w in result.warnings:
        log.warning("%s", w)
    summary = result.summary()
    kin = summary["kinematics"]
    counts = {n: summary[n]["status_counts"] for n in ("head", "tail")}
    print(f"tracked {summary['frames']} frames ({summary['duration_s']:.2f} s); "
          f"head {_fmt_counts(counts['head'])}; tail {_fmt_counts(counts['tail'])}")
    if summary["dropped_frames"]["missing_frames"]:
        print(f"dropped frames: {summary['dropped_frames']['missing_frames']} in "
              f"{len(summary['dropped_frames']['gaps'])} gaps")
    if summary["identity_swaps"]:
        print(f"identity swaps corrected: {len(summary['identity_swaps'])}")
    if kin.get("speed") is not None:
        print(f"speed {kin['speed']:.4f} ± {kin['speed_err']:.4f} m/s over {kin['cycles_used']} "
              f"cycles; eta {kin['eta']:.3f} ± {kin['eta_err']:.3f} "
              f"(lambda {kin['wavelength']:.3f} m from the configuration)")
    else:
        print(f"kinematics: {kin.get('note', 'not available')}")
    for w in result.warnings:
        print(f"warning: {w}")
    if result.warnings and "preview" not in paths:
        paths["preview"] = pipeline.write_preview(frames() if is_bag else args.video, calib, cfg,
                                                  out / "preview.png", seeds=seeds)
    print("wrote " + ", ".join(str(p) for p in paths.values()))
    if args.strict:
        n = max(len(result.times), 1)
        for name, st in (("head", result.head_status), ("tail", result.tail_status)):
            usable = sum(1 for s in st if s in (link.DETECTED, link.INTERPOLATED))
            if usable < 0.5 * n:
                print(f"sandswim: error: --strict: the {name} marker has no usable track "
                      f"({usable} of {n} frames)", file=sys.stderr)
                return 3
    return 0


def _pixel(text: str) -> tuple[float, float]:
    """``U,V`` (pixels) for --seed-head/--seed-tail."""
    try:
        u, v = (float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: use U,V in pixels, e.g. 320,180") from None
    if not (math.isfinite(u) and math.isfinite(v)):
        raise argparse.ArgumentTypeError(f"{text!r}: U,V must be finite")
    return u, v


def _apply_hints(calib, args) -> None:
    """Command-line marker hints into the calibration (optional; never required)."""
    from tracking.calibration import CalibrationError, parse_colour

    for name, val in (("head", args.head_colour), ("tail", args.tail_colour)):
        if val is not None:
            calib.marker_colors[name] = parse_colour(val, f"--{name}-colour", "command line")
    if args.marker_diameter is not None:
        if not 0 < args.marker_diameter < 1:
            raise CalibrationError(f"--marker-diameter = {args.marker_diameter:g}: must be in "
                                   "(0, 1) m")
        calib.marker_diameter = float(args.marker_diameter)


def _check_seeds(seeds: dict, width: int, height: int) -> None:
    from sandswim_core.errors import UserError

    for name, (u, v) in seeds.items():
        if not (0 <= u < width and 0 <= v < height):
            raise UserError(f"--seed-{name} {u:g},{v:g} is outside the {width}x{height} frame")


def _fmt_counts(c: dict) -> str:
    return ", ".join(f"{v} {k}" for k, v in c.items() if v)


def bag_frames(path, calib=None):
    """``(t_s, bgr)`` of the camera images in a bag (:func:`sandswim_ros.bag.run.camera_frames`),
    each checked against the calibration's image size."""
    from sandswim_ros.bag.run import camera_frames

    check = None if calib is None else (
        lambda img: calib.check_image_size(img.shape[1], img.shape[0], f"the images in {path}"))
    return camera_frames(path, check=check)


__all__ = ["register", "run"]
