"""``sandswim sweep``: eta, speed and torque against one wave/robot parameter, on dask.distributed.

Each value is one task (a whole simulated wave run, RFT or DEM); tasks run on a
``dask.distributed`` cluster: a LocalCluster on this machine by default, or the scheduler at
``--scheduler ADDRESS`` (e.g. ``tcp://10.0.0.5:8786``, started with ``dask scheduler`` and
``dask worker`` on the machines that do the work; they need this package installed). Results
are collected into one table (``DIR/sweep.csv``, ``DIR/sweep.json``) and plot (``DIR/sweep.png``),
written by :mod:`sandswim_ros.reports.sweep`.
"""
from __future__ import annotations

import argparse
import math
import os
from pathlib import Path

from ._common import add_config_arg, config_from_args, float_list

PARAMETERS = {
    "frequency": "wave frequency f (Hz)",
    "amplitude": "wave amplitude beta0 (rad)",
    "amplitude-ratio": "A/lambda of the body shape (beta0 solved for it)",
    "segments": "number of rigid segments at fixed body length (motors = segments - 1); A/lambda "
                "held at the configured wave's (beta0 solved per N) unless --hold beta0",
    "periods": "wave periods on the body xi",
}


def register(sub) -> None:
    p = sub.add_parser(
        "sweep", help="eta/speed/torque against one parameter, on dask.distributed",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description=__doc__ + "\nParameters:\n" + "\n".join(f"  {k:16s} {v}" for k, v in PARAMETERS.items()))
    p.add_argument("--param", required=True, choices=sorted(PARAMETERS), help="what to vary")
    p.add_argument("--values", required=True, type=float_list, metavar="V1,V2,...",
                   help="the values (units as listed above; segments are whole numbers >= 2)")
    add_config_arg(p)
    p.add_argument("--physics", choices=("rft", "dem"), default="rft",
                   help="rft (seconds per run) or dem (hours per run; needs medium.bed)")
    p.add_argument("--cycles", type=int, default=3, help="whole cycles measured after the ramp (default 3)")
    p.add_argument("--scheduler", metavar="ADDRESS", default=None,
                   help="dask scheduler address; default: a LocalCluster on this machine")
    p.add_argument("--workers", type=int, default=None,
                   help="LocalCluster worker processes (default: one per core)")
    p.add_argument("--hold", choices=("amplitude-ratio", "beta0"), default="amplitude-ratio",
                   help="--param segments: hold the body shape's A/lambda (default; beta0 solved "
                        "for each N, pi/2 where N cannot reach it) or the joint amplitude beta0")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    p.set_defaults(func=run)


def configure(cfg, param: str, value: float, hold: str = "amplitude-ratio"):
    """The run configuration with ``param`` set to ``value`` (raises UserError if invalid).

    ``hold`` (segments only): "amplitude-ratio" keeps the configured wave's A/lambda (CONTRACT
    §2 measure) by solving beta0 for the new number of motors, as bench/rft_tables.py does
    (at the same beta0 a many-segment body bends too little per length, and a 15-segment body
    swims backwards); where N segments cannot reach it with beta0 <= pi/2, beta0 = pi/2.
    "beta0" keeps the joint amplitude."""
    from sandswim_core.errors import UserError

    if param == "frequency":
        return cfg.with_changes(wave={"frequency": value})
    if param == "amplitude":
        return cfg.with_changes(wave={"amplitude": value})
    if param == "periods":
        return cfg.with_changes(wave={"periods": value})
    if param == "amplitude-ratio":
        from sandswim_core.wave import amplitude_for_ratio
        beta0 = amplitude_for_ratio(value, cfg.wave.motors, cfg.wave.periods)
        return cfg.with_changes(wave={"amplitude": beta0})
    if param == "segments":
        n = int(round(value))
        if n != value or n < 2:
            raise UserError(f"segments = {value:g}: must be a whole number >= 2")
        if hold == "beta0":
            return cfg.with_changes(robot={"segments": n}, wave={"motors": n - 1})
        if hold != "amplitude-ratio":
            raise UserError(f"--hold {hold!r}: must be amplitude-ratio or beta0")
        from sandswim_core.wave import amplitude_for_ratio, amplitude_ratio
        ratio = amplitude_ratio(cfg.wave.amplitude, cfg.wave.motors, cfg.wave.periods)
        try:
            beta0 = amplitude_for_ratio(ratio, n - 1, cfg.wave.periods)
        except UserError:
            beta0 = math.pi / 2
        return cfg.with_changes(robot={"segments": n}, wave={"motors": n - 1, "amplitude": beta0})
    raise UserError(f"--param {param!r}: must be one of {', '.join(PARAMETERS)}")


