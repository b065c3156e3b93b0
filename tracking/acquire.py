"""Finding the two markers without knowing their size, colour or brightness (issue 20).

A marker is what *moves with the body* over a static bed: :class:`Background` keeps a median
of frames sampled over time (the bed, the walls and the floor survive the median; the balls,
which swing with the undulation, do not), and :func:`moving_blobs` finds the ball-shaped
blobs of the difference to it at any scale (0.4-3 x the nominal marker, a connected-component
search on the smoothed difference, so its size is *measured*, not assumed). Thin things (the
mast, the tether wire) are opened away; blobs much larger than a ball (a hand) or elongated are
refused. Without a background yet (the first frames of a live stream) the caller falls back to
the spatial band-pass search of :mod:`.locate`.

:func:`choose_pair` then picks head and tail among the candidates by what a marker is: inside
the container as the calibration maps it, two balls of about the same size, at a head-tail
distance the body allows; a pair that does not stand out from the next best one is refused
(several equally good look-alikes) and the reason is kept, so the user is told why.
"""
from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass

import cv2
import numpy as np

from .camera import CONTAINER_LENGTH, CONTAINER_WIDTH

#: Range of ball radii searched, as multiples of the nominal (calibration/hint) radius.
SCALE_RANGE = (0.4, 3.0)
#: A pair must beat the best other pair by this factor of summed contrast to be chosen.
PAIR_MARGIN = 1.25
#: Colour distance (grey levels) from the background median beyond which a sample shows
#: something other than the bed at a pixel (see Background.unsure).
UNSURE_LEVEL = 20.0
#: Tolerance (m) on the container outline: the calibration is not perfect.
CONTAINER_TOL = 0.015

# Why acquisition failed in a frame (counted, reported in summary.json warnings).
NO_BACKGROUND = "no static background yet (the bed is learned from frames over time)"
NO_BLOB = "no moving blob of a plausible marker size"
OUTSIDE = "the only marker-sized blobs map outside the container"
NO_PAIR = "no two blobs at a head-tail distance the body allows"
AMBIGUOUS = "several equally good look-alike pairs"


@dataclass
class Blob:
    """A moving, ball-shaped blob: centre (px, full frame), radius (px), contrast (grey levels
    above the bed in the difference image), and its world position (m) when mapped."""

    x: float
    y: float
    radius: float
    contrast: float
    world: np.ndarray | None = None
    note: str = ""

    @property
    def xy(self) -> np.ndarray:
        return np.array([self.x, self.y])

    @property
    def strength(self) -> float:
        """Contrast x radius: a ball outweighs a fragment of wire of the same contrast."""
        return self.contrast * self.radius


