"""The 20 ms servo frame as CD4017 decade counters need it (REFERENCE.md, docs/serial_protocol.md §6).

One counter per clock line. After a reset the counter sits at Q0 (idle, unconnected). Each rising
clock edge advances it, so with pulses p1..pk on a counter::

    clock edge 0 at t = 0                 Q1 high: channel 1 starts (frame start)
    clock edge j at t = p1 + ... + pj     Q_j low, Q_j+1 high        (j = 1 .. k-1)
    reset       at t = p1 + ... + pk      Q_k low, back to Q0: the quiet (sync) gap starts

and the next frame starts ``frame_us`` (20 ms) after this one. The interval between consecutive
edges (the last one ending at the reset) is exactly the channel's pulse width. Q0 is idle, so at
most 9 servo channels fit on one counter; the quiet gap ``frame_us - sum(p)`` must be at least
``gap_us`` and longer than any pulse (it is how a receiver finds the frame start). Several
counters run in parallel, each on its own clock line, sharing the frame start.

:func:`plan_layout` checks the worst case (every pulse at its maximum) and refuses a layout that
cannot fit, saying how many counters or which pulse range would; :func:`schedule_frame` builds the
edge times of one frame and checks it again.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

from sandswim_core.constants import CD4017_MAX_CHANNELS, FRAME_PERIOD_NS
from sandswim_core.errors import SafetyError

FRAME_US = FRAME_PERIOD_NS // 1000     # 20000 us
DEFAULT_GAP_US = 3000                  # several ms, longer than any HSR-5980SG pulse (<= 2400 us)
RESET_WIDTH_US = 10                    # reset pulse width (CD4017 needs >= 0.3 us at 5 V)
CLOCK_HIGH_US = 5                      # clock pulse high time (CD4017 needs >= 0.2 us at 5 V)
MAX_COUNTERS = 4


class FrameCapacityError(SafetyError):
    """A frame or layout that cannot be produced within one 20 ms period."""


def channels_per_counter(max_pulse_us: float, gap_us: float = DEFAULT_GAP_US,
                         frame_us: float = FRAME_US) -> int:
    """How many channels of up to ``max_pulse_us`` fit on one counter (<= 9)."""
    return max(0, min(CD4017_MAX_CHANNELS, int((frame_us - gap_us) // max_pulse_us)))


@dataclass(frozen=True)
class CounterLayout:
    """Which joints go on which counter, and the timing limits every frame must meet."""

    counter_channels: tuple[int, ...]      # channels on counter 0, 1, ... (joint order)
    max_pulse_us: int                      # worst-case pulse the layout was checked for
    gap_us: int = DEFAULT_GAP_US
    frame_us: int = FRAME_US

    @property
    def n_channels(self) -> int:
        return sum(self.counter_channels)

    @property
    def n_counters(self) -> int:
        return len(self.counter_channels)

    def counter_slices(self) -> list[slice]:
        out, start = [], 0
        for k in self.counter_channels:
            out.append(slice(start, start + k))
            start += k
        return out


def _split(n: int, counters: int) -> tuple[int, ...]:
    """n channels over ``counters`` counters as evenly as possible, earlier counters fuller."""
    base, extra = divmod(n, counters)
    return tuple(base + (1 if i < extra else 0) for i in range(counters))


def plan_layout(n_channels: int, max_pulse_us: float, gap_us: float = DEFAULT_GAP_US,
                frame_us: float = FRAME_US, counters: int | None = None) -> CounterLayout:
    """The counter layout for ``n_channels`` servos whose pulses never exceed ``max_pulse_us``.

    ``counters=None`` picks the fewest counters that fit. Raises :class:`FrameCapacityError`
    with what would fit when the frame cannot be produced.
    """
    max_pulse_us = int(math.ceil(max_pulse_us))
    gap_us, frame_us = int(gap_us), int(frame_us)
    if n_channels < 1:
        raise FrameCapacityError(f"{n_channels} channels: a frame needs at least one servo")
    if gap_us <= max_pulse_us:
        raise FrameCapacityError(
            f"quiet gap {gap_us} us must be longer than the longest pulse {max_pulse_us} us "
            f"(it marks the frame start); use a gap of at least {max_pulse_us + 1} us")
    per = channels_per_counter(max_pulse_us, gap_us, frame_us)
    if per < 1:
        raise FrameCapacityError(
            f"a {max_pulse_us} us pulse plus the {gap_us} us gap does not fit in a {frame_us} us "
            f"frame; limit pulses to <= {frame_us - gap_us} us")
    needed = math.ceil(n_channels / per)
    if counters is None:
        counters = needed
    if counters < 1 or counters > MAX_COUNTERS:
        raise FrameCapacityError(f"{counters} counters: 1..{MAX_COUNTERS} are supported "
                                 f"({n_channels} channels need {needed})")
    if counters < needed:
        on_one = math.ceil(n_channels / counters)
        why = (f"at most {CD4017_MAX_CHANNELS} channels per counter (Q0 is idle)"
               if on_one > CD4017_MAX_CHANNELS else
               f"{on_one} pulses of up to {max_pulse_us} us plus the {gap_us} us gap exceed "
               f"the {frame_us} us frame")
        hint = f"use {needed} counters"
        if on_one <= CD4017_MAX_CHANNELS:
            fit = (frame_us - gap_us) // on_one
            hint += f", or limit pulses to <= {fit} us"
        raise FrameCapacityError(
            f"{n_channels} channels do not fit on {counters} CD4017 counter"
            f"{'s' if counters > 1 else ''}: {why}; {hint} (at most {per} channels of up to "
            f"{max_pulse_us} us fit one counter)")
    return CounterLayout(_split(n_channels, counters), max_pulse_us, gap_us, frame_us)


@dataclass(frozen=True)
class CounterSchedule:
    """One counter's edges in one frame (us from the frame start)."""

    joints: tuple[int, ...]            # 1-based joint numbers on this counter, in output order
    pulses_us: tuple[int, ...]
    clock_edges_us: tuple[int, ...]    # rising clock edges: edge j starts channel j+1
    reset_us: int                      # reset: ends the last channel
    gap_us: int                        # quiet gap until the next frame start

    def to_dict(self) -> dict:
        return {"joints": list(self.joints), "pulses_us": list(self.pulses_us),
                "clock_edges_us": list(self.clock_edges_us), "reset_us": self.reset_us,
                "gap_us": self.gap_us}


