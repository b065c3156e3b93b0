"""Overhead-camera renderer: synthetic videos of the mast markers over a granular bed.

A pinhole camera (optionally with OpenCV lens distortion ``k1, k2, p1, p2, k3``) looks down on
the container; :class:`Renderer` draws a seeded, textured bed of look-alike spheres (precomputed
once), the two masts with their marker balls (head on S1, tail on S7, at the segment centres,
ball centre ``robot.mast_height`` above the surface, CONTRACT §2) and, on request, the hard cases
of real lab videos: uneven and flickering light, motion blur, JPEG compression, the tether wire,
a hand crossing the markers, markers of the particles' colour.

Typical use (the simulator does this once per camera frame)::

    cam = Camera.default_for(cfg)                     # 1280 x 720, 1.5 m above the container
    ren = Renderer(cfg, cam, RenderOptions(seed=1))
    bgr = ren.render(poses, t)                        # poses: (N+1) x 3 (x, y, heading), m / rad
    cam.write_calibration("calib.yaml", cfg.robot.mast_height)   # CONTRACT §7 file

Units: metres and radians in the container frame (origin at a corner on the sand surface, z up);
pixels for the image (u to the right, v down). Images are BGR ``uint8``.
No ROS imports here: the simulator's ``node.py`` wraps this.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from sandswim_core.constants import CONTAINER_LENGTH_M as CONTAINER_LENGTH
from sandswim_core.constants import CONTAINER_WIDTH_M as CONTAINER_WIDTH
# The camera model and the calibration writer live with the tracker (which must not import
# the simulator); re-exported here for the renderer's users.
from tracking.camera import Camera  # noqa: F401

#: Default marker ball diameter (m) and mast diameter (m); a run config may override them with
#: ``robot.marker_diameter`` / ``robot.mast_diameter`` (extra keys).
MARKER_DIAMETER = 0.020
MAST_DIAMETER = 0.004
#: Mean particle diameter (m) of the bed texture (the seed's 6 mm plastic spheres).
PARTICLE_DIAMETER = 0.006


# --------------------------------------------------------------------------------------------
# Options
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class HandPass:
    """A hand crossing the image between ``t_start`` and ``t_end`` (s), from ``start`` to
    ``end`` (container x, y in m, at height ``z`` m above the surface)."""

    t_start: float
    t_end: float
    start: tuple[float, float] = (0.2, -0.15)
    end: tuple[float, float] = (0.9, 0.55)
    z: float = 0.25
    size: float = 0.09       # palm length (m)


@dataclass(frozen=True)
class RenderOptions:
    """What to draw and which hard cases to turn on (all off by default except sensor noise).

    Colours are BGR 0..255. ``light_gradient`` is the fractional brightness change across the
    image (uneven light); ``flicker`` the fractional frame-to-frame brightness modulation at
    ``flicker_hz``; ``motion_blur`` the exposure as a fraction of the frame interval (blur uses
    the previous frame's poses unless :meth:`Renderer.render` gets sub-exposure samples);
    ``jpeg_quality`` (1..100) compresses every frame; ``tether`` draws the wire bundle from the
    tail marker to an anchor above the container; ``hands`` are :class:`HandPass` occlusions;
    ``same_color`` paints the markers in the particles' colour; ``drop_probability`` makes
    :meth:`Renderer.dropped` say which frames a real camera would have lost.
    """

    seed: int = 0
    particle_color: tuple[int, int, int] = (170, 195, 210)
    marker_color: tuple[int, int, int] = (40, 90, 235)
    head_color: tuple[int, int, int] | None = None
    tail_color: tuple[int, int, int] | None = None
    same_color: bool = False
    marker_diameter: float | None = None
    mast_color: tuple[int, int, int] = (60, 60, 60)
    noise_sigma: float = 2.0
    light_gradient: float = 0.0
    flicker: float = 0.0
    flicker_hz: float = 7.0
    motion_blur: float = 0.0
    jpeg_quality: int | None = None
    tether: bool = False
    tether_anchor: tuple[float, float, float] = (-0.10, 0.18, 0.6)
    hands: tuple[HandPass, ...] = field(default_factory=tuple)
    #: Direction towards the lamp in camera coordinates (x right, y down, z towards the camera).
    light_direction: tuple[float, float, float] = (-0.03, -0.04, 1.0)
    #: Probability that the camera drops a frame (seeded; see :meth:`Renderer.dropped`). The
    #: caller skips dropped frames, so the stream's timestamps show gaps.
    drop_probability: float = 0.0


# --------------------------------------------------------------------------------------------
# Renderer
# --------------------------------------------------------------------------------------------
#: Beds already drawn in this process (key: camera, seed, colour, light), at most 8.
_BED_CACHE: dict[tuple, np.ndarray] = {}

class Renderer:
    """Draws camera frames of the robot's masts; the bed is rendered once in ``__init__``."""

    def __init__(self, cfg, camera: Camera, options: RenderOptions | None = None):
        self.cfg = cfg
        self.camera = camera
        self.options = options or RenderOptions()
        o = self.options
        self.mast_height = float(cfg.robot.mast_height)
        self.marker_diameter = float(o.marker_diameter or cfg.robot.extra.get("marker_diameter",
                                                                             MARKER_DIAMETER))
        self.mast_diameter = float(cfg.robot.extra.get("mast_diameter", MAST_DIAMETER))
        self._rng = np.random.default_rng([o.seed, 2])  # sensor noise (the bed has its own)
        base = o.particle_color if o.same_color else o.marker_color
        self.head_color = np.array(o.head_color or base, dtype=np.float32)
        self.tail_color = np.array(o.tail_color or base, dtype=np.float32)
        if o.same_color:
            self.head_color = self.tail_color = np.array(o.particle_color, dtype=np.float32)
        self._gain = self._light_field()
        self.background = self._cached_bed()
        # Sensor noise: a few precomputed fields, split into positive and negative uint8 parts
        # so each frame needs only two saturating OpenCV adds (no int16 round trip).
        self._noise = []
        for _ in range(3 if o.noise_sigma > 0 else 0):
            n = np.round(self._rng.normal(0.0, o.noise_sigma, (camera.height, camera.width, 3)))
            self._noise.append((np.clip(n, 0, 255).astype(np.uint8),
                                np.clip(-n, 0, 255).astype(np.uint8)))
        self._prev_poses: np.ndarray | None = None
        self._frame = 0

    # ---- static parts ------------------------------------------------------------------------
    def _light_field(self) -> np.ndarray:
        """Per-pixel brightness gain (H x W float32): a gradient plus vignetting, mean about 1."""
        h, w = self.camera.height, self.camera.width
        a = self.options.light_gradient
        if a <= 0:
            return np.ones((h, w), np.float32)
        u = np.linspace(-1, 1, w, dtype=np.float32)[None, :]
        v = np.linspace(-1, 1, h, dtype=np.float32)[:, None]
        g = 1.0 + 0.5 * a * (0.8 * u - 0.4 * v) - 0.3 * a * (u * u + v * v)
        return g.astype(np.float32)

    def _cached_bed(self) -> np.ndarray:
        """The bed for this camera, seed, colour and light, drawn once per process."""
        o, c = self.options, self.camera
        key = (c.width, c.height, c.fx, c.fy, c.position, o.seed, o.particle_color,
               o.light_gradient)
        bed = _BED_CACHE.get(key)
        if bed is None:
            bed = self._bed()
            if len(_BED_CACHE) >= 8:
                _BED_CACHE.pop(next(iter(_BED_CACHE)))
            _BED_CACHE[key] = bed
        return bed.copy()

    def _bed(self) -> np.ndarray:
        """The textured granular surface: many shaded look-alike spheres, seeded (BGR uint8)."""
        cam, rng = self.camera, np.random.default_rng([self.options.seed, 1])
        h, w = cam.height, cam.width
        r_px = 0.5 * PARTICLE_DIAMETER * cam.pixels_per_metre(0.0)
        # Dark interstices between the spheres.
        img = np.full((h, w, 3), 0.35, np.float32) * np.array(self.options.particle_color,
                                                               np.float32)
        n = int(1.6 * w * h / (math.pi * r_px * r_px))
        xs = rng.uniform(-r_px, w + r_px, n)
        ys = rng.uniform(-r_px, h + r_px, n)
        radii = r_px * rng.choice([0.95, 1.05], n) * rng.uniform(0.9, 1.0, n)
        tint = rng.uniform(0.75, 1.05, n)
        pc = np.array(self.options.particle_color, np.float32)
        shift = 4  # sub-pixel drawing: coordinates in 1/16 px
        for x, y, r, k in zip(xs, ys, radii, tint):
            c = tuple(float(v) for v in pc * k * 0.8)
            cv2.circle(img, (int(x * 16), int(y * 16)), int(r * 16), c, -1, cv2.LINE_AA, shift)
            hl = tuple(float(v) for v in np.minimum(pc * k * 1.1, 255))
            cv2.circle(img, (int((x - 0.25 * r) * 16), int((y - 0.25 * r) * 16)),
                       max(int(0.5 * r * 16), 8), hl, -1, cv2.LINE_AA, shift)
        img = cv2.GaussianBlur(img, (0, 0), max(0.35, 0.12 * r_px))
        img *= self._gain[:, :, None]
        return np.clip(img, 0, 255).astype(np.uint8)

    def dropped(self, frame_index: int) -> bool:
        """Whether the camera drops frame ``frame_index`` (deterministic for a seed): the
        caller then publishes/writes nothing for it, leaving a gap in the timestamps."""
        p = self.options.drop_probability
        if p <= 0:
            return False
        rng = np.random.default_rng([self.options.seed, int(frame_index), 7])
        return bool(rng.random() < p)

    # ---- geometry ------------------------------------------------------------------------------
    def marker_world(self, poses: np.ndarray) -> np.ndarray:
        """World positions (2 x 3, m) of the head and tail ball centres for segment ``poses``."""
        poses = np.asarray(poses, dtype=float)
        z = self.mast_height
        return np.array([[poses[0, 0], poses[0, 1], z], [poses[-1, 0], poses[-1, 1], z]])

    def marker_pixels(self, poses: np.ndarray) -> np.ndarray:
        """Image positions (2 x 2, px) of the head and tail ball centres."""
        return self.camera.project(self.marker_world(poses))

    # ---- per frame -----------------------------------------------------------------------------
    def render(self, poses: np.ndarray, t: float, exposure_poses: np.ndarray | None = None
               ) -> np.ndarray:
        """One BGR frame at time ``t`` (s) for segment poses ((N+1) x 3: x, y, heading).

        ``exposure_poses`` (K x (N+1) x 3) are poses sampled over the exposure for motion blur;
        without them and with ``options.motion_blur > 0`` the blur runs back towards the
        previous frame's poses.
        """
        o = self.options
        poses = np.asarray(poses, dtype=float)
        if exposure_poses is None:
            if o.motion_blur > 0 and self._prev_poses is not None:
                k = 7
                fr = np.linspace(1.0 - o.motion_blur, 1.0, k)[:, None, None]
                exposure_poses = self._prev_poses[None] * (1 - fr) + poses[None] * fr
            else:
                exposure_poses = poses[None]
        self._prev_poses = poses
        frame = self.background.copy()
        cam = self.camera
        mid = exposure_poses[len(exposure_poses) // 2]
        ground = cam.project(np.array([[mid[0, 0], mid[0, 1], 0.0], [mid[-1, 0], mid[-1, 1], 0.0]]))
        tops = cam.project(self.marker_world(mid))
        mast_px = max(1.0, self.mast_diameter * cam.pixels_per_metre(self.mast_height))
        for g, tp in zip(ground, tops):
            cv2.line(frame, _fix(g), _fix(tp), o.mast_color, max(1, int(round(mast_px))),
                     cv2.LINE_AA, 4)
        centres = np.array([cam.project(self.marker_world(p)) for p in exposure_poses])  # K,2,2
        depth = cam.depth(self.marker_world(mid))
        radius = 0.5 * self.marker_diameter * cam.fx / depth
        for j, colour in enumerate((self.head_color, self.tail_color)):
            self._draw_ball(frame, centres[:, j], float(radius[j]), colour)
        if o.tether:
            self._draw_tether(frame, tops[1])
        for hand in o.hands:
            if hand.t_start <= t <= hand.t_end:
                self._draw_hand(frame, hand, t)
        if o.flicker > 0:
            gain = 1.0 + o.flicker * math.sin(2 * math.pi * o.flicker_hz * t + 0.7 * self._frame)
            frame = cv2.convertScaleAbs(frame, alpha=gain)
        if self._noise:
            plus, minus = self._noise[self._frame % len(self._noise)]
            frame = cv2.subtract(cv2.add(frame, plus), minus)
        if o.jpeg_quality:
            ok, buf = cv2.imencode(".jpg", frame, [int(cv2.IMWRITE_JPEG_QUALITY), int(o.jpeg_quality)])
            frame = cv2.imdecode(buf, cv2.IMREAD_COLOR)
        self._frame += 1
        return frame

    def _draw_ball(self, frame: np.ndarray, centres: np.ndarray, r: float, colour: np.ndarray
                   ) -> None:
        """Composite a shaded ball of radius ``r`` px, averaged over the ``centres`` (K x 2)."""
        ss = 4  # 4 x 4 supersampling gives the anti-aliased, sub-pixel exact edge
        lo = np.floor(centres.min(axis=0) - r - 2).astype(int)
        hi = np.ceil(centres.max(axis=0) + r + 2).astype(int)
        h, w = frame.shape[:2]
        x0, y0 = max(lo[0], 0), max(lo[1], 0)
        x1, y1 = min(hi[0], w - 1), min(hi[1], h - 1)
        if x1 <= x0 or y1 <= y0:
            return
        sub = (np.arange(ss) + 0.5) / ss - 0.5
        xs = (np.arange(x0, x1 + 1)[:, None] + sub[None, :]).ravel()
        ys = (np.arange(y0, y1 + 1)[:, None] + sub[None, :]).ravel()
        alpha = np.zeros((len(ys), len(xs)), np.float32)
        shade = np.zeros_like(alpha)
        light = np.asarray(self.options.light_direction, float)
        light = light / np.linalg.norm(light)
        for c in centres:
            dx = (xs[None, :] - c[0]) / r
            dy = (ys[:, None] - c[1]) / r
            rho2 = dx * dx + dy * dy
            inside = rho2 < 1.0
            nz = np.sqrt(np.clip(1.0 - rho2, 0.0, 1.0))
            lam = np.clip(light[0] * dx + light[1] * dy + light[2] * nz, 0.0, 1.0)
            spec = np.clip(lam, 0, 1) ** 30
            s = (0.55 + 0.5 * lam + 0.35 * spec) * inside
            alpha += inside
            shade += s
        k = len(centres)
        alpha = _bin(alpha / k, ss)
        shade = _bin(shade / k, ss)
        gain = float(self._gain[int(np.clip(centres[-1][1], 0, h - 1)),
                                int(np.clip(centres[-1][0], 0, w - 1))])
        patch = frame[y0:y1 + 1, x0:x1 + 1].astype(np.float32)
        ball = shade[:, :, None] * colour[None, None, :] * gain
        out = patch * (1.0 - alpha[:, :, None]) + ball
        frame[y0:y1 + 1, x0:x1 + 1] = np.clip(out, 0, 255).astype(np.uint8)

    def _draw_tether(self, frame: np.ndarray, tail_top: np.ndarray) -> None:
        """The wire bundle: a sagging dark curve from the tail ball up to the anchor."""
        anchor = self.camera.project(np.array([self.options.tether_anchor]))[0]
        mid = 0.5 * (tail_top + anchor) + np.array([0.0, 0.08 * self.camera.height])
        s = np.linspace(0, 1, 40)[:, None]
        curve = (1 - s) ** 2 * tail_top + 2 * s * (1 - s) * mid + s ** 2 * anchor
        pts = np.round(curve * 16).astype(np.int32).reshape(-1, 1, 2)
        thick = max(1, int(round(0.002 * self.camera.pixels_per_metre(self.mast_height))))
        cv2.polylines(frame, [pts], False, (25, 25, 30), thick, cv2.LINE_AA, 4)

    def _draw_hand(self, frame: np.ndarray, hand: HandPass, t: float) -> None:
        """A skin-coloured palm with four fingers moving across the view (occludes markers)."""
        s = (t - hand.t_start) / max(hand.t_end - hand.t_start, 1e-9)
        p = (1 - s) * np.array(hand.start) + s * np.array(hand.end)
        d = np.array(hand.end) - np.array(hand.start)
        ang = math.atan2(d[1], d[0])
        fwd = np.array([math.cos(ang), math.sin(ang)])
        side = np.array([-fwd[1], fwd[0]])
        L = hand.size
        shapes = []
        palm = [p + fwd * a * L * 0.5 + side * b * L * 0.4
                for a, b in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
        shapes.append(palm)
        for k in range(4):
            base = p + fwd * 0.5 * L + side * (-0.3 + 0.2 * k) * L
            shapes.append([base + side * 0.07 * L, base + side * 0.07 * L + fwd * 0.8 * L,
                           base - side * 0.07 * L + fwd * 0.8 * L, base - side * 0.07 * L])
        colour = (110, 150, 205)
        for poly in shapes:
            pts3 = np.column_stack([np.array(poly), np.full(len(poly), hand.z)])
            uv = np.round(self.camera.project(pts3) * 16).astype(np.int32)
            cv2.fillPoly(frame, [uv.reshape(-1, 1, 2)], colour, cv2.LINE_AA, 4)

    # ---- convenience -----------------------------------------------------------------------------
    def calibration_dict(self, **kwargs) -> dict:
        """The CONTRACT §7 calibration for this renderer's camera (marker height from cfg)."""
        extra = kwargs.pop("extra", {}) or {}
        extra = {"marker_diameter": self.marker_diameter, **extra}
        return self.camera.calibration_dict(self.mast_height, extra=extra, **kwargs)


def _fix(p: np.ndarray) -> tuple[int, int]:
    """A point in the 1/16-pixel fixed point OpenCV's ``shift=4`` drawing expects."""
    return int(round(p[0] * 16)), int(round(p[1] * 16))


def _bin(a: np.ndarray, ss: int) -> np.ndarray:
    """Average ``ss`` x ``ss`` blocks (supersampled -> pixel)."""
    h, w = a.shape[0] // ss, a.shape[1] // ss
    return a.reshape(h, ss, w, ss).mean(axis=(1, 3))