class Background:
    """Median of frames sampled every ``every_s`` s (at most ``keep``), at ``factor``-times
    reduced resolution; ready once the samples span ``min_span_s``."""

    def __init__(self, factor: int = 1, every_s: float = 0.1, keep: int = 15,
                 min_span_s: float = 0.5, min_samples: int = 5):
        self.factor = max(1, int(factor))
        self.every_s, self.keep = every_s, keep
        self.min_span_s, self.min_samples = min_span_s, min_samples
        self.samples: list[tuple[float, np.ndarray]] = []
        self._median: np.ndarray | None = None
        self._new = 0                      # samples taken since the median was computed
        #: Brightness of the current frame relative to the background (set per frame).
        self.frame_gain: float | None = None
        self.image_shape: tuple[int, int] | None = None

    def _small(self, img: np.ndarray) -> np.ndarray:
        if self.factor == 1:
            return img
        h, w = img.shape[:2]
        return cv2.resize(img, (w // self.factor, h // self.factor), interpolation=cv2.INTER_AREA)

    def set_frame(self, img: np.ndarray) -> None:
        """Measure the current frame's brightness against the background (once per frame)."""
        if self._median is None:
            self.frame_gain = None
            return
        # Point samples of both at the same places (no resize of the whole frame: per frame).
        f = self.factor
        bg = self._median[::4, ::4]
        im = img[f // 2::4 * f, f // 2::4 * f][:bg.shape[0], :bg.shape[1]]
        self.frame_gain = brightness_gain(im, bg[:im.shape[0], :im.shape[1]])

    def offer(self, img: np.ndarray, t: float) -> None:
        """Keep ``img`` (time ``t`` s) as a sample if it is ``every_s`` after the last one."""
        if self.samples and t - self.samples[-1][0] < self.every_s:
            return
        self.image_shape = img.shape[:2]
        self.samples.append((t, self._small(img).copy()))
        if len(self.samples) > self.keep:
            # Thin out evenly rather than forget the oldest: a long span beats a recent one.
            self.samples.pop(1 if len(self.samples) > 2 else 0)
        self._new += 1

    @property
    def ready(self) -> bool:
        return (len(self.samples) >= self.min_samples
                and self.samples[-1][0] - self.samples[0][0] >= self.min_span_s)

    def image(self, refresh: bool = True) -> np.ndarray | None:
        """The median (uint8, reduced resolution), or None while not :attr:`ready`.

        The median is costly (~0.1-1 s at 1280 x 720): it is recomputed after 5 new samples
        only, and only when ``refresh`` (acquisition); tracking reuses the last one (the bed
        is static)."""
        if not self.ready:
            return None
        if self._median is None or (refresh and self._new >= 5):
            stack = np.stack([s for _, s in self.samples])
            self._median = np.median(stack, axis=0).astype(np.uint8)
            self._unsure = None
            self._new = 0
        return self._median

    def unsure(self, x0: int, y0: int, x1: int, y1: int) -> float:
        """Mean fraction, over full-resolution pixels [x0, x1) x [y0, y1), of the samples
        that disagree with the median (colour distance > :data:`UNSURE_LEVEL`).

        A marker passing a pixel is in a few samples only; something that stood still over
        much of the sampled time (a hand held over the bed) is in many, and where it was the
        median may be wrong: once it has gone, the bed seen again differs from the median
        there - a "ghost" that is not a marker."""
        if self.image(refresh=False) is None:
            return 0.0
        if getattr(self, "_unsure", None) is None:
            med = self._median.astype(np.float32)
            acc = np.zeros(med.shape[:2], np.float32)
            for _, s in self.samples:
                acc += difference(s, med, 1.0) > UNSURE_LEVEL
            self._unsure = acc / len(self.samples)
        f = self.factor
        patch = self._unsure[y0 // f:max(y1 // f, y0 // f + 1), x0 // f:max(x1 // f, x0 // f + 1)]
        return float(patch.mean()) if patch.size else 0.0


    def region(self, x0: int, y0: int, x1: int, y1: int) -> np.ndarray | None:
        """The background over full-resolution pixels [x0, x1) x [y0, y1) (upsampled)."""
        bg = self.image(refresh=False)
        if bg is None:
            return None
        f = self.factor
        if f == 1:
            return bg[y0:y1, x0:x1]
        big = cv2.resize(bg[y0 // f:(y1 + f - 1) // f + 1, x0 // f:(x1 + f - 1) // f + 1], None,
                         fx=f, fy=f, interpolation=cv2.INTER_LINEAR)
        ox, oy = x0 - (x0 // f) * f, y0 - (y0 // f) * f
        return big[oy:oy + (y1 - y0), ox:ox + (x1 - x0)]


def brightness_gain(img: np.ndarray, bg: np.ndarray) -> float:
    """Factor that brings ``img`` to the background's brightness (flicker, auto exposure),
    from the medians of sparse samples of both (the same pixels)."""
    la, lb = float(np.median(img[::7, ::7])), float(np.median(bg[::7, ::7]))
    return lb / la if la > 1 else 1.0


def difference(img: np.ndarray, bg: np.ndarray, gain: float | None = None) -> np.ndarray:
    """Colour distance (float32, grey levels) of ``img`` to ``bg`` after matching their
    brightness: ``|| img * gain - bg ||`` per pixel (``gain`` measured when not given)."""
    if gain is None:
        gain = brightness_gain(img, bg)
    a = img.astype(np.float32)
    b = bg.astype(np.float32)
    d = a * gain - b
    if d.ndim == 2:
        return np.abs(d)
    return cv2.sqrt(cv2.transform(d * d, np.ones((1, 3), np.float32)))


def inside_container(world: np.ndarray, tol: float = CONTAINER_TOL) -> bool:
    x, y = float(world[0]), float(world[1])
    return -tol <= x <= CONTAINER_LENGTH + tol and -tol <= y <= CONTAINER_WIDTH + tol


def moving_blobs(img: np.ndarray, background: Background, r_nominal: float,
                 max_n: int = 12) -> tuple[list[Blob], dict]:
    """Ball-shaped blobs that differ from the background, strongest first, and a count of
    the refused ones by reason (``{"thin": n, "large": n, "small": n}``)."""
    bg = background.image()
    refused: Counter = Counter()
    if bg is None:
        return [], dict(refused)
    fac = background.factor
    small = background._small(img)
    diff = difference(small, bg)
    r_lo = max(SCALE_RANGE[0] * r_nominal / fac, 0.8)
    r_hi = SCALE_RANGE[1] * r_nominal / fac
    sm = cv2.GaussianBlur(diff, (0, 0), max(0.5, 0.35 * r_lo))
    step = 4 if sm.size > 20000 else 2
    sample = sm[::step, ::step]
    med = float(np.median(sample))
    sig = max(1.4826 * float(np.median(np.abs(sample - med))), 1.0)
    thr = med + max(6.0 * sig, 10.0)
    raw = (sm > thr).astype(np.uint8)
    out: list[Blob] = []
    # Openings of growing size (a scale space of shape): a ball of radius r survives any
    # opening narrower than itself, the mast and the tether wire (thin) do not, and a ball
    # with the wire attached separates from it once the opening is wider than the wire.
    k = max(1, int(round(0.6 * r_lo)))
    while True:
        el = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * k + 1, 2 * k + 1))
        mask = cv2.morphologyEx(raw, cv2.MORPH_OPEN, el)
        for b in _components(mask, sm, thr, med, r_lo, r_hi, fac, refused):
            if all(np.hypot(*(b.xy - o.xy)) > max(b.radius, o.radius) for o in out):
                out.append(b)
        k *= 2
        if k > 0.7 * r_hi or k > 12:
            break
    out.sort(key=lambda b: -b.strength)
    return out[:max_n], dict(refused)


def _components(mask, sm, thr, med, r_lo, r_hi, fac, refused) -> list[Blob]:
    """Ball-shaped connected components of ``mask`` (see :func:`moving_blobs`)."""
    n, labels, stats, cents = cv2.connectedComponentsWithStats(mask, connectivity=8)
    out = []
    for i in range(1, n):
        x0, y0, w, h, area = stats[i]
        r_eq = math.sqrt(area / math.pi)
        if r_eq < r_lo:
            refused["small"] += 1
            continue
        if r_eq > r_hi:
            refused["large"] += 1
            continue
        fill = area / float(w * h)
        if max(w, h) > 2.2 * min(w, h) or fill < 0.45:
            refused["thin"] += 1
            continue
        sl = (slice(y0, y0 + h), slice(x0, x0 + w))
        wts = np.where(labels[sl] == i, sm[sl] - thr, 0.0)
        m = float(wts.sum())
        if m <= 0:
            continue
        ys, xs = np.mgrid[y0:y0 + h, x0:x0 + w]
        cx, cy = float((wts * xs).sum() / m), float((wts * ys).sum() / m)
        own = labels[sl] == i
        peak = float(sm[sl][own].max())
        # The mask's edge lies where the blurred difference crosses a low threshold, a little
        # outside the ball: take off about one blur sigma.
        r_ball = max(r_eq - max(0.5, 0.35 * r_lo), 0.8 * r_eq)
        out.append(Blob(fac * cx + 0.5 * (fac - 1), fac * cy + 0.5 * (fac - 1),
                        fac * r_ball, peak - med))
    return out


@dataclass
class PairChoice:
    head: Blob | None
    tail: Blob | None
    reason: str = ""
    candidates: list | None = None


def choose_pair(blobs: list[Blob], to_world, sep_range: tuple[float, float],
                travel: np.ndarray) -> PairChoice:
    """Head and tail among ``blobs``: inside the container, similar size, head-tail distance
    in ``sep_range`` (m); the head is the one further along ``travel`` (world unit vector).
    Refuses (``reason``) when no pair fits or the best does not stand out."""
    if not blobs:
        return PairChoice(None, None, NO_BLOB, blobs)
    for b in blobs:
        b.world = to_world(b.xy)
        if not inside_container(b.world):
            b.note = "outside the container"
    inside = [b for b in blobs if not b.note]
    if not inside:
        return PairChoice(None, None, OUTSIDE, blobs)
    pairs = []
    for i, a in enumerate(inside):
        for b in inside[i + 1:]:
            d = float(np.hypot(*(a.world - b.world)))
            if not sep_range[0] <= d <= sep_range[1]:
                continue
            ratio = a.radius / b.radius
            if not 0.6 <= ratio <= 1.0 / 0.6:
                continue
            pairs.append((min(a.strength, b.strength) + 0.25 * max(a.strength, b.strength), a, b))
    if not pairs:
        return PairChoice(None, None, NO_PAIR, blobs)
    pairs.sort(key=lambda p: -p[0])
    best = pairs[0]
    rivals = [p for p in pairs[1:] if not ({id(p[1]), id(p[2])} & {id(best[1]), id(best[2])})]
    if rivals and best[0] < PAIR_MARGIN * rivals[0][0]:
        return PairChoice(None, None, AMBIGUOUS, blobs)
    a, b = best[1], best[2]
    if float(np.dot(a.world - b.world, travel)) < 0:
        a, b = b, a
    a.note, b.note = "head", "tail"
    return PairChoice(a, b, "", blobs)


def draw_preview(img: np.ndarray, blobs: list, chosen: PairChoice | None, title: str
                 ) -> np.ndarray:
    """The frame with every candidate circled (score and note) and the chosen pair marked."""
    out = img.copy()
    for b in blobs:
        colour = (0, 220, 0) if b.note in ("head", "tail") else (
            (0, 0, 255) if b.note else (0, 200, 255))
        c = (int(round(b.x)), int(round(b.y)))
        cv2.circle(out, c, max(int(round(b.radius * 1.4)), 3), colour, 1, cv2.LINE_AA)
        label = f"{b.contrast:.0f} r{b.radius:.1f}" + (f" {b.note}" if b.note else "")
        cv2.putText(out, label, (c[0] + int(b.radius) + 3, c[1]), cv2.FONT_HERSHEY_SIMPLEX, 0.35,
                    colour, 1, cv2.LINE_AA)
    cv2.putText(out, title[:110], (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1,
                cv2.LINE_AA)
    if chosen is not None and chosen.reason:
        cv2.putText(out, "not started: " + chosen.reason, (6, 34), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                    (0, 0, 255), 1, cv2.LINE_AA)
    return out
