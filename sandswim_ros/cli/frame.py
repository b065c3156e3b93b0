"""``sandswim frame``: one 20 ms servo frame as the CD4017 counters receive it."""
from __future__ import annotations

import argparse
import json
import sys

from sandswim_core.errors import UserError

from ._common import add_config_arg

DESCRIPTION = """\
Turn joint angles (rad, joint_1..joint_N, head to tail) into one 20 ms servo frame: the pulse
width of every servo (us, from the calibration in the run config: centre, us/rad, direction,
offset, min/max) and the CD4017 timing: clock rising edges from the frame start (edge j starts
channel j+1), the reset that ends the last channel, the quiet gap until the next frame.

Pulses are clamped to each servo's [min_us, max_us]; clamped joints are listed (stderr, and
"clamped" in the JSON). NaN or inf angles are invalid and get the neutral pulse. A frame that
cannot fit (more than 9 channels on one counter, or pulses + gap over 20 ms) is refused with
what would fit. With more servos than fit one counter, several counters are used.
"""


def _angle_list(text: str) -> list[float]:
    try:
        return [float(t) for t in text.split(",") if t.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r}: must be comma-separated angles in rad, e.g. 0.1,-0.2,0,0,0,0") from None


def register(sub) -> None:
    p = sub.add_parser("frame", help="angles -> servo pulses and the CD4017 clock/reset schedule",
                       description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--angles", type=_angle_list, required=True, metavar="A1,...,AN",
                   help="joint angles in rad, joint_1 first; N = wave.motors of the config "
                        "(with a single calibration map any N from 1 to 36 works)")
    p.add_argument("--counters", type=int, default=None, metavar="K",
                   help="number of CD4017 counters, 1..4 (default: servo.counters of the config, "
                        "else the fewest that fit)")
    p.add_argument("--gap-us", type=int, default=None, metavar="US",
                   help="minimum quiet gap at the frame end, us, longer than any pulse "
                        "(default: servo.gap_us of the config, else 3000)")
    p.add_argument("--json", action="store_true",
                   help="print JSON: pulses_us, clock_edges_us, reset_us, frame_us, gap_us, "
                        "counters, clamped")
    add_config_arg(p)
    p.set_defaults(func=run)


def _config_for(args, n: int):
    from sandswim_core.config import load_config

    cfg = load_config(args.config)
    if len(cfg.servo.calibration) == n:
        return cfg
    if isinstance(cfg.raw["servo"]["calibration"], list):
        raise UserError(f"--angles has {n} values but the config calibrates "
                        f"{len(cfg.servo.calibration)} servos (servo.calibration list)")
    if not 1 <= n <= 36:
        raise UserError(f"--angles has {n} values: 1..36 servos (4 counters x 9) are supported")
    return cfg.with_changes(wave={"motors": n}, robot={"segments": n + 1})


def run(args) -> int:
    from servo_bridge.calibration import ServoCalibration
    from servo_bridge.cd4017 import layout_from_config, schedule_frame

    if not args.angles:
        raise UserError("--angles: give at least one angle (rad)")
    cfg = _config_for(args, len(args.angles))
    cal = ServoCalibration.from_config(cfg)
    layout = layout_from_config(cfg, counters=args.counters, gap_us=args.gap_us)
    res = cal.pulses(args.angles)
    sched = schedule_frame(res.pulses_us, layout)
    for c in res.clamped:
        print(f"sandswim frame: warning: {c.describe()}", file=sys.stderr)
    if args.json:
        out = sched.to_json_dict()
        out["angles_rad"] = [None if v != v or v in (float("inf"), float("-inf")) else v
                             for v in args.angles]
        out["clamped"] = [{"joint": c.joint, "requested_rad": str(c.requested_rad)
                           if c.reason == "not finite" else c.requested_rad,
                           "pulse_us": c.pulse_us, "reason": c.reason} for c in res.clamped]
        print(json.dumps(out))
        return 0
    print(f"frame {sched.frame_us} us, {layout.n_counters} counter(s), gap >= {layout.gap_us} us")
    for k, c in enumerate(sched.counters):
        print(f"counter {k}: reset at {c.reset_us} us, quiet gap {c.gap_us} us")
        for j, p, e in zip(c.joints, c.pulses_us, c.clock_edges_us):
            print(f"  joint_{j}: {args.angles[j - 1]:+.4f} rad -> {p} us, clock edge at {e} us")
    return 0
