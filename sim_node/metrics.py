"""Swimming measures of a simulated (or tracked) run: speed, wavelength, eta, torque amplitudes.

CONTRACT §2: v = forward speed of the body position (net displacement over whole cycles after the
ramp, divided by their duration); lambda from the chain shape (joint and end points, principal
axis of the points, cycle average); ``eta = v / (f * lambda)``.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from sandswim_core import measures
from sandswim_core.errors import UserError
from sandswim_core.kinematics import cycle_shape
from sandswim_core.measures import Window, wave_efficiency, whole_cycle_speed
from sandswim_core.wave import CYCLE_SAMPLES

from .robot import SimResult


def analysis_window(t: np.ndarray, frequency: float, ramp_cycles: float) -> Window:
    """The whole cycles after the ramp that fit in the samples ``t`` (s); at least one."""
    win = measures.analysis_window(float(t[-1]), frequency, ramp_cycles)
    if win.cycles < 1:
        span = float(t[-1]) - win.t0
        raise UserError(f"run too short for the measures: {span:.3f} s after the ramp holds no "
                        f"whole cycle at {frequency:g} Hz (need >= {1 / frequency:.3f} s)")
    return win


def _at(t: np.ndarray, y: np.ndarray, tq: float) -> np.ndarray:
    """Linear interpolation of samples ``y`` (T, ...) at time ``tq``."""
    i = int(np.clip(np.searchsorted(t, tq), 1, t.size - 1))
    a = (tq - t[i - 1]) / (t[i] - t[i - 1])
    return (1 - a) * y[i - 1] + a * y[i]


def forward_speed(t: np.ndarray, body_xy: np.ndarray, heading: np.ndarray,
                  win: Window) -> tuple[float, float]:
    """(forward, lateral) speed (m/s) of the body over the window: net displacement projected on
    the mean heading in the window and on its left normal, divided by the duration."""
    d = _at(t, body_xy, win.t1) - _at(t, body_xy, win.t0)
    sel = (t >= win.t0) & (t <= win.t1)
    hm = float(np.mean(heading[sel]))
    return whole_cycle_speed(d, hm, win.t1 - win.t0)


def chain_points(seg_pose: np.ndarray, seg_len: float) -> np.ndarray:
    """Joint and end points (T, N+2, 2) of a chain from its segment centre poses (T, N+1, 3)."""
    c = seg_pose[..., :2]
    u = np.stack([np.cos(seg_pose[..., 2]), np.sin(seg_pose[..., 2])], axis=-1)
    front = c + 0.5 * seg_len * u          # head-side end of each segment
    back = c - 0.5 * seg_len * u
    return np.concatenate([front, back[..., -1:, :]], axis=-2)


#: Shapes sampled per cycle for the cycle averages of A and lambda (as the commanded shape).
SHAPE_SAMPLES_PER_CYCLE = CYCLE_SAMPLES


def shape_measures(seg_pose: np.ndarray, seg_len: float, periods: float, t: np.ndarray,
                   win: Window) -> dict[str, float]:
    """Cycle-averaged A (m), lambda (m), A/lambda of the simulated shape in the window
    (at most SHAPE_SAMPLES_PER_CYCLE evenly spaced samples per cycle)."""
    idx = np.flatnonzero((t >= win.t0) & (t < win.t1))
    want = SHAPE_SAMPLES_PER_CYCLE * win.cycles
    if idx.size > want:
        idx = idx[np.round(np.linspace(0, idx.size - 1, want, endpoint=False)).astype(int)]
    return cycle_shape(chain_points(seg_pose[idx], seg_len), periods)


def torque_amplitude(t: np.ndarray, torque: np.ndarray, win: Window) -> np.ndarray:
    """Per joint: half the peak-to-peak torque (N m) over the window (amplitude of a sinusoid)."""
    sel = (t >= win.t0) & (t <= win.t1)
    tq = torque[sel]
    return 0.5 * (tq.max(axis=0) - tq.min(axis=0))


@dataclass(frozen=True)
class RunMetrics:
    """Measures of one run (units: Hz, m/s, m, N m, s)."""

    frequency: float
    speed: float
    lateral_speed: float
    eta: float
    wavelength: float
    amplitude: float
    amplitude_ratio: float
    torque_amplitude: list
    torque_peak: float
    cycles: int
    window_s: tuple
    max_residual: float

    def to_dict(self) -> dict:
        return asdict(self)


def run_metrics(res: SimResult, frequency: float | None = None,
                ramp_cycles: float | None = None) -> RunMetrics:
    """Speed, wavelength, eta and torque amplitudes of a simulated wave run (CONTRACT §2)."""
    cfg = res.cfg
    f = float(frequency if frequency is not None else cfg.wave.frequency)
    ramp = float(ramp_cycles if ramp_cycles is not None else cfg.wave.ramp_cycles)
    win = analysis_window(res.t, f, ramp)
    v, vlat = forward_speed(res.t, res.body_xy, res.heading, win)
    shape = shape_measures(res.segment_pose, cfg.robot.segment_length, cfg.wave.periods, res.t, win)
    amp = torque_amplitude(res.t, res.torque, win)
    sel = (res.t >= win.t0) & (res.t <= win.t1)
    lam = shape["wavelength"]
    return RunMetrics(
        frequency=f, speed=float(v), lateral_speed=float(vlat), eta=float(wave_efficiency(v, f, lam)),
        wavelength=lam, amplitude=shape["amplitude"], amplitude_ratio=shape["ratio"],
        torque_amplitude=[float(a) for a in amp],
        torque_peak=float(np.abs(res.torque[sel]).max()), cycles=win.cycles,
        window_s=(win.t0, win.t1), max_residual=float(res.residual.max()))
