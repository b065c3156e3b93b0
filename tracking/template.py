"""Refinement by the marker's own learned appearance (a mean image of the ball).

The silhouette fit of :mod:`.refine` places a ball by where it differs from the bed under it;
where ball and bed happen to look alike (a dark ball over the dark gaps between bright grains,
a ball of the bed's own colour) the silhouette has bites out of its rim, and the fit moves
away from them by a pixel or more, differently in every frame. The ball itself looks the same
from frame to frame whatever lies under it: its shading, its highlight, its colour. So after a
few detections :class:`BallTemplate` holds the mean image of the ball (patches cut at the
detected sub-pixel positions; the errors of those positions change sign with the bed under
the ball, and average out), and :meth:`BallTemplate.refine` places each new detection by the
best match of that image *inside the ball's disc only* (a masked sum of squared differences,
so the bed around the ball, the mast and the wire do not count), to a fraction of a pixel
(parabola through the best match and its neighbours).

Pixels (px) in the frame's raw coordinates; images BGR (or grey) uint8 or float.
"""
from __future__ import annotations

import math

import cv2
import numpy as np

#: Detections averaged before the template is used.
LEARN = 12
#: Weight of each new detection once learned (follows slow changes: lighting, perspective).
FOLLOW = 0.05
#: The mask's radius as a multiple of the ball radius (the rim is half bed: left out).
MASK_RADIUS = 0.85
#: A match whose mean squared difference per pixel exceeds this multiple of the typical
#: mismatch (learned, then followed over accepted matches), plus a noise floor (grey
#: levels^2), is not the ball (hidden, merged with something).
MAX_MISMATCH = 4.0
MISMATCH_FLOOR = 10.0
#: A match this close to the typical mismatch convinces on its own (no motion evidence).
CONVINCING = 1.5


#: :meth:`BallTemplate.refine` cannot tell (window outside the image, nothing learned yet).
UNKNOWN = np.array([np.nan, np.nan])