def run_one(cfg_yaml: str, param: str, value: float, physics: str, cycles: int,
            hold: str = "amplitude-ratio") -> dict:
    """One sweep point (runs on a dask worker): the run's metrics as a dict (with the beta0 it
    ran at and, for DEM, the contact law)."""
    import time

    import numba

    from sandswim_core.config import parse_yaml
    from sim_node.runs import run_wave

    cfg = configure(parse_yaml(cfg_yaml), param, value, hold)
    t0 = time.perf_counter()
    _, m = run_wave(cfg, cycles=cycles, physics=physics)
    d = m.to_dict()
    return {"param": param, "value": value, "physics": physics, "beta0": cfg.wave.amplitude,
            "dem_law": dem_law(cfg) if physics == "dem" else "", "frequency": d["frequency"],
            "speed": d["speed"], "eta": d["eta"], "wavelength": d["wavelength"],
            "amplitude_ratio": d["amplitude_ratio"], "torque_peak": d["torque_peak"],
            "wall_time_s": time.perf_counter() - t0,
            "numba_threads": numba.config.NUMBA_NUM_THREADS}


def dem_law(cfg) -> str:
    """Name of the DEM contact law the run config selects (``dem: {params: ...}``)."""
    from sim_node.dem import DemParams
    from sim_node.dem.swim import contact_overrides

    return DemParams().replace(**contact_overrides(cfg.extra.get("dem") or {})).law_name


def run(args) -> int:
    from dask.distributed import Client, LocalCluster, as_completed
    from tqdm import tqdm

    from sandswim_core.errors import UserError
    from sandswim_ros.reports.sweep import write_outputs

    cfg = config_from_args(args)
    for v in args.values:  # validate every point here, before any worker starts
        configure(cfg, args.param, v, args.hold)
    if args.physics == "dem":
        dem_law(cfg)  # the contact law, checked before any worker starts
    if args.cycles < 1:
        raise UserError(f"--cycles {args.cycles}: must be >= 1")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.scheduler:
        client = Client(args.scheduler)
        cluster = None
    else:
        # the cores shared out: a DEM run's threads meet at barriers every step, and workers
        # whose threads outnumber the cores would keep stalling each other
        numba_threads = max(1, (os.cpu_count() or 1) // args.workers)
        cluster = LocalCluster(n_workers=args.workers, threads_per_worker=1, processes=True,
                               dashboard_address=None,
                               env={"NUMBA_NUM_THREADS": str(numba_threads)})
        client = Client(cluster)
    try:
        futures = [client.submit(run_one, cfg.to_yaml(), args.param, v, args.physics, args.cycles,
                                 args.hold, pure=False) for v in args.values]
        rows = []
        for fut in tqdm(as_completed(futures), total=len(futures), desc="sweep", unit="run"):
            rows.append(fut.result())
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    rows.sort(key=lambda r: r["value"])
    write_outputs(rows, PARAMETERS[args.param], out)
    for r in rows:
        print(f"{args.param} = {r['value']:g}: eta = {r['eta']:.3f}, speed = {r['speed']:.4f} m/s, "
              f"peak torque = {r['torque_peak']:.3f} N m")
    print(f"wrote {out / 'sweep.csv'}, {out / 'sweep.json'}, {out / 'sweep.png'}")
    return 0
