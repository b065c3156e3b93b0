"""``sandswim sim-run``: batch simulation without a ROS graph (CONTRACT §7).

One bag per frequency (``DIR/sim_f<F>Hz.mcap``, the CONTRACT §3/§4 topics including tracking from
the simulated masts at the camera rate and the ``/sim/...`` ground truth, on sim time) and
``DIR/summary.json``. The functions here are also what ``sandswim demo`` and benchmarks call.
"""
from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import time
from pathlib import Path

from sandswim_ros.sim_bag import (_CdrLayout, _warm_up_bag_writing,  # noqa: F401
                                   clock_layout, joint_state_layout, point_stamped_layout,
                                   pose_array_layout, pose_stamped_layout, run_config_yaml,
                                   string_cdr, write_sim_bag)

from ._common import add_config_arg, float_list

log = logging.getLogger("sandswim.sim_run")

DESCRIPTION = """\
Simulate the robot of the run configuration swimming with the travelling wave of Eq. 3 at one
or more frequencies, as fast as the computer allows (no ROS graph). Each run ramps the wave in
over wave.ramp_cycles cycles, then swims --cycles whole cycles; speed, wavelength and eta are
measured on those cycles (CONTRACT §2) from the simulated body.

Physics: rft (resistive force theory, preset medium.preset, quasi-static body) or dem (needs the
DEM medium package). Effects (CONTRACT §8) change the simulated robot, e.g.
  --effect servo_speed_limit=4.6 --effect joint_offset.joint=3,joint_offset.offset=0.1
NAME=VALUE sets the effect's main parameter, NAME.PARAM=VALUE any parameter. Known effects:
{effects}

Writes DIR/sim_f<F>Hz.mcap per frequency (rosbag2 MCAP: /sandswim/run_config, /joint_commands,
/joint_states, /tracking/head, /tracking/tail, /sim/segment_poses, /sim/joint_torques,
/sim/body_pose, /clock, /tf (container -> body -> segment_1..N -> marker_head/marker_tail),
/tf_static (container -> camera), /camera/camera_info) and DIR/summary.json (per run: frequency Hz, speed m/s, eta,
wavelength m, torque_amplitude per joint N m, wall_time_s (simulation), sim_time_s; also
bag_wall_time_s, lateral_speed, amplitude_ratio, torque_peak, max_residual) and the eta fit.
"""


NODE_DESCRIPTION = """\
Run the simulated robot as a ROS 2 node with the physical robot's topics (CONTRACT §3): it takes
/joint_commands (or the serial stream through the emulated microcontroller) and publishes
/joint_states, /clock (sim time), /sim/segment_poses, /sim/joint_torques, /sim/body_pose,
/diagnostics and, with --render, /camera/image_raw and /camera/camera_info (/tf where tf2_msgs
is installed). Standard ROS arguments follow --ros-args. Effects as for sim-run:
{effects}
"""


