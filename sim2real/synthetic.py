"""Synthetic "real" recordings (sim-to-sim): the simulator with a known effect plus tracking noise.

Used by the tests, ``bench/confusion.py`` and ``bench/diagnose_speed.py``: the recording is made
at the simulator's default fidelity (1 ms step), tracked at the camera rate, with Gaussian
tracking noise added; optionally a disturbance the effect library does not know (a sinusoidal
lateral wobble of the tracked markers) to check that the diagnosis says "unexplained".
"""
from __future__ import annotations

from typing import Iterable, Sequence

import numpy as np

from sandswim_core.config import RunConfig, default_config
from sim_node.effects import Effect
from sim_node.runs import run_duration, wave_commands
from sim_node.simulate import simulate

from .recording import Recording


def wobble(t: np.ndarray, amplitude: float, frequency: float, heading: float = 0.0) -> np.ndarray:
    """A lateral sinusoidal disturbance (T, 2) m: ``amplitude`` m at ``frequency`` Hz across
    the swimming direction ``heading`` (rad)."""
    a = amplitude * np.sin(2 * np.pi * frequency * t)
    return np.stack([-np.sin(heading) * a, np.cos(heading) * a], axis=1)


def make_recording(frequency: float, cycles: int = 3, effects: Iterable[Effect] = (),
                   noise: float = 0.0005, seed: int = 0, cfg: RunConfig | None = None,
                   wobble_amplitude: float = 0.0, wobble_frequency: float = 0.37,
                   name: str | None = None) -> Recording:
    """A recording of the wave at ``frequency`` Hz for the ramp + ``cycles`` cycles, simulated
    with ``effects`` (sim_node effects), tracked at ``camera.fps`` with Gaussian noise of
    ``noise`` m (per coordinate), plus an optional lateral wobble (m, Hz)."""
    cfg = (cfg or default_config()).with_changes(wave={"frequency": float(frequency)})
    duration = run_duration(cfg, frequency, cycles)
    ct, cm = wave_commands(cfg, frequency, duration)
    res = simulate(cfg, ct, cm, effects=list(effects), output_dt=1.0 / cfg.camera.fps,
                   t_end=duration)
    rng = np.random.default_rng(seed)
    head = res.head_xy + rng.normal(0.0, noise, res.head_xy.shape)
    tail = res.tail_xy + rng.normal(0.0, noise, res.tail_xy.shape)
    if wobble_amplitude:
        w = wobble(res.t, wobble_amplitude, wobble_frequency, cfg.robot.start.heading)
        head, tail = head + w, tail + w
    label = name or f"f{frequency:g}Hz"
    return Recording(label, cfg, ct, cm, res.t, head, res.t.copy(), tail,
                     meta={"frequency": float(frequency),
                           "truth": [e.to_dict() for e in effects]})


def make_recordings(frequencies: Sequence[float] = (1.0, 1.5, 2.0), cycles: int = 3,
                    effects: Iterable[Effect] = (), noise: float = 0.0005, seed: int = 0,
                    **kw) -> list[Recording]:
    """One recording per frequency (different noise seeds)."""
    effects = list(effects)
    return [make_recording(f, cycles, effects, noise, seed * 1000 + k, **kw)
            for k, f in enumerate(frequencies)]


def make_tracked_recording(frequency: float, cycles: int = 3, effects: Iterable[Effect] = (),
                           seed: int = 0, cfg: RunConfig | None = None,
                           resolution: tuple[int, int] = (640, 360),
                           name: str | None = None) -> Recording:
    """End to end: simulate, render the overhead camera video (sim_node.render, camera at the
    default 1.5 m), run the tracker (tracking.pipeline) on the frames and return the tracked
    markers as the recording (the tracker's own noise and biases, no added noise)."""
    from sim_node.render import Camera, Renderer, RenderOptions  # noqa: PLC0415 - OpenCV
    from tracking import link  # noqa: PLC0415
    from tracking.calibration import from_mapping  # noqa: PLC0415
    from tracking.pipeline import track_frames  # noqa: PLC0415

    cfg = (cfg or default_config()).with_changes(wave={"frequency": float(frequency)})
    duration = run_duration(cfg, frequency, cycles)
    ct, cm = wave_commands(cfg, frequency, duration)
    res = simulate(cfg, ct, cm, effects=list(effects), output_dt=1.0 / cfg.camera.fps,
                   t_end=duration)
    cam = Camera.default_for(cfg).with_resolution(*resolution)
    ren = Renderer(cfg, cam, RenderOptions(seed=seed))
    calib = from_mapping(ren.calibration_dict())
    frames = ((float(t), ren.render(pose, float(t))) for t, pose in zip(res.t, res.segment_pose))
    times, obs, tracker = track_frames(frames, calib, cfg)
    out = {}
    for n in ("head", "tail"):
        px = np.array([[o.x, o.y] for o in obs[n]], float).reshape(-1, 2)
        st = np.array([o.status for o in obs[n]], dtype=object)
        world = np.full_like(px, np.nan)
        ok = np.all(np.isfinite(px), axis=1)
        world[ok] = calib.image_to_world(px[ok])
        world, st = link.fill_gaps(times, world, st, tracker.max_gap, tracker.max_predict)
        keep = np.all(np.isfinite(world), axis=1) & np.isin(st, (link.DETECTED,
                                                                  link.INTERPOLATED))
        out[n] = (times[keep], world[keep])
    label = name or f"f{frequency:g}Hz"
    return Recording(label, cfg, ct, cm, out["head"][0], out["head"][1], out["tail"][0],
                     out["tail"][1], meta={"frequency": float(frequency),
                                           "truth": [e.to_dict() for e in effects],
                                           "tracked": True})
