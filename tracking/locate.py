"""Marker detection: candidate blobs of the marker's size, with sub-pixel centres and a score.

Two entry points: :func:`locate_roi` searches a small window around a predicted position (the
fast path, used on almost every frame) and :func:`locate_global` scans the whole (downsampled)
frame to start a track or find a lost marker. Both return :class:`Candidate` s sorted by score.

The score of a candidate is ``snr / (snr + 5)`` in (0, 1), where ``snr`` is the feature peak
above the window's median in units of its robust spread (1.4826 x MAD); 0.5 means snr = 5.
The mean colour inside the ball is kept so the linker can reject look-alikes (a hand, the wire).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from . import preprocess, refine

#: SNR that counts as half-confident (score 0.5).
SNR_HALF = 5.0
#: Floor of the feature's robust spread and smallest feature peak (BGR intensity units): a
#: flat, noiseless background must not turn codec ripples into "significant" blobs.
MIN_SIGMA = 0.5
MIN_CONTRAST = 8.0
#: Difference to the background (grey levels) below which nothing is taken to have moved.
MOTION_LEVEL = 10.0


@dataclass
class Candidate:
    """A detected blob: centre (px, full-resolution frame), feature peak, snr, score, BGR colour,
    and ``area`` = centroid mass / peak (px^2 of the full-resolution frame): a brightness-free size that
    drops when the ball is partly covered."""

    x: float
    y: float
    peak: float
    snr: float
    score: float
    colour: np.ndarray
    area: float = 0.0
    #: Ball radius (px, full frame) fitted to its silhouette (0 when not measured).
    radius: float = 0.0
    #: True once placed by the marker's learned template (:mod:`.template`).
    placed: bool = False

    @property
    def xy(self) -> np.ndarray:
        return np.array([self.x, self.y])


def local_maxima(feat: np.ndarray, min_dist: int, threshold: float, max_n: int
                 ) -> list[tuple[int, int, float]]:
    """Up to ``max_n`` local maxima (x, y, value) above ``threshold``, strongest first."""
    if max_n <= 3:
        return _few_maxima(feat, min_dist, threshold, max_n)
    k = 2 * max(int(min_dist), 1) + 1
    dil = cv2.dilate(feat, cv2.getStructuringElement(cv2.MORPH_RECT, (k, k)))
    ys, xs = np.nonzero((feat >= dil) & (feat > threshold))
    if len(xs) == 0:
        return []
    vals = feat[ys, xs]
    order = np.argsort(-vals)[: max_n * 4]
    out: list[tuple[int, int, float]] = []
    for i in order:  # plateaus give several equal maxima: keep one per min_dist
        x, y, v = int(xs[i]), int(ys[i]), float(vals[i])
        if all((x - a) ** 2 + (y - b) ** 2 > min_dist ** 2 for a, b, _ in out):
            out.append((x, y, v))
        if len(out) >= max_n:
            break
    return out


def _few_maxima(feat: np.ndarray, min_dist: int, threshold: float, max_n: int
                ) -> list[tuple[int, int, float]]:
    """The few-maxima case by repeated ``minMaxLoc`` and suppression (much cheaper)."""
    work = feat.copy() if max_n > 1 else feat
    h, w = feat.shape
    d = max(int(min_dist), 1)
    out: list[tuple[int, int, float]] = []
    for _ in range(max_n):
        _, v, _, (x, y) = cv2.minMaxLoc(work)
        if v <= threshold:
            break
        # A maximum on the window edge is the flank of something outside: not a blob centre.
        if 0 < x < w - 1 and 0 < y < h - 1:
            out.append((int(x), int(y), float(v)))
        if max_n > 1:
            work[max(y - d, 0):y + d + 1, max(x - d, 0):x + d + 1] = 0.0
    return out


def robust_noise(feat: np.ndarray) -> tuple[float, float]:
    """(median, robust sigma) of a feature image (subsampled for speed)."""
    step = 4 if feat.size > 20000 else 2
    sample = feat[::step, ::step].ravel()
    med = float(np.median(sample))
    mad = float(np.median(np.abs(sample - med)))
    return med, max(1.4826 * mad, MIN_SIGMA)


def ball_colour(img: np.ndarray, x: float, y: float, radius_px: float) -> np.ndarray:
    """Mean BGR inside 0.6 radius of (x, y) (px)."""
    r = max(1, int(0.6 * radius_px))
    xi, yi = int(round(x)), int(round(y))
    h, w = img.shape[:2]
    patch = img[max(yi - r, 0):min(yi + r + 1, h), max(xi - r, 0):min(xi + r + 1, w)]
    if patch.size == 0:
        return np.zeros(3)
    return patch.reshape(-1, img.shape[2] if img.ndim == 3 else 1).mean(axis=0)


def score_of(snr: float) -> float:
    return float(snr / (snr + SNR_HALF)) if snr > 0 else 0.0


def motion_support(diff: np.ndarray, radius_px: float, level: float = 0.0
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Where the frame differs from the static background: (support, silhouette).

    ``support`` (0..100, for finding the ball): the blurred difference clipped at half its
    high level, so a shaded ball becomes a uniform disc, closed and opened, so the thin mast
    and tether wire drop out. ``silhouette`` (0..1, for :func:`.refine.disc_fit`): the
    unblurred difference clipped at the same level - a blur would widen the mast into the
    ball and shift the rim towards the ball's more contrasting side."""
    d = cv2.GaussianBlur(diff, (0, 0), max(0.5, 0.25 * radius_px))
    hi = float(d.max()) if d.size else 0.0
    # Half the window's high level, but never below the marker's own (learned) level: a
    # window without the marker must not turn codec noise into a "marker".
    level = max(0.5 * hi, level, MOTION_LEVEL)
    silhouette = np.clip(diff * (1.0 / level), 0.0, 1.0)
    m = np.clip(d * (100.0 / level), 0.0, 100.0)
    k = int(round(0.6 * radius_px))
    if k >= 1:
        # Closing first fills the patches of a ball that happen to match the bed under it.
        kc = max(1, int(round(0.4 * radius_px)))
        elc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * kc + 1, 2 * kc + 1))
        el = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * k + 1, 2 * k + 1))
        m = cv2.morphologyEx(cv2.morphologyEx(m, cv2.MORPH_CLOSE, elc), cv2.MORPH_OPEN, el)
    return m, silhouette


