"""``sandswim warm``: compile the simulator's and tracker's numba kernels into the cache."""
from __future__ import annotations

import argparse
import sys
import time

DESCRIPTION = """\
Compile (or load) the numba kernels of the RFT simulator and of the tracker, so the first
`sandswim run`, `demo` or `sim-run` does not wait for the compiler. They are kept in the numba
cache directory ($NUMBA_CACHE_DIR, default ~/.cache/sandswim/numba, set by the package whatever
starts it); `make venv` runs this once. The DEM kernels compile on their first use.
"""


def register(sub) -> None:
    p = sub.add_parser("warm", help="compile the simulator and tracker kernels into the cache",
                       description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.set_defaults(func=run)


def warm_kernels(cfg=None) -> float:
    """Compile the kernels a live graph uses (simulator, tracker); returns the seconds taken."""
    from sandswim_core.config import default_config
    from sim_node.render import Camera, Renderer
    from sim_node.rft import RFTStepper
    from sim_node.simulate import warm_up
    from tracking import link, refine
    from tracking.calibration import from_mapping

    t0 = time.perf_counter()
    cfg = cfg or default_config()
    warm_up(cfg)
    pose = RFTStepper(cfg).sample()["segment_pose"][0]
    renderer = Renderer(cfg, Camera.default_for(cfg, width=320, height=180))
    img = renderer.render(pose, 0.0)
    tracker = link.FrameTracker(from_mapping(renderer.camera.calibration_dict(
        cfg.robot.mast_height)), cfg)
    for k in range(3):
        tracker.update(img, 0.01 * k)
    refine.warm()              # the silhouette fit only runs once a background is learned
    return time.perf_counter() - t0


def run(args) -> int:
    from sandswim_core import numba_cache_dir

    print(f"sandswim warm: compiling kernels into {numba_cache_dir()} ...", file=sys.stderr,
          flush=True)
    dt = warm_kernels()
    print(f"sandswim warm: done in {dt:.1f} s", file=sys.stderr)
    return 0