@dataclass(frozen=True)
class FrameSchedule:
    """All counters' edges for one frame."""

    pulses_us: tuple[int, ...]
    counters: tuple[CounterSchedule, ...]
    frame_us: int

    def to_json_dict(self) -> dict:
        """CONTRACT §7 fields; with several counters ``clock_edges_us``/``reset_us`` are per counter."""
        one = len(self.counters) == 1
        return {
            "pulses_us": list(self.pulses_us),
            "clock_edges_us": (list(self.counters[0].clock_edges_us) if one
                               else [list(c.clock_edges_us) for c in self.counters]),
            "reset_us": self.counters[0].reset_us if one else [c.reset_us for c in self.counters],
            "frame_us": self.frame_us,
            "gap_us": min(c.gap_us for c in self.counters),
            "counters": [c.to_dict() for c in self.counters],
        }


def frame_violation(pulses_us: Sequence[int], layout: CounterLayout) -> str | None:
    """Why ``pulses_us`` cannot be produced with ``layout`` (None if it can)."""
    if len(pulses_us) != layout.n_channels:
        return f"{len(pulses_us)} pulses for a layout of {layout.n_channels} channels"
    for c, sl in enumerate(layout.counter_slices()):
        p = [int(x) for x in pulses_us[sl]]
        if min(p) <= 0:
            return f"counter {c}: pulse {min(p)} us is not positive"
        gap = layout.frame_us - sum(p)
        if gap < layout.gap_us or gap <= max(p):
            return (f"counter {c}: pulses sum to {sum(p)} us, leaving a {gap} us gap; needs "
                    f">= {layout.gap_us} us and longer than the longest pulse {max(p)} us")
    return None


def schedule_frame(pulses_us: Sequence[int], layout: CounterLayout) -> FrameSchedule:
    """Clock edges and resets of one frame; :class:`FrameCapacityError` if it cannot fit."""
    pulses = tuple(int(p) for p in pulses_us)
    bad = frame_violation(pulses, layout)
    if bad:
        raise FrameCapacityError(f"frame cannot be produced: {bad}")
    counters = []
    for sl in layout.counter_slices():
        p = pulses[sl]
        edges, t = [], 0
        for w in p:
            edges.append(t)
            t += w
        joints = tuple(range(sl.start + 1, sl.stop + 1))
        counters.append(CounterSchedule(joints, p, tuple(edges), t, layout.frame_us - t))
    return FrameSchedule(pulses, tuple(counters), layout.frame_us)


def pulses_from_edges(clock_edges_us: Sequence[int], reset_us: int) -> list[int]:
    """Pulse widths a servo would see: consecutive edge intervals, the last one ending at reset."""
    e = list(clock_edges_us) + [reset_us]
    return [b - a for a, b in zip(e, e[1:])]


def layout_from_config(cfg, counters: int | None = None, gap_us: int | None = None) -> CounterLayout:
    """The layout for a RunConfig: worst case = the highest ``max_us`` of any servo.

    Optional ``servo.counters`` and ``servo.gap_us`` keys in the config (extra keys) override
    the automatic counter count and the default gap; explicit arguments override both.
    """
    extra = cfg.servo.extra
    counters = counters if counters is not None else extra.get("counters")
    gap_us = gap_us if gap_us is not None else extra.get("gap_us", DEFAULT_GAP_US)
    max_us = max(math.floor(c.max_us) for c in cfg.servo.calibration)
    return plan_layout(len(cfg.servo.calibration), max_us, gap_us, FRAME_US,
                       None if counters is None else int(counters))
