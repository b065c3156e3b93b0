"""``sandswim wave``: Eq. 3 parameters, A/lambda and the commanded frames."""
from __future__ import annotations

import argparse
import math
import sys

from ._common import add_config_arg, finite_float

DESCRIPTION = """\
Print the travelling wave of Eq. 3, beta(i,t) = beta0*sin(2*pi*xi*i/N - 2*pi*f*t):
its amplitude beta0 (rad), the chain's A/lambda (CONTRACT §2 definition) and the peak joint
speed checked against the servo. Give the amplitude either directly (--amplitude, rad) or as
A/lambda (--amplitude-ratio), which is inverted through the chain kinematics.

With --frames K --csv, print K frames `t,joint_1..joint_N` at 20 ms spacing from t = 0 (no ramp),
exactly Eq. 3; the summary then goes to stderr so stdout stays a clean CSV.
"""


def register(sub) -> None:
    p = sub.add_parser("wave", help="Eq. 3: beta0 <-> A/lambda and the commanded frames",
                       description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--motors", type=int, default=None, metavar="N",
                   help="number of motors N, 1..199 (default: from the config, 6)")
    p.add_argument("--periods", type=finite_float, default=None, metavar="XI",
                   help="wave periods on the body xi, (0, 10] (default: config, 1.0)")
    p.add_argument("--frequency", type=finite_float, default=None, metavar="F",
                   help="wave frequency f in Hz, (0, 20] (default: config, 1.0)")
    amp = p.add_mutually_exclusive_group()
    amp.add_argument("--amplitude", type=finite_float, default=None, metavar="B0",
                     help="joint amplitude beta0 in rad, [0, pi/2]")
    amp.add_argument("--amplitude-ratio", type=finite_float, default=None, metavar="R",
                     help="body amplitude ratio A/lambda (e.g. 0.2), converted to beta0")
    p.add_argument("--frames", type=int, default=None, metavar="K", help="print K frames (20 ms apart)")
    p.add_argument("--csv", action="store_true", help="frames as CSV: t,joint_1..joint_N")
    p.add_argument("--allow-saturation", action="store_true",
                   help="allow a peak joint speed above the servo's rated speed")
    add_config_arg(p)
    p.set_defaults(func=run)


def resolve_wave(args):
    """The validated run config with the command-line wave applied (and its A/lambda)."""
    from sandswim_core.wave import amplitude_for_ratio, amplitude_ratio
    from sandswim_core.config import load_config

    cfg = load_config(args.config)
    wave = dict(cfg.raw["wave"])
    for key in ("motors", "periods", "frequency", "amplitude"):
        value = getattr(args, key)
        if value is not None:
            wave[key] = value
    robot = {"segments": wave["motors"] + 1} if args.motors is not None else {}
    if args.motors is not None and not 1 <= args.motors <= 199:
        from sandswim_core.errors import UserError
        raise UserError(f"--motors = {args.motors}: must be an integer in [1, 199]")
    # Validate motors/periods before the (kinematic) ratio inversion needs them.
    cfg = cfg.with_changes(wave=wave, robot=robot)
    if args.amplitude_ratio is not None:
        beta0 = amplitude_for_ratio(args.amplitude_ratio, cfg.wave.motors, cfg.wave.periods)
        cfg = cfg.with_changes(wave={"amplitude": beta0})
    ratio = amplitude_ratio(cfg.wave.amplitude, cfg.wave.motors, cfg.wave.periods)
    return cfg, ratio


def run(args) -> int:
    import numpy as np

    from controller.safety import check_wave, speed_limit
    from sandswim_core.wave import eq3
    from sandswim_core.constants import FRAME_PERIOD_S
    from sandswim_core.errors import UserError

    if args.csv and args.frames is None:
        raise UserError("--csv needs --frames K")
    if args.frames is not None and args.frames < 1:
        raise UserError(f"--frames = {args.frames}: must be >= 1")
    cfg, ratio = resolve_wave(args)
    w = cfg.wave
    peak = check_wave(w, cfg.servo, args.allow_saturation)
    summary = (f"beta0 = {w.amplitude:.4f} rad ({math.degrees(w.amplitude):.2f} deg)\n"
               f"A/lambda = {ratio:.4f}\n"
               f"N = {w.motors} motors, xi = {w.periods:g}, f = {w.frequency:g} Hz\n"
               f"peak joint speed = {peak:.3f} rad/s (servo limit {speed_limit(cfg.servo):.3f} rad/s "
               f"at {cfg.servo.supply_voltage:g} V)")
    if args.frames is None:
        print(summary)
        return 0
    t = np.arange(args.frames) * FRAME_PERIOD_S
    frames = eq3(t, w.motors, w.periods, w.frequency, w.amplitude)
    if args.csv:
        print(summary, file=sys.stderr)
        print(",".join(["t"] + [f"joint_{i}" for i in range(1, w.motors + 1)]))
        for ti, row in zip(t, frames):
            print(",".join(repr(float(v)) for v in (ti, *row)))
    else:
        print(summary)
        for ti, row in zip(t, frames):
            print(f"t = {ti:7.3f} s  " + " ".join(f"{v:+.4f}" for v in row))
    return 0