class BallTemplate:
    """The mean appearance of one marker ball, radius ``radius`` px."""

    def __init__(self, radius: float):
        self.radius = float(radius)
        # Room for the whole rim even when the first detections lean by half a radius.
        self.half = int(math.ceil(1.7 * self.radius)) + 2
        self._sum: np.ndarray | None = None
        self.n = 0
        self.mean: np.ndarray | None = None
        self._sil: np.ndarray | None = None
        self._patches: list[np.ndarray] = []
        #: Median best mismatch (grey levels^2 per pixel and channel) of the learning frames.
        self.mismatch: float | None = None
        #: Mismatch of the last :meth:`refine` (None: it could not match).
        self.last_mismatch: float | None = None
        #: Shift (px) applied to the mean when it was centred (diagnostics).
        self.offset = np.zeros(2)
        #: Fraction of the ball's rim visible in the mean silhouette (see _rim_seen).
        self.rim_seen: float | None = None
        self.mask = self._disc_mask(self.radius)

    @property
    def _mask_half(self) -> int:
        """Half-size (px) of the square that holds the mask's disc."""
        return min(self.half, int(math.ceil(MASK_RADIUS * self.mask_radius)) + 1)

    def _disc_mask(self, radius: float) -> np.ndarray:
        self.mask_radius = float(radius)
        size = 2 * self.half + 1
        yy, xx = np.mgrid[0:size, 0:size] - self.half
        return (np.hypot(xx, yy) <= MASK_RADIUS * radius).astype(np.float32)

    @property
    def ready(self) -> bool:
        return self.mean is not None

    def _patch(self, img: np.ndarray, xy: np.ndarray) -> np.ndarray | None:
        size = 2 * self.half + 1
        x, y = float(xy[0]), float(xy[1])
        h, w = img.shape[:2]
        if not (self.half <= x < w - self.half - 1 and self.half <= y < h - self.half - 1):
            return None
        # Cut first, then interpolate: converting the whole frame would cost more than the rest.
        x0, y0 = int(x) - self.half - 1, int(y) - self.half - 1
        crop = img[max(y0, 0):y0 + size + 3, max(x0, 0):x0 + size + 3].astype(np.float32)
        return cv2.getRectSubPix(crop, (size, size), (x - max(x0, 0), y - max(y0, 0)))

    def offer(self, img: np.ndarray, xy: np.ndarray, bg: np.ndarray | None = None,
              mast: np.ndarray | None = None, bg_origin: tuple[int, int] = (0, 0)) -> None:
        """Add the ball seen at ``xy`` (px) in ``img`` to the mean. While learning, ``bg`` (the
        static background around the ball, brightness-matched, its top-left pixel at
        ``bg_origin`` of the frame) gives the ball's silhouette in this frame; the mean
        silhouette of all learning frames centres the template on the ball (``mast``: see
        :func:`.refine.mast_weights`)."""
        p = self._patch(img, xy)
        if p is None:
            return
        if self.mean is not None:
            self.mean += FOLLOW * (p - self.mean)
            return
        self._sum = p if self._sum is None else self._sum + p
        self._patches.append(p)
        b = (self._patch(bg, np.asarray(xy, float) - np.asarray(bg_origin, float))
             if bg is not None else None)
        if b is not None:
            d = p - b
            d = np.sqrt((d * d).sum(axis=2)) if d.ndim == 3 else np.abs(d)
            self._sil = d if self._sil is None else self._sil + d
        self.n += 1
        if self.n >= LEARN:
            self.mean = self._sum / self.n
            self._sum = None
            if self._sil is not None:
                self._centre(self._sil / self.n, mast)
            self._learn_mismatch()

    def _centre(self, sil: np.ndarray, mast: np.ndarray | None) -> None:
        """Shift the mean so that the ball's disc, fitted to the mean silhouette, is at its
        centre: the detections it was learned from may all lean the same way (the same bed
        under the ball for a while, the same side lit)."""
        from .refine import disc_fit

        hi = float(np.percentile(sil, 95))
        if hi <= 0:
            return
        s = np.clip(sil / (0.5 * hi), 0.0, 1.0)
        c = float(self.half)
        fx, fy, fr = disc_fit(s, c, c, self.radius, max_shift=0.6 * self.radius, mast=mast)
        size = 2 * self.half + 1
        self.mean = cv2.getRectSubPix(self.mean, (size, size), (fx, fy))
        self.offset = np.array([fx - c, fy - c])
        self.mask = self._disc_mask(fr)
        self.rim_seen = _rim_seen(s, fx, fy, fr, mast)

    def _learn_mismatch(self) -> None:
        """How well the ball matches its own mean in the learning frames (their median best
        mismatch): the scale that says "not the ball" later."""
        res = []
        for p in self._patches:
            out = self._match(p, np.array([self.half, self.half], float),
                              max(1.0, 0.3 * self.radius), check=False)
            if out is not None:
                res.append(out[1])
        self._patches = []
        # Twice: each learning patch is part of the mean it is compared with.
        self.mismatch = 2.0 * float(np.median(res)) if res else None
        self._mismatch0 = self.mismatch

    def _match(self, img: np.ndarray, xy: np.ndarray, search: float, check: bool = True,
               moves: int = 2):
        """(position, mismatch) of the best match near ``xy``; None when the window does not
        fit, or (with ``check``) the mismatch says it is not the ball: (None, mismatch). A
        best match on the window's edge moves the window there (``moves`` times at most)."""
        s = max(1, int(math.ceil(search)))
        x, y = int(round(float(xy[0]))), int(round(float(xy[1])))
        h, w = img.shape[:2]
        m = self._mask_half
        r = m + s
        # The window, clipped to the image: near an edge the search is one-sided; with the
        # ball's disc itself cut there is nothing to match.
        wx0, wy0 = max(x - r, 0), max(y - r, 0)
        wx1, wy1 = min(x + r + 1, w), min(y + r + 1, h)
        if not (m <= x < w - m and m <= y < h - m) or wx1 - wx0 < 2 * m + 3 \
                or wy1 - wy0 < 2 * m + 3:
            return None
        win = img[wy0:wy1, wx0:wx1].astype(np.float32)
        c = self.half
        tpl = self.mean[c - m:c + m + 1, c - m:c + m + 1]
        mk = self.mask[c - m:c + m + 1, c - m:c + m + 1]
        mask = mk if tpl.ndim == 2 else cv2.merge([mk] * tpl.shape[2])
        ssd = cv2.matchTemplate(win, tpl, cv2.TM_SQDIFF, mask=mask)
        j, i = np.unravel_index(int(np.argmin(ssd)), ssd.shape)
        mis = float(ssd[j, i]) / (float(mk.sum()) * (tpl.shape[2] if tpl.ndim == 3 else 1))
        if check and self.mismatch is not None and \
                mis > MAX_MISMATCH * self.mismatch + MISMATCH_FLOOR:
            return None, mis
        if not (0 < i < ssd.shape[1] - 1 and 0 < j < ssd.shape[0] - 1):
            if moves > 0:                  # not a minimum yet: look further that way
                return self._match(img, np.array([wx0 + m + i, wy0 + m + j], float), search,
                                   check, moves - 1)
            return None, mis
        dx = _vertex(ssd[j, i - 1], ssd[j, i], ssd[j, i + 1])
        dy = _vertex(ssd[j - 1, i], ssd[j, i], ssd[j + 1, i])
        return np.array([wx0 + m + i + dx, wy0 + m + j + dy], float), mis

    def convincing(self) -> bool:
        """Whether the last match of :meth:`refine` was about as good as the ball's usual one
        (within :data:`CONVINCING` x the typical mismatch): appearance alone as evidence."""
        return (self.last_mismatch is not None and self.mismatch is not None
                and self.last_mismatch <= CONVINCING * self.mismatch)

    def refine(self, img: np.ndarray, xy: np.ndarray, search: float) -> np.ndarray | None:
        """Sub-pixel position (px) of the best match of the template within ``search`` px of
        ``xy``; None when nothing there matches it well (hidden, merged), :data:`UNKNOWN` when
        the window does not fit in the image (at its edge: the caller judges otherwise)."""
        if self.mean is None:
            return UNKNOWN
        out = self._match(img, xy, search)
        self.last_mismatch = None if out is None else out[1]
        if out is None:
            return UNKNOWN
        if out[0] is not None and self.mismatch is not None and out[1] < 2.0 * self.mismatch:
            # The ball's look drifts across the view (light, perspective): so does the scale;
            # only clear matches teach it, and it stays within a few times the learned one, or
            # a hand arriving slowly would raise it until it accepted anything.
            self.mismatch = min(self.mismatch + FOLLOW * (out[1] - self.mismatch),
                                4.0 * self._mismatch0)
        return out[0]


