"""Live tracking coverage of `sandswim run --robot sim` (issue 20, "Must show").

Runs the whole hardware-in-the-loop graph (controller -> bridge -> pty -> emulated
microcontroller -> simulated robot -> rendered camera -> tracker -> recorder) for
``--duration`` s at ``--frequency`` Hz, then reads the bag and counts, over the camera frames
(``/camera/image_raw`` header stamps), those in which both markers are in view (the simulated
S1 and S7 centres, from ``/sim/segment_poses`` at the frame's stamp, inside the container: the
simulated camera frames the whole container) and, of those, the ones for which the tracker
published ``/tracking/head`` and ``/tracking/tail`` with that stamp, and how far (mm) the
published points lie from the simulated markers.

    .venv/bin/python bench/tracking_live.py [--duration 25] [--frequency 0.25] [--json OUT]
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sandswim_core.config import default_config  # noqa: E402
from sandswim_ros import topics as T  # noqa: E402
from sandswim_ros.bag import BagReader  # noqa: E402
from sandswim_ros.msgconv import stamp_to_ns  # noqa: E402
from sandswim_core.constants import CONTAINER_LENGTH_M as CONTAINER_LENGTH  # noqa: E402
from sandswim_core.constants import CONTAINER_WIDTH_M as CONTAINER_WIDTH  # noqa: E402


def _stamp(msg) -> int:
    return stamp_to_ns(msg.header.stamp)


def analyse(bag: Path) -> dict:
    """Coverage figures of one recorded run (see the module docstring)."""
    r = BagReader(bag)
    cam = sorted(_stamp(m) for _, m, _ in r.messages([T.CAMERA_IMAGE]))
    seg_t, seg_xy = [], []
    for _, m, _ in r.messages([T.SIM_SEGMENT_POSES]):
        seg_t.append(_stamp(m))
        seg_xy.append([(m.poses[0].position.x, m.poses[0].position.y),
                       (m.poses[-1].position.x, m.poses[-1].position.y)])
    seg_t, seg_xy = np.asarray(seg_t), np.asarray(seg_xy, float)
    tracked = {}
    for name, topic in (("head", T.TRACKING_HEAD), ("tail", T.TRACKING_TAIL)):
        tracked[name] = {_stamp(m): (m.point.x, m.point.y) for _, m, _ in r.messages([topic])}
    in_view = both = 0
    err = {"head": [], "tail": []}
    for t in cam:
        if not len(seg_t):
            break
        k = int(np.argmin(np.abs(seg_t - t)))
        if abs(int(seg_t[k]) - t) > 20_000_000:
            continue                          # no ground truth within 20 ms
        xy = seg_xy[k]
        if not np.all((xy[:, 0] >= 0) & (xy[:, 0] <= CONTAINER_LENGTH) & (xy[:, 1] >= 0)
                      & (xy[:, 1] <= CONTAINER_WIDTH)):
            continue
        in_view += 1
        if t in tracked["head"] and t in tracked["tail"]:
            both += 1
            for j, name in enumerate(("head", "tail")):
                err[name].append(float(np.hypot(*(np.asarray(tracked[name][t]) - xy[j]))))
    return {"camera_frames": len(cam), "frames_in_view": in_view, "both_published": both,
            "fraction": both / in_view if in_view else None,
            "median_error_mm": {n: (float(np.median(e)) * 1000 if e else None)
                                for n, e in err.items()},
            "p95_error_mm": {n: (float(np.percentile(e, 95)) * 1000 if e else None)
                             for n, e in err.items()}}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=25.0, help="s of graph run")
    ap.add_argument("--frequency", type=float, default=0.25, help="wave frequency, Hz")
    ap.add_argument("--json", default=None, help="also write the figures here")
    ap.add_argument("--keep", default=None, help="keep the bag and logs in this directory")
    args = ap.parse_args(argv)
    out = Path(args.keep or tempfile.mkdtemp(prefix="tracking-live-"))
    out.mkdir(parents=True, exist_ok=True)
    cfg = default_config().with_changes(wave={"frequency": args.frequency})
    (out / "run.yaml").write_text(cfg.to_yaml())
    bag = out / "run.mcap"
    cmd = [str(Path(sys.executable).with_name("sandswim")), "run", "--robot", "sim",
           "--config", str(out / "run.yaml"), "--record", str(bag),
           "--duration", str(args.duration), "--log-dir", str(out / "logs")]
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        print(res.stdout[-2000:], res.stderr[-2000:], file=sys.stderr)
        return res.returncode
    fig = analyse(bag)
    fig.update(duration_s=args.duration, frequency_hz=args.frequency, command=" ".join(cmd))
    print(json.dumps(fig, indent=1))
    if args.json:
        Path(args.json).write_text(json.dumps(fig, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
