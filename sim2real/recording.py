"""Recordings as plain arrays: what the diagnosis compares the model against.

A :class:`Recording` is one run of the robot: its run configuration, the joint commands that
were sent and the tracked head and tail marker positions (container frame, metres). It carries
no ROS types, so the diagnosis core is testable without bags; the CLI builds recordings from
bags with :func:`from_run_data` (any object with ``load_run``'s ``RunData`` fields).

Times in s (commands and tracking on the same clock, t = 0 at the first command), positions in m.
"""
from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field

import numpy as np

from sandswim_core.config import RunConfig, from_mapping, load_preset
from sandswim_core.errors import UserError


class RecordingError(UserError, ValueError):
    """A recording cannot be diagnosed (too short, no tracking, inconsistent arrays)."""


@dataclass
class Recording:
    """One run: config, commands (K,) s / (K, N) rad, head and tail marker tracks (H,) s / (H, 2) m."""

    name: str
    config: RunConfig
    commands_t: np.ndarray
    commands: np.ndarray
    head_t: np.ndarray
    head: np.ndarray
    tail_t: np.ndarray
    tail: np.ndarray
    source: str = ""
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.commands_t = np.asarray(self.commands_t, float).reshape(-1)
        self.commands = np.asarray(self.commands, float)
        self.head_t = np.asarray(self.head_t, float).reshape(-1)
        self.tail_t = np.asarray(self.tail_t, float).reshape(-1)
        self.head = np.asarray(self.head, float)[:, :2]
        self.tail = np.asarray(self.tail, float)[:, :2]
        check_recording(self)

    @property
    def n_joints(self) -> int:
        return int(self.commands.shape[1])

    @property
    def frequency(self) -> float:
        """Wave frequency (Hz): the config's, checked against the commands' dominant frequency."""
        return float(self.meta.get("frequency") or command_frequency(self))

    @property
    def duration(self) -> float:
        """Seconds covered by the tracking."""
        return float(min(self.head_t[-1], self.tail_t[-1]))


def check_recording(rec: Recording) -> None:
    """Raise :class:`RecordingError` (one line) when ``rec`` cannot be diagnosed."""
    n = rec.config.wave.motors
    if rec.commands.ndim != 2 or rec.commands.shape != (rec.commands_t.size, n):
        raise RecordingError(f"{rec.name}: commands must be K x {n} for K command times, got "
                             f"{rec.commands.shape} and {rec.commands_t.shape}")
    for what, t, xy in (("head", rec.head_t, rec.head), ("tail", rec.tail_t, rec.tail)):
        if xy.shape != (t.size, 2):
            raise RecordingError(f"{rec.name}: {what} track must be H x 2 (x, y) for H times")
        if t.size < 20:
            raise RecordingError(f"{rec.name}: only {t.size} {what} tracking samples "
                                 f"(need >= 20 to estimate noise and fit)")
        ok = np.isfinite(t) & np.all(np.isfinite(xy), axis=1)
        if not ok.all():
            raise RecordingError(f"{rec.name}: {what} track has {int((~ok).sum())} non-finite "
                                 f"samples (drop lost samples before diagnosing)")
        if np.any(np.diff(t) <= 0):
            raise RecordingError(f"{rec.name}: {what} tracking times must be strictly increasing")
    if rec.commands_t.size < 10:
        raise RecordingError(f"{rec.name}: only {rec.commands_t.size} joint commands")


def command_frequency(rec: Recording) -> float:
    """The commands' wave frequency (Hz): the config's if the commands' spectral peak agrees
    within 10 %, else the spectral peak (a run recorded with a --frequency override)."""
    f_cfg = float(rec.config.wave.frequency)
    t = rec.commands_t
    dt = float(np.median(np.diff(t)))
    x = rec.commands[:, 0] - rec.commands[:, 0].mean()
    n = 1 << int(math.ceil(math.log2(max(8 * x.size, 256))))
    spec = np.abs(np.fft.rfft(x * np.hanning(x.size), n))
    freqs = np.fft.rfftfreq(n, dt)
    spec[0] = 0.0
    f_peak = float(freqs[int(np.argmax(spec))])
    if f_peak <= 0 or abs(f_peak - f_cfg) <= 0.1 * f_cfg:
        return f_cfg
    return f_peak


def from_run_data(run, name: str | None = None, frequency: float | None = None) -> Recording:
    """A :class:`Recording` from ``sandswim_ros.bag.load_run``'s ``RunData`` (duck-typed).

    Tracking samples with non-finite values are dropped (a tracker's lost points)."""
    if getattr(run, "head", None) is None or getattr(run, "tail", None) is None:
        raise RecordingError(f"{getattr(run, 'path', name)}: no /tracking/head + /tracking/tail "
                             f"in the bag (run the tracker on its video first)")
    label = name or (getattr(run, "path", None) and _stem(run.path)) or "run"

    def clean(t, xy):
        t = np.asarray(t, float)
        xy = np.asarray(xy, float)[:, :2]
        ok = np.isfinite(t) & np.all(np.isfinite(xy), axis=1)
        return t[ok], xy[ok]

    ht, h = clean(run.head_t, run.head)
    tt, tl = clean(run.tail_t, run.tail)
    meta = {"frequency": frequency} if frequency else {}
    return Recording(label, run.config, run.commands_t, run.commands, ht, h, tt, tl,
                     source=str(getattr(run, "path", "")), meta=meta)


def with_rft_medium(rec: Recording, preset: str | None = None) -> Recording:
    """``rec`` with the RFT medium the nominal model is to use.

    ``preset``: an RFT medium preset (sandswim_core/presets), which replaces the run config's
    medium; None keeps the config's, which must then be an RFT preset. A run recorded in DEM
    (``--physics dem``) names a DEM preset and a bed, which the RFT model cannot use: comparing
    it with RFT needs the RFT medium named (:class:`RecordingError` says so otherwise)."""
    if preset is None:
        medium = rec.config.medium
        model = load_preset(medium.preset).get("model", "rft")
        if model != "rft":
            raise RecordingError(
                f"{rec.name}: recorded with medium.preset {medium.preset!r} (a {model!r} "
                f"preset): name the RFT medium to compare it with (sandswim diagnose --medium "
                f"PRESET, e.g. plastic-6mm-reference or dem-calibrated)")
        return rec
    model = load_preset(preset).get("model", "rft")   # ConfigError if unknown
    if model != "rft":
        raise RecordingError(f"medium preset {preset!r} is a {model!r} preset: the RFT model "
                             f"needs an rft preset")
    raw = copy.deepcopy(dict(rec.config.raw))
    raw["medium"] = {"model": "rft", "preset": preset}   # replaced whole: no DEM bed left in it
    cfg = from_mapping(raw, merge_defaults=False)
    return Recording(rec.name, cfg, rec.commands_t, rec.commands, rec.head_t, rec.head,
                     rec.tail_t, rec.tail, source=rec.source, meta=dict(rec.meta))


def _stem(path) -> str:
    s = str(path).rstrip("/").split("/")[-1]
    return s[:-5] if s.endswith(".mcap") else s