def _rim_seen(s: np.ndarray, x: float, y: float, r: float, mast: np.ndarray | None) -> float:
    """Fraction of the disc's rim (just inside it, the mast's corridor aside) where the
    silhouette ``s`` (0..1) shows the ball: where a ball looks like the bed behind it, its rim
    cannot be seen and the disc fitted to it may sit off-centre."""
    from .refine import mast_weights

    ang = np.linspace(0, 2 * np.pi, 72, endpoint=False)
    px, py = x + (r - 1.0) * np.cos(ang), y + (r - 1.0) * np.sin(ang)
    w = mast_weights(s.shape, x, y, r, mast)
    ix, iy = np.clip(np.round(px).astype(int), 0, s.shape[1] - 1), \
        np.clip(np.round(py).astype(int), 0, s.shape[0] - 1)
    keep = w[iy, ix] > 0
    if not keep.any():
        return 1.0
    return float(np.mean(s[iy, ix][keep] > 0.5))


def _vertex(a: float, b: float, c: float) -> float:
    """Offset (-0.5..0.5) of the vertex of the parabola through (-1, a), (0, b), (1, c)."""
    den = a - 2.0 * b + c
    if den <= 0:
        return 0.0
    return float(np.clip(0.5 * (a - c) / den, -0.5, 0.5))