def register(sub) -> None:
    from sim_node.effects import describe_effects

    p = sub.add_parser("sim-run", help="simulate runs without ROS; bags + summary.json",
                       description=DESCRIPTION.format(effects=describe_effects()),
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    add_config_arg(p)
    p.add_argument("--frequency", type=float_list, default=None, metavar="F1,F2,...",
                   help="wave frequencies in Hz, each in (0, 20] (default: wave.frequency)")
    p.add_argument("--cycles", type=int, default=3, metavar="C",
                   help="whole wave cycles measured after the ramp, >= 1 (default 3)")
    p.add_argument("--physics", choices=("rft", "dem"), default=None,
                   help="medium model (default: medium.model of the config)")
    p.add_argument("--effect", action="append", default=[], metavar="NAME=VALUE,...",
                   help="physics effect(s) to switch on; repeatable")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory (created)")
    p.add_argument("--no-bags", action="store_true", help="write summary.json only")
    p.add_argument("--dt", type=float, default=None, metavar="S",
                   help="integration step in s, [1e-5, 0.02] (default 0.004)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)

    n = sub.add_parser("sim-robot", help="the simulated robot as a ROS 2 node (same topics)",
                       description=NODE_DESCRIPTION.format(effects=describe_effects()),
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    add_config_arg(n)
    n.add_argument("--mode", choices=("realtime", "fast"), default="realtime",
                   help="realtime: follow the wall clock; fast: as fast as possible on sim "
                        "time (/clock), in lock step with the commands")
    n.add_argument("--input", choices=("topic", "serial"), default="topic",
                   help="topic: /joint_commands; serial: the bridge's byte stream through the "
                        "microcontroller emulator on a pty (hardware in the loop)")
    n.add_argument("--serial-link", metavar="PATH", default=None,
                   help="with --input serial: symlink to the emulator's pty for the bridge")
    n.add_argument("--render", action="store_true",
                   help="publish /camera/image_raw (rendered overhead camera, bgr8)")
    n.add_argument("--image-size", default="640x360", metavar="WxH",
                   help="rendered image size in pixels (default 640x360)")
    n.add_argument("--calibration-out", metavar="CALIB.yaml", default=None,
                   help="with --render: write the rendered camera's tracking calibration "
                        "(CONTRACT §7 file) for sandswim track / the tracker node")
    n.add_argument("--effect", action="append", default=[], metavar="NAME=VALUE,...",
                   help="physics effect(s) to switch on; repeatable")
    n.add_argument("--duration", type=float, default=None, metavar="S",
                   help="stop simulating after S s of sim time (default: run until Ctrl-C)")
    n.add_argument("--physics", choices=("rft", "dem"), default=None,
                   help="physics backend (default: medium.model of the config); dem needs a "
                        "prepared bed (--bed or medium.bed) and --mode fast to keep up")
    n.add_argument("--bed", metavar="BED.npz", default=None,
                   help="with --physics dem: the prepared bed (python -m sim_node.dem.prepare)")
    n.set_defaults(func=run_node)


# --------------------------------------------------------------------------------------------
# Batch
# --------------------------------------------------------------------------------------------
def bag_name(frequency: float) -> str:
    return f"sim_f{frequency:.3f}Hz.mcap"


def eta_fit(runs: list[dict]) -> dict:
    """:func:`sandswim_core.measures.eta_fit` of the runs' summaries."""
    from sandswim_core.measures import eta_fit as fit

    return fit([r["frequency"] for r in runs], [r["speed"] for r in runs],
               [r["wavelength"] for r in runs])


def simulate_sweep(cfg, frequencies, cycles: int = 3, physics: str | None = None, effects=(),
                   out: Path | None = None, bags: bool = True, dt: float | None = None,
                   progress: bool = True) -> dict:
    """Simulate each frequency, write bags (if ``bags``) and ``summary.json`` into ``out``.

    Returns the summary dict (also written): ``runs`` (one dict per frequency) and ``fit``.
    Each run dict carries a ``_result`` entry (the SimResult) that is not written to JSON.
    """
    from tqdm import tqdm

    from sandswim_core.errors import UserError
    from sim_node.runs import run_duration, wave_commands
    from sim_node.metrics import run_metrics
    from sim_node.simulate import DEFAULT_DT, simulate, warm_up

    physics = physics or cfg.medium.model
    effects = list(effects)
    freqs = [float(f) for f in frequencies]
    for f in freqs:
        if not (0 < f <= 20 and math.isfinite(f)):
            raise UserError(f"--frequency {f:g}: must be in (0, 20] Hz")
    if not (isinstance(cycles, int) and 1 <= cycles <= 1000):
        raise UserError(f"--cycles {cycles!r}: must be a whole number in [1, 1000]")
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    if physics == "rft":
        warm_up(cfg)   # numba compile / cache load, kept out of wall_time_s
    if out is not None and bags:
        _warm_up_bag_writing()
    runs = []
    bar = tqdm(freqs, desc="sim-run", unit="run", file=sys.stderr, disable=not progress)
    for f in bar:
        bar.set_postfix_str(f"{f:g} Hz")
        duration = run_duration(cfg, f, cycles)
        ct, cm = wave_commands(cfg, f, duration)
        wall0 = time.perf_counter()
        res = simulate(cfg, ct, cm, effects=effects, physics=physics, t_end=duration,
                       dt=dt if dt is not None else DEFAULT_DT)
        wall = time.perf_counter() - wall0
        m = run_metrics(res, f, cfg.wave.ramp_cycles)
        entry = {"frequency": f, "speed": m.speed, "eta": m.eta, "wavelength": m.wavelength,
                 "torque_amplitude": m.torque_amplitude, "wall_time_s": wall,
                 "sim_time_s": res.sim_time_s, "lateral_speed": m.lateral_speed,
                 "amplitude": m.amplitude, "amplitude_ratio": m.amplitude_ratio,
                 "torque_peak": m.torque_peak, "cycles": m.cycles,
                 "window_s": list(m.window_s), "max_residual": m.max_residual,
                 "realtime_factor": res.sim_time_s / wall if wall > 0 else None}
        if out is not None and bags:
            path = out / bag_name(f)
            b0 = time.perf_counter()
            counts = write_sim_bag(path, res, ct, cm, run_config_yaml(cfg, physics, effects, f))
            entry["bag"] = path.name
            entry["messages"] = counts
            entry["bag_wall_time_s"] = time.perf_counter() - b0
        log.info("%.3f Hz: v = %.4f m/s, eta = %.3f, lambda = %.3f m, peak torque %.3f N m, "
                 "%.1fx real time", f, m.speed, m.eta, m.wavelength, m.torque_peak,
                 entry["realtime_factor"] or 0.0)
        entry["_result"] = res
        entry["_commands"] = (ct, cm)
        runs.append(entry)
    summary = {"physics": physics, "effects": [e.to_dict() for e in effects],
               "cycles": cycles, "config": cfg.raw,
               "runs": runs, "fit": eta_fit(runs)}
    if out is not None:
        clean = dict(summary, runs=[{k: v for k, v in r.items() if not k.startswith("_")}
                                    for r in runs])
        (out / "summary.json").write_text(json.dumps(clean, indent=2) + "\n")
    return summary


def run_node(args) -> int:
    from sandswim_core.errors import UserError
    from sim_node.effects import parse_effects

    from ._common import config_from_args

    cfg = config_from_args(args)
    effects = parse_effects(args.effect)
    try:
        w, h = (int(v) for v in args.image_size.lower().split("x"))
    except ValueError:
        raise UserError(f"--image-size {args.image_size!r}: expected WxH, e.g. 640x360") from None
    if not (16 <= w <= 4096 and 16 <= h <= 4096):
        raise UserError(f"--image-size {args.image_size}: each side must be in [16, 4096] px")
    if args.input == "serial" and not args.serial_link:
        raise UserError("--input serial needs --serial-link PATH (where the bridge connects)")
    if args.calibration_out and not args.render:
        raise UserError("--calibration-out needs --render (it describes the rendered camera)")
    if args.duration is not None and not args.duration > 0:
        raise UserError(f"--duration {args.duration:g}: must be > 0 s")
    from sim_node.node import main

    physics = args.physics or cfg.medium.model
    if args.bed and physics != "dem":
        raise UserError("--bed applies to --physics dem only")
    main(cfg, effects, mode=args.mode, input_=args.input, serial_link=args.serial_link,
         render=args.render, image_size=(w, h), duration=args.duration,
         calibration_out=args.calibration_out, physics=physics,
         physics_options={"bed": args.bed} if args.bed else None)
    return 0


def run(args) -> int:
    from sandswim_core.errors import UserError
    from sim_node.effects import parse_effects

    from ._common import config_from_args

    cfg = config_from_args(args)
    effects = parse_effects(args.effect)
    freqs = args.frequency if args.frequency else [cfg.wave.frequency]
    if args.dt is not None and not (1e-5 <= args.dt <= 0.02):
        raise UserError(f"--dt {args.dt:g}: must be in [1e-05, 0.02] s")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out}: exists and is not a directory")
    summary = simulate_sweep(cfg, freqs, cycles=args.cycles, physics=args.physics,
                             effects=effects, out=out, bags=not args.no_bags, dt=args.dt,
                             progress=not args.quiet)
    for r in summary["runs"]:
        amps = ", ".join(f"{a:.3f}" for a in r["torque_amplitude"])
        print(f"f = {r['frequency']:g} Hz: speed {r['speed']:.4f} m/s, eta {r['eta']:.3f}, "
              f"lambda {r['wavelength']:.3f} m, torque amplitudes [{amps}] N m, "
              f"{r['sim_time_s']:.2f} s simulated in {r['wall_time_s']:.2f} s"
              + (f" -> {r['bag']}" if "bag" in r else ""))
    if len(summary["runs"]) > 1:
        print(f"fit: speed = {summary['fit']['slope_m']:.4f} m * f, eta = {summary['fit']['eta']:.3f}")
    print(f"wrote {out / 'summary.json'}")
    return 0
