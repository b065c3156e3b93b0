"""Image preprocessing for marker detection: band-pass filtering at the marker's scale.

As in trackpy's ``bandpass``: a small blur (Gaussian, ``sigma = 0.4 r``, which wipes out the
texture of the ~3x smaller particles) minus a large one (two box passes approximating a
Gaussian of ``sigma = 1.3 r``: the local background, which removes uneven light and flicker).
What remains is a blob at every object of the marker's size whose colour differs from its
surroundings.

The feature is then, per pixel, the norm of the band-passed B, G, R vector after dropping its
*negative* part along the bed colour: the dark holes and interstices of a granular bed are
darker versions of the bed colour and vanish, while a coloured ball (any hue) or a bright ball
of the bed's own colour remain. With a colour hint it is the band-passed colour projected on
the direction from the bed colour to the marker colour (positive only), which also ignores
look-alikes of other colours. Images are float32 so the filters run at OpenCV speed.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

GRAY_BED = np.full(3, 1.0 / math.sqrt(3.0), np.float32)


def sigmas(radius_px: float) -> tuple[float, float]:
    """(noise, background) sigmas (px) for a marker of ``radius_px``."""
    return max(0.6, 0.4 * radius_px), max(1.5, 1.3 * radius_px)


def bandpass(img: np.ndarray, radius_px: float) -> np.ndarray:
    """Band-passed float32 image (same channels) for markers of ``radius_px``."""
    f = img.astype(np.float32)
    s1, s2 = sigmas(radius_px)
    k = int(round(math.sqrt(6.0 * s2 * s2 + 1.0))) | 1   # two box passes ~ Gaussian(s2)
    bg = cv2.blur(cv2.blur(f, (k, k)), (k, k))
    k1 = 2 * int(math.ceil(2.5 * s1)) + 1                # +-2.5 sigma is plenty here
    return cv2.GaussianBlur(f, (k1, k1), s1) - bg


@dataclass(frozen=True)
class FeatureSpec:
    """How to turn an image into marker-likeness: marker radius (px), bed colour direction
    (unit BGR), and an optional marker colour direction (unit BGR, the colour hint)."""

    radius_px: float
    bed: np.ndarray = field(default_factory=lambda: GRAY_BED.copy())
    hint: np.ndarray | None = None
    #: Feature = difference to the static background (a marker of the bed's own colour).
    motion: bool = False
    #: Difference to the background (grey levels) that counts as fully "marker" (motion).
    motion_level: float = 0.0

    def scaled(self, factor: float) -> "FeatureSpec":
        return FeatureSpec(self.radius_px / factor, self.bed, self.hint, self.motion,
                           self.motion_level)


def feature(img: np.ndarray, spec: FeatureSpec) -> np.ndarray:
    """Marker-likeness (2-D float32, >= 0) of a BGR ``img``."""
    b = bandpass(img, spec.radius_px)
    if b.ndim == 2:
        return np.maximum(b, 0.0)
    if spec.hint is not None:
        return np.maximum(cv2.transform(b, spec.hint.reshape(1, 3).astype(np.float32)), 0.0)
    n2 = cv2.transform(b * b, np.ones((1, 3), np.float32))
    lum = np.minimum(cv2.transform(b, spec.bed.reshape(1, 3).astype(np.float32)), 0.0)
    return cv2.sqrt(np.maximum(n2 - lum * lum, 0.0))


def unit(bgr) -> np.ndarray:
    v = np.asarray(bgr, np.float32)
    return v / max(float(np.linalg.norm(v)), 1e-6)


def colour_direction(marker_bgr: np.ndarray, bed_bgr: np.ndarray) -> np.ndarray | None:
    """Unit BGR direction from the bed colour to the marker colour, or None if they match."""
    d = np.asarray(marker_bgr, float) - np.asarray(bed_bgr, float)
    n = float(np.linalg.norm(d))
    return None if n < 15.0 else (d / n).astype(np.float32)


def bed_colour(img: np.ndarray) -> np.ndarray:
    """Median BGR of a frame (the bed dominates it), from a sparse sample."""
    return np.median(img[::7, ::7].reshape(-1, 3), axis=0).astype(np.float32)


def working_factor(radius_px: float, target: float = 5.0) -> int:
    """Integer downsampling that brings a marker of ``radius_px`` to about ``target`` px: the
    filters then cost the same at any resolution, and the centroid stays ~0.1 px accurate."""
    return max(1, int(round(radius_px / target)))


def downsample(img: np.ndarray, factor: int) -> np.ndarray:
    """Area-averaged image reduced ``factor`` times in each direction."""
    if factor <= 1:
        return img
    h, w = img.shape[:2]
    return cv2.resize(img, (w // factor, h // factor), interpolation=cv2.INTER_AREA)
