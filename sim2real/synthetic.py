"""Synthetic "real" recordings (sim-to-sim): the simulator with a known effect plus tracking noise.

Used by the tests, ``bench/confusion.py`` and ``bench/diagnose_speed.py``: the recording is made
with a 1 ms step (:data:`TRUTH_DT`, finer than the diagnosis' 2 ms fits and the simulator's
4 ms default), tracked at the camera rate, with Gaussian tracking noise added; optionally a
disturbance the effect library does not know (a sinusoidal lateral wobble of the tracked
markers) to check that the diagnosis says "unexplained"; or commands executed differently from
those sent (``command_transform``).
"""
from __future__ import annotations

from typing import Iterable, Sequence

import numpy as np

from sandswim_core.config import RunConfig, default_config
from sim_node.effects import Effect
from sim_node.runs import run_duration, wave_commands
from sim_node.simulate import simulate

from .recording import Recording

#: Integration step (s) of the synthetic "real" robot: finer than the diagnosis' fits (2 ms),
#: as a real robot is continuous. Not the simulator's default (4 ms): its step quantises when
#: commands take effect (a 44.9 ms latency acts at 48 ms), so the "truth" would differ from
#: the effect's nominal parameters by up to a step.
TRUTH_DT = 0.001


def wobble(t: np.ndarray, amplitude: float, frequency: float, heading: float = 0.0) -> np.ndarray:
    """A lateral sinusoidal disturbance (T, 2) m: ``amplitude`` m at ``frequency`` Hz across
    the swimming direction ``heading`` (rad)."""
    a = amplitude * np.sin(2 * np.pi * frequency * t)
    return np.stack([-np.sin(heading) * a, np.cos(heading) * a], axis=1)


def make_recording(frequency: float, cycles: int = 3, effects: Iterable[Effect] = (),
                   noise: float = 0.0005, seed: int = 0, cfg: RunConfig | None = None,
                   wobble_amplitude: float = 0.0, wobble_frequency: float = 0.37,
                   name: str | None = None, command_transform=None,
                   dt: float = TRUTH_DT) -> Recording:
    """A recording of the wave at ``frequency`` Hz for the ramp + ``cycles`` cycles, simulated
    with ``effects`` (sim_node effects), tracked at ``camera.fps`` with Gaussian noise of
    ``noise`` m (per coordinate), plus an optional lateral wobble (m, Hz).
    ``command_transform(ct, cm) -> (ct', cm')``: what the simulated robot executes instead of
    the commands sent (the recording keeps the sent ones): a deviation made outside the
    simulator's effect hooks (bench/confusion.py's one-joint cases). ``dt``: integration step
    (s) of the "real" robot (:data:`TRUTH_DT`)."""
    cfg = (cfg or default_config()).with_changes(wave={"frequency": float(frequency)})
    duration = run_duration(cfg, frequency, cycles)
    ct, cm = wave_commands(cfg, frequency, duration)
    st, sm = command_transform(ct, cm) if command_transform is not None else (ct, cm)
    res = simulate(cfg, st, sm, effects=list(effects), output_dt=1.0 / cfg.camera.fps,
                   t_end=duration, dt=dt)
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


def render_run(frequency: float, cycles: int = 3, effects: Iterable[Effect] = (),
               seed: int = 0, cfg: RunConfig | None = None,
               resolution: tuple[int, int] = (480, 270)):
    """Simulate the wave at ``frequency`` with ``effects`` and render the overhead camera
    (sim_node.render, default camera 1.5 m above the container, one frame per camera period).
    Returns (cfg, commands_t, commands, frames [(t, BGR image)], calibration mapping of
    CONTRACT §7)."""
    from sim_node.render import Camera, Renderer, RenderOptions  # noqa: PLC0415 - OpenCV

    cfg = (cfg or default_config()).with_changes(wave={"frequency": float(frequency)})
    duration = run_duration(cfg, frequency, cycles)
    ct, cm = wave_commands(cfg, frequency, duration)
    res = simulate(cfg, ct, cm, effects=list(effects), output_dt=1.0 / cfg.camera.fps,
                   t_end=duration)
    ren = Renderer(cfg, Camera.default_for(cfg).with_resolution(*resolution),
                   RenderOptions(seed=seed))
    frames = [(float(t), ren.render(pose, float(t))) for t, pose in zip(res.t, res.segment_pose)]
    return cfg, ct, cm, frames, ren.calibration_dict()