def locate_roi(frame: np.ndarray, centre: np.ndarray, half: int, spec: preprocess.FeatureSpec,
               max_n: int = 2, noise: tuple[float, float] | None = None,
               background=None, mast: np.ndarray | None = None, fit: int = 2
               ) -> tuple[list[Candidate], tuple[float, float]]:
    """Candidates within a (2 ``half`` + 1)^2 px window around ``centre`` (px), and the
    feature's (median, sigma) used for their snr.

    ``spec`` says how to compute the feature (marker radius, bed colour, colour hint);
    ``noise`` is a known (median, sigma) of the feature (else measured in the window);
    ``mast`` (px vector from the ball to the image of the ground below it, frame pixels)
    keeps the mast out of the disc fit, refitted ``fit`` times about the last fit (0: no fit,
    e.g. when the caller places the candidates by a learned template). Large
    markers are searched in an area-downsampled copy of the window (about 5 px radius).
    """
    radius_px = spec.radius_px
    fac = preprocess.working_factor(radius_px)
    h, w = frame.shape[:2]
    cx, cy = int(round(centre[0])), int(round(centre[1]))
    pad = int(np.ceil(2.5 * preprocess.sigmas(radius_px)[1]))  # filter support beyond the window
    x0, x1 = max(cx - half - pad, 0), min(cx + half + pad + 1, w)
    y0, y1 = max(cy - half - pad, 0), min(cy + half + pad + 1, h)
    x1 -= (x1 - x0) % fac
    y1 -= (y1 - y0) % fac
    if x1 - x0 < 4 * fac or y1 - y0 < 4 * fac:
        return [], noise or (0.0, 1.0)
    roi = preprocess.downsample(frame[y0:y1, x0:x1], fac)
    sp = spec.scaled(fac) if fac > 1 else spec
    feat = None
    silhouette = None
    if spec.motion and background is not None:
        # The bed's own colour: the marker is what differs from the static background.
        from .acquire import difference

        bg = background.region(x0, y0, x1, y1)
        if bg is not None and bg.shape[:2] == (y1 - y0, x1 - x0):
            roi, silhouette = motion_support(difference(roi, preprocess.downsample(bg, fac),
                                                        background.frame_gain),
                                             sp.radius_px, sp.motion_level)
    if feat is None:
        feat = preprocess.feature(roi, sp)
    mast_roi = None if mast is None else np.asarray(mast, float) / fac
    if silhouette is not None and mast_roi is not None:
        # The mast moves with its ball: out of the support too, or it drags the centroid.
        feat = feat * refine.mast_weights(feat.shape, (cx - x0) / fac, (cy - y0) / fac,
                                          sp.radius_px, mast_roi)
    if noise is None:
        noise = robust_noise(feat)
    med, sig = noise
    # Maxima only inside the search window proper (the pad is filter support).
    ix0, iy0 = max((cx - half - x0) // fac, 0), max((cy - half - y0) // fac, 0)
    ix1, iy1 = (cx + half + 1 - x0) // fac, (cy + half + 1 - y0) // fac
    inner = feat[iy0:iy1, ix0:ix1]
    if inner.size == 0:
        return [], noise
    out = []
    for px, py, v in local_maxima(inner, max(2, int(sp.radius_px)),
                                  max(med + 3.0 * sig, MIN_CONTRAST), max_n):
        fx, fy, mass = refine.centroid(feat, px + ix0, py + iy0, sp.radius_px)
        if mass <= 0:
            continue
        r_fit = 0.0
        if silhouette is not None and fit > 0:
            # The centroid found the ball; its rim places it (holes, mast and wire aside).
            for _ in range(fit if mast_roi is not None else 1):   # the corridor follows the fit
                fx, fy, r_fit = refine.disc_fit(silhouette, fx, fy, sp.radius_px,
                                                mast=mast_roi)
        snr = (v - med) / sig
        # Pixel centres of the downsampled image sit at fac * i + (fac - 1) / 2.
        gx, gy = x0 + fac * fx + 0.5 * (fac - 1), y0 + fac * fy + 0.5 * (fac - 1)
        # In frame pixels: the working scale changes as the marker's measured radius does.
        area = fac * fac * mass / max(v - refine.FLOOR * v, 1e-9)
        out.append(Candidate(gx, gy, v, snr, score_of(snr), ball_colour(frame, gx, gy, radius_px),
                             area, fac * r_fit))
    out.sort(key=lambda c: -c.score)
    return out, noise


def locate_global(frame: np.ndarray, spec: preprocess.FeatureSpec, max_n: int = 8
                  ) -> list[Candidate]:
    """The ``max_n`` strongest marker-sized blobs in the whole frame, refined at full resolution."""
    radius_px = spec.radius_px
    factor = max(1, int(radius_px / 2.5))  # coarse: ~2.5 px radius
    small = preprocess.downsample(frame, factor)
    r_small = radius_px / factor
    feat = preprocess.feature(small, spec.scaled(factor))
    med, sig = robust_noise(feat)
    out = []
    for px, py, v in local_maxima(feat, max(2, int(2 * r_small)),
                                  max(med + 4.0 * sig, MIN_CONTRAST), max_n):
        centre = np.array([(px + 0.5) * factor - 0.5, (py + 0.5) * factor - 0.5])
        c = refine_at(frame, centre, spec, search=factor)
        if c is not None:
            c.snr = (v - med) / sig
            c.score = score_of(c.snr)
            out.append(c)
    out.sort(key=lambda c: -c.score)
    return out


def refine_at(frame: np.ndarray, centre: np.ndarray, spec: preprocess.FeatureSpec,
              search: int = 1) -> Candidate | None:
    """Full-resolution refinement of a coarse position (px): the strongest maximum within
    ``search`` px starts the centroid. Score fields are the caller's to set."""
    found, _ = locate_roi(frame, centre, max(int(search), 1) + 1, spec, max_n=1,
                          noise=(0.0, MIN_SIGMA))
    return found[0] if found else None
