"""A second, independent generator of overhead videos of the robot's mast markers.

It shares no code with ``sim_node.render`` or the tracker (nor with ``controller`` or
``sandswim_core.kinematics``): its own camera (pinhole, tilt, OpenCV-convention lens distortion
written out by hand), its own image model and its own forward model of the 7-segment
travelling wave, so that the tracker is tested against footage it was not built with.

Image model (different from ``sim_node.render``'s): the sand is a *world-space* texture of
random grain discs (grain size a chosen fraction of the ball) inside the container, framed by
grey container walls with bolts and a lab floor with clutter (marker-sized look-alikes outside
the container); every camera pixel is ray-cast to the surface (the lens distortion inverted by
fixed-point iteration) and the texture resampled with ``cv2.remap``; the marker balls are
ray-traced spheres (Lambert + Blinn-Phong highlight, 3 x 3 supersampled), motion blur is the
average of sub-exposure renders; then a lighting gradient, flicker, sensor noise (shot +
read) and H.264 at a chosen bit rate (the ``ffmpeg`` that the ``imageio-ffmpeg`` wheel ships:
OpenCV's wheel has no H.264 encoder), with the real presentation timestamps of a camera that
dropped frames (``setpts``), a tether wire, a hand passing over a marker, a marker leaving the
frame.

    v = random_variant(seed)                  # a randomised Variant (fixed by the seed)
    truth = make(v, "out/video.mp4")          # writes the video and out/video.calib.yaml

Units: metres, seconds, radians in the container frame (CONTRACT §2); pixels; BGR uint8.
"""
from __future__ import annotations

import math
import subprocess
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np
import yaml

BOX_X, BOX_Y = 1.10, 0.36          # container inner size (m), CONTRACT §2
BODY_LENGTH, SEGMENTS = 0.48, 7
MAST_HEIGHT = 0.08


# --------------------------------------------------------------------------------------------
# Robot: its own forward model of the travelling wave (7 segments, 6 joints)
# --------------------------------------------------------------------------------------------
def segment_centres(t: np.ndarray, f: float, beta0: float, xi: float, speed: float,
                    start: tuple[float, float], heading: float) -> np.ndarray:
    """Segment centres (T x 7 x 2, m) of a chain whose joint k (1..6, between segments k and
    k+1) bends by ``beta0 sin(2 pi xi k / 6 - 2 pi f t)``, CCW positive; the centroid of the
    centres moves at ``speed`` along ``heading`` from ``start`` and the mean segment heading
    stays ``heading``."""
    t = np.atleast_1d(np.asarray(t, float))
    n_j = SEGMENTS - 1
    seg = BODY_LENGTH / SEGMENTS
    out = np.zeros((len(t), SEGMENTS, 2))
    for m, tm in enumerate(t):
        bend = [beta0 * math.sin(2 * math.pi * xi * k / n_j - 2 * math.pi * f * tm)
                for k in range(1, n_j + 1)]
        ang = [0.0]
        for b in bend:
            ang.append(ang[-1] + b)
        ang = np.array(ang)
        ang -= ang.mean()                      # mean heading 0 before turning to ``heading``
        pts = [np.zeros(2)]
        for k in range(1, SEGMENTS):           # walk from the head (front) backwards
            back = -0.5 * seg * (np.array([math.cos(ang[k - 1]), math.sin(ang[k - 1])])
                                 + np.array([math.cos(ang[k]), math.sin(ang[k])]))
            pts.append(pts[-1] + back)
        pts = np.array(pts)
        pts -= pts.mean(axis=0)
        c, s = math.cos(heading), math.sin(heading)
        pts = pts @ np.array([[c, s], [-s, c]])
        out[m] = pts + np.array(start) + speed * tm * np.array([c, s])
    return out


# --------------------------------------------------------------------------------------------
# Camera: pinhole with tilt and Brown-Conrady distortion (OpenCV's k1 k2 p1 p2 k3 convention)
# --------------------------------------------------------------------------------------------
@dataclass
class PinholeCamera:
    width: int
    height: int
    f: float                               # px
    centre: np.ndarray                     # camera centre (x, y, z) in m
    rot: np.ndarray                        # world -> camera rotation (3 x 3)
    dist: np.ndarray                       # k1, k2, p1, p2, k3

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.f, 0, (self.width - 1) / 2], [0, self.f, (self.height - 1) / 2],
                         [0, 0, 1.0]])

    def _distort(self, x, y):
        k1, k2, p1, p2, k3 = self.dist
        r2 = x * x + y * y
        rad = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 ** 3
        xd = x * rad + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * rad + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        return xd, yd

    def project(self, pts: np.ndarray) -> np.ndarray:
        """Pixels (M x 2) of world points (M x 3)."""
        pc = (np.asarray(pts, float).reshape(-1, 3) - self.centre) @ self.rot.T
        x, y = pc[:, 0] / pc[:, 2], pc[:, 1] / pc[:, 2]
        xd, yd = self._distort(x, y)
        return np.column_stack([self.f * xd + (self.width - 1) / 2,
                                self.f * yd + (self.height - 1) / 2])

    def rays(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Unit world directions (... x 3) of the rays through pixels (u, v)."""
        xd = (np.asarray(u, float) - (self.width - 1) / 2) / self.f
        yd = (np.asarray(v, float) - (self.height - 1) / 2) / self.f
        x, y = xd.copy(), yd.copy()
        for _ in range(8):                         # invert the distortion by fixed point
            ex, ey = self._distort(x, y)
            x, y = x + (xd - ex), y + (yd - ey)
        d = np.stack([x, y, np.ones_like(x)], axis=-1) @ self.rot
        return d / np.linalg.norm(d, axis=-1, keepdims=True)


def look_down(yaw: float, tilt_x: float, tilt_y: float) -> np.ndarray:
    """World -> camera rotation for a camera looking down (image u ~ +x, v ~ -y), tilted by
    ``tilt_x``/``tilt_y`` rad about the camera's x/y axes."""
    base = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])
    c, s = math.cos(yaw), math.sin(yaw)
    rz = np.array([[c, s, 0], [-s, c, 0], [0, 0, 1.0]])
    cx, sx = math.cos(tilt_x), math.sin(tilt_x)
    cy, sy = math.cos(tilt_y), math.sin(tilt_y)
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    return rx @ ry @ base @ rz


def frame_camera(width, height, tilt_x, tilt_y, dist, margin, height_m=1.4) -> PinholeCamera:
    """A camera ``height_m`` up, aimed at the container centre, zoomed so that the container
    plus ``margin`` m just fits (walls and floor in view)."""
    rot = look_down(0.0, tilt_x, tilt_y)
    target = np.array([BOX_X / 2, BOX_Y / 2, 0.0])
    axis = rot[2]                                # optical axis in world coordinates
    centre = target - axis * (height_m / -axis[2])
    cam = PinholeCamera(width, height, 100.0, centre, rot, np.asarray(dist, float))
    corners = np.array([[x, y, 0.0] for x in (-margin, BOX_X + margin)
                        for y in (-margin, BOX_Y + margin)])
    pc = (corners - centre) @ rot.T
    x, y = np.abs(pc[:, 0] / pc[:, 2]), np.abs(pc[:, 1] / pc[:, 2])
    cam.f = float(min((width / 2 - 2) / x.max(), (height / 2 - 2) / y.max()))
    return cam


# --------------------------------------------------------------------------------------------
# Variants
# --------------------------------------------------------------------------------------------
@dataclass
class Variant:
    seed: int
    width: int = 640
    height: int = 360
    fps: float = 100.0
    duration: float = 1.6
    frequency: float = 1.5           # Hz
    beta0: float = 0.9               # rad
    speed: float = 0.05              # m/s
    start: tuple = (0.45, 0.18)
    heading: float = 0.0
    ball: float = 0.012              # diameter (m)
    head_colour: tuple = (40, 110, 230)   # BGR
    tail_colour: tuple = (200, 120, 40)
    bed_colour: tuple = (150, 185, 205)
    grain_ratio: float = 0.5         # grain diameter / ball diameter
    gradient: float = 0.3
    flicker: float = 0.0
    blur: float = 0.5                # exposure / frame interval
    noise: float = 2.0               # read noise sigma (grey levels)
    bitrate_kbps: int = 2500
    tether: bool = False
    hand: tuple | None = None        # (t_start, t_end) of a hand passing over the head
    tilt: tuple = (0.0, 0.0)         # rad about camera x and y
    dist: tuple = (0.0, 0.0, 0.0, 0.0, 0.0)
    drops: tuple = ()                # nominal frame indices the camera lost
    margin: float = 0.07             # m of wall and floor in view around the container
    light: tuple = (0.3, -0.2, 1.0)  # towards the lamp (world)
    tags: tuple = field(default_factory=tuple)


def random_variant(seed: int, width: int = 640, height: int = 360, duration: float = 1.6
                   ) -> Variant:
    """A randomised variant; everything follows from ``seed``."""
    rng = np.random.default_rng([seed, 20])
    tags = []
    ball = float(rng.uniform(0.008, 0.030))
    bed = np.array(rng.choice([(150, 185, 205), (60, 90, 120), (170, 170, 170), (95, 120, 140),
                               (200, 215, 225)]), float) * rng.uniform(0.85, 1.1)
    bed = tuple(int(v) for v in np.clip(bed, 20, 235))
    palette = [(40, 110, 230), (200, 120, 40), (40, 40, 150), (60, 160, 60), (30, 200, 230),
               (240, 240, 240), (35, 35, 35), (150, 60, 150)]
    kind = rng.integers(0, 4)
    if kind == 0:                                   # two different hues
        i, j = rng.choice(len(palette), 2, replace=False)
        hc, tc = palette[i], palette[j]
    elif kind == 1:                                 # the same colour on both
        hc = tc = palette[rng.integers(len(palette))]
        tags.append("same-colour pair")
    elif kind == 2:                                 # darker / brighter than the bed
        k = rng.choice([0.45, 0.6, 1.35])
        hc = tc = tuple(int(min(v * k, 250)) for v in bed)
        tags.append("darker than bed" if k < 1 else "brighter than bed")
    else:                                           # the bed's own colour
        hc = tc = bed
        tags.append("bed colour")
    hand = None
    if rng.random() < 0.3:
        t0 = float(rng.uniform(0.3, 0.8))
        hand = (t0, t0 + float(rng.uniform(0.15, 0.4)))
        tags.append("hand")
    tether = bool(rng.random() < 0.4)
    if tether:
        tags.append("tether")
    tilt = tuple(float(v) for v in rng.uniform(-1, 1, 2) * math.radians(15) * rng.random())
    dist = (float(rng.uniform(-0.25, 0.08)), float(rng.uniform(-0.05, 0.05)),
            float(rng.uniform(-0.002, 0.002)), float(rng.uniform(-0.002, 0.002)), 0.0)
    n = int(round(duration * 100))
    drops = ()
    if rng.random() < 0.4:
        runs = []
        for _ in range(rng.integers(1, 4)):
            a = int(rng.integers(5, n - 10))
            runs += list(range(a, a + int(rng.integers(1, 4))))
        drops = tuple(sorted(set(runs)))
        tags.append("dropped frames")
    start = (float(rng.uniform(0.35, 0.6)), float(rng.uniform(0.14, 0.22)))
    heading = float(rng.uniform(-0.25, 0.25))
    if rng.random() < 0.15:                         # the head swims out of the picture
        start = (BOX_X - 0.30, start[1])
        heading = 0.0
        tags.append("leaves frame")
    v = Variant(seed=seed, width=width, height=height, duration=duration,
                frequency=float(rng.uniform(1.3, 2.2)), beta0=float(rng.uniform(0.6, 1.15)),
                speed=float(rng.uniform(0.02, 0.07)), start=start, heading=heading, ball=ball,
                head_colour=tuple(int(c) for c in hc), tail_colour=tuple(int(c) for c in tc),
                bed_colour=bed, grain_ratio=float(rng.uniform(0.25, 0.8)),
                gradient=float(rng.uniform(0, 0.5)), flicker=float(rng.uniform(0, 0.12)),
                blur=float(rng.uniform(0, 1.0)), noise=float(rng.uniform(0.5, 4)),
                bitrate_kbps=int(rng.uniform(1.0, 4.0) * width * height * 100 / 640 / 360 / 100
                                 * 1000),
                tether=tether, hand=hand, tilt=tilt, dist=dist, drops=drops,
                margin=float(rng.uniform(0.03, 0.12)),
                light=(float(rng.uniform(-0.5, 0.5)), float(rng.uniform(-0.5, 0.5)), 1.0),
                tags=tuple(tags))
    if "leaves frame" in tags:
        v.margin = -0.04
        v.speed = max(v.speed, 0.05)
    return v


# --------------------------------------------------------------------------------------------
# Rendering
# --------------------------------------------------------------------------------------------
TEXEL = 0.0004        # m per texel of the surface texture (finer than any pixel used here)
EXTENT = (-0.35, -0.35, BOX_X + 0.35, BOX_Y + 0.35)   # textured surface region (m)


def surface_texture(v: Variant, rng) -> np.ndarray:
    """BGR texture of the surface over :data:`EXTENT`: sand of grain discs inside the
    container, a 15 mm grey wall rim with bolts, and a lab floor with clutter outside."""
    x0, y0, x1, y1 = EXTENT
    w, h = int((x1 - x0) / TEXEL), int((y1 - y0) / TEXEL)
    tex = np.empty((h, w, 3), np.uint8)
    tex[:] = (70, 72, 75)                                           # floor
    floor_noise = rng.normal(0, 6, (h // 8 + 1, w // 8 + 1, 1))
    tex[:] = np.clip(tex + cv2.resize(floor_noise, (w, h))[:, :, None], 0, 255).astype(np.uint8)

    def px(x, y):
        return int((x - x0) / TEXEL), int((y - y0) / TEXEL)

    wall = 0.015
    cv2.rectangle(tex, px(-wall, -wall), px(BOX_X + wall, BOX_Y + wall), (150, 150, 150), -1)
    bed = np.array(v.bed_colour, float)
    cv2.rectangle(tex, px(0, 0), px(BOX_X, BOX_Y), tuple(float(c) * 0.45 for c in bed), -1)
    g = max(v.grain_ratio * v.ball, 0.0015)                   # grain diameter (m)
    n = int(1.5 * BOX_X * BOX_Y / (math.pi * g * g / 4))
    gx = rng.uniform(0, BOX_X, n)
    gy = rng.uniform(0, BOX_Y, n)
    gr = 0.5 * g * rng.uniform(0.8, 1.15, n) / TEXEL
    tone = rng.uniform(0.7, 1.15, n)
    sand = tex.copy()
    for x, y, r, k in zip(gx, gy, gr, tone):
        c = px(x, y)
        col = tuple(float(min(b * k, 255)) for b in bed)
        cv2.circle(sand, c, max(int(r), 1), col, -1, cv2.LINE_8)
        if r > 3:      # a lighter cap: grains are rounded
            cv2.circle(sand, c, max(int(0.45 * r), 1),
                       tuple(float(min(b * k * 1.12, 255)) for b in bed), -1, cv2.LINE_8)
    inside = np.zeros((h, w), np.uint8)
    cv2.rectangle(inside, px(0, 0), px(BOX_X, BOX_Y), 255, -1)
    tex[inside > 0] = sand[inside > 0]
    # Look-alikes outside the container: bolts on the wall rim, clutter on the floor.
    for k in range(16):
        s = k / 15
        for x, y in ((s * BOX_X, -wall / 2), (s * BOX_X, BOX_Y + wall / 2)):
            cv2.circle(tex, px(x, y), int(0.4 * v.ball / TEXEL), (95, 95, 100), -1, cv2.LINE_AA)
    for _ in range(10):
        x = rng.uniform(x0, x1)
        y = rng.choice([rng.uniform(y0, -0.03), rng.uniform(BOX_Y + 0.03, y1)])
        col = tuple(float(c) for c in (v.head_colour if rng.random() < 0.5 else v.tail_colour))
        cv2.circle(tex, px(x, y), int(0.5 * v.ball * rng.uniform(0.7, 1.4) / TEXEL), col, -1,
                   cv2.LINE_AA)
    return tex


class Scene:
    """Everything static of one variant (camera, surface image as seen, light), then frames."""

    def __init__(self, v: Variant):
        self.v = v
        rng = np.random.default_rng([v.seed, 21])
        self.cam = frame_camera(v.width, v.height, v.tilt[0], v.tilt[1], v.dist, v.margin)
        tex = surface_texture(v, rng)
        uu, vv = np.meshgrid(np.arange(v.width, dtype=float), np.arange(v.height, dtype=float))
        d = self.cam.rays(uu, vv)
        t = -self.cam.centre[2] / d[..., 2]
        gx = self.cam.centre[0] + t * d[..., 0]
        gy = self.cam.centre[1] + t * d[..., 1]
        mx = ((gx - EXTENT[0]) / TEXEL - 0.5).astype(np.float32)
        my = ((gy - EXTENT[1]) / TEXEL - 0.5).astype(np.float32)
        # Area-average the texture to about the pixel footprint first (no aliasing).
        foot = self.cam.centre[2] / self.cam.f / TEXEL
        k = max(1, int(foot))
        if k > 1:
            small = cv2.resize(tex, (tex.shape[1] // k, tex.shape[0] // k),
                               interpolation=cv2.INTER_AREA)
            mx, my = (mx + 0.5) / k - 0.5, (my + 0.5) / k - 0.5
        else:
            small = tex
        self.background = cv2.remap(small, mx, my, cv2.INTER_LINEAR).astype(np.float32)
        u = np.linspace(-1, 1, v.width, dtype=np.float32)[None, :]
        w = np.linspace(-1, 1, v.height, dtype=np.float32)[:, None]
        self.gain = (1 + v.gradient * (0.5 * u + 0.3 * w) - 0.25 * v.gradient * (u * u + w * w))
        self.light = np.array(v.light, float) / np.linalg.norm(v.light)
        rng = np.random.default_rng([v.seed, 22])
        # A few standard-normal fields, scaled per frame (read + shot noise).
        self.noise_fields = [rng.standard_normal((v.height, v.width, 3)).astype(np.float32)
                             for _ in range(4)]
        self.frame = 0

    def markers(self, t: np.ndarray) -> np.ndarray:
        """Ball centres (T x 2 x 3, m): head (S1) and tail (S7), mast height up."""
        v = self.v
        c = segment_centres(t, v.frequency, v.beta0, 1.0, v.speed, v.start, v.heading)
        out = np.zeros((len(c), 2, 3))
        out[:, 0, :2], out[:, 1, :2] = c[:, 0], c[:, -1]
        out[:, :, 2] = MAST_HEIGHT
        return out

    def _ball_layer(self, img_shape, centre3, colour, box):
        """(premultiplied colour, alpha) of a ray-traced ball in pixel box (x0, y0, x1, y1)."""
        x0, y0, x1, y1 = box
        ss = 3
        sub = (np.arange(ss) + 0.5) / ss - 0.5
        us = (np.arange(x0, x1)[:, None] + sub[None, :]).ravel()
        vs = (np.arange(y0, y1)[:, None] + sub[None, :]).ravel()
        uu, vv = np.meshgrid(us, vs)
        d = self.cam.rays(uu, vv)
        oc = self.cam.centre - centre3
        r = 0.5 * self.v.ball
        b = d @ oc
        disc = b * b - (oc @ oc - r * r)
        hit = disc > 0
        tt = -b - np.sqrt(np.maximum(disc, 0))
        p = self.cam.centre + tt[..., None] * d
        nrm = (p - centre3) / r
        lam = np.clip(nrm @ self.light, 0, 1)
        half = self.light - d
        half /= np.linalg.norm(half, axis=-1, keepdims=True)
        spec = np.clip(np.sum(nrm * half, axis=-1), 0, 1) ** 40
        col = (0.3 + 0.75 * lam)[..., None] * np.asarray(colour, float) + 120 * spec[..., None]
        col *= hit[..., None]
        hh, ww = y1 - y0, x1 - x0
        a = hit.reshape(hh, ss, ww, ss).mean(axis=(1, 3))
        c = col.reshape(hh, ss, ww, ss, 3).mean(axis=(1, 3))
        return c, a

    def _hand_polys(self, t):
        v = self.v
        if v.hand is None or not v.hand[0] <= t <= v.hand[1]:
            return []
        s = (t - v.hand[0]) / (v.hand[1] - v.hand[0])
        head0 = self.markers(np.array([0.5 * (v.hand[0] + v.hand[1])]))[0, 0, :2]
        p = head0 + np.array([-0.12 + 0.24 * s, 0.2 - 0.4 * s])
        z = 0.18
        polys = []
        palm = [p + np.array([a, b]) for a, b in ((-0.04, -0.035), (0.04, -0.035), (0.045, 0.035),
                                                   (-0.04, 0.04))]
        polys.append(palm)
        for k in range(4):
            bx = p + np.array([-0.03 + 0.02 * k, 0.035])
            polys.append([bx + [-0.008, 0], bx + [0.008, 0], bx + [0.008, 0.07],
                          bx + [-0.008, 0.07]])
        return [self.cam.project(np.column_stack([np.array(q), np.full(len(q), z)]))
                for q in polys]

    def render(self, t: float, dt: float) -> tuple[np.ndarray, dict]:
        """One frame at ``t`` (exposure ``blur * dt`` centred on it) and its truth."""
        v = self.v
        img = self.background.copy()
        k = 3 if v.blur > 0 else 1
        ts = t + (np.linspace(-0.5, 0.5, k) * v.blur * dt if k > 1 else np.zeros(1))
        balls = self.markers(ts)                                   # k x 2 x 3
        mid = self.markers(np.array([t]))[0]
        # Masts: thin dark rods from the surface to the ball.
        for j in range(2):
            g = mid[j].copy()
            g[2] = 0.0
            a, b = self.cam.project(np.array([g, mid[j] - [0, 0, 0.5 * v.ball]]))
            th = max(1, int(round(0.004 * self.cam.f / self.cam.centre[2])))
            cv2.line(img, tuple(int(round(c)) for c in a), tuple(int(round(c)) for c in b),
                     (55, 55, 60), th, cv2.LINE_AA)
        if v.tether:
            top = mid[1] + [0, 0, 0.5 * v.ball]
            anchor = np.array([-0.25, BOX_Y / 2 + 0.05, 0.25])
            s = np.linspace(0, 1, 30)[:, None]
            curve = (1 - s) * top + s * anchor
            curve[:, 2] -= 0.06 * np.sin(np.pi * s[:, 0])
            curve[:, 2] = np.maximum(curve[:, 2], 0.01)
            uv = self.cam.project(curve)
            cv2.polylines(img, [np.round(uv * 4).astype(np.int32).reshape(-1, 1, 2)], False,
                          (30, 30, 35), max(1, int(round(0.003 * self.cam.f / 1.4))),
                          cv2.LINE_AA, 2)
        radius_px = []
        for j, colour in enumerate((v.head_colour, v.tail_colour)):
            uv = self.cam.project(balls[:, j])
            rp = 0.5 * v.ball * self.cam.f / np.linalg.norm(mid[j] - self.cam.centre) * 1.3 + 2
            radius_px.append(rp / 1.3)
            x0 = int(max(math.floor(uv[:, 0].min() - rp), 0))
            x1 = int(min(math.ceil(uv[:, 0].max() + rp), v.width))
            y0 = int(max(math.floor(uv[:, 1].min() - rp), 0))
            y1 = int(min(math.ceil(uv[:, 1].max() + rp), v.height))
            if x1 <= x0 or y1 <= y0:
                continue
            acc_c, acc_a = 0.0, 0.0
            for m in range(k):
                c, a = self._ball_layer(img.shape, balls[m, j], colour, (x0, y0, x1, y1))
                acc_c, acc_a = acc_c + c / k, acc_a + a / k
            patch = img[y0:y1, x0:x1]
            img[y0:y1, x0:x1] = patch * (1 - acc_a[..., None]) + acc_c
        hands = self._hand_polys(t)
        for q in hands:
            cv2.fillPoly(img, [np.round(q * 4).astype(np.int32).reshape(-1, 1, 2)],
                         (120, 150, 200), cv2.LINE_AA, 2)
        gain = self.gain * (1 + v.flicker * math.sin(2 * math.pi * 13.0 * t + 1.3))
        img = img * gain[..., None].astype(np.float32)
        shot = self.noise_fields[self.frame % len(self.noise_fields)]
        self.frame += 1
        img = img + shot * np.sqrt(v.noise ** 2 + 0.02 * np.maximum(img, 0))
        uv_true = self.cam.project(mid)
        occluded = [any(cv2.pointPolygonTest(q.astype(np.float32).reshape(-1, 1, 2),
                                             (float(p[0]), float(p[1])), True) > -radius_px[j]
                        for q in hands) for j, p in enumerate(uv_true)]
        in_view = [bool(radius_px[j] <= p[0] <= v.width - 1 - radius_px[j]
                        and radius_px[j] <= p[1] <= v.height - 1 - radius_px[j])
                   for j, p in enumerate(uv_true)]
        return np.clip(img, 0, 255).astype(np.uint8), {
            "world": mid[:, :2], "pixels": uv_true, "occluded": occluded, "in_view": in_view}

    def calibration(self) -> dict:
        """The CONTRACT §7 file of this camera (exact), no marker hints."""
        xs, ys = np.linspace(0.03, BOX_X - 0.03, 5), np.linspace(0.03, BOX_Y - 0.03, 3)
        world = np.array([[x, y, 0.0] for y in ys for x in xs])
        uv = self.cam.project(world)
        return {"image_points": [[float(a), float(b)] for a, b in uv],
                "world_points": [[float(a), float(b)] for a, b, _ in world],
                "camera_position": [float(c) for c in self.cam.centre],
                "marker_height": MAST_HEIGHT,
                "camera_matrix": self.cam.K.tolist(),
                "dist_coeffs": [float(c) for c in self.cam.dist]}


@dataclass
class Truth:
    video: Path
    calibration: Path
    variant: Variant
    times: np.ndarray            # presentation times of the frames in the file (s)
    head: np.ndarray             # T x 2 (m)
    tail: np.ndarray
    head_px: np.ndarray
    tail_px: np.ndarray
    visible: np.ndarray          # T x 2 bool: in view and not occluded (head, tail)
    speed: float


def ffmpeg_exe() -> str:
    import imageio_ffmpeg

    return imageio_ffmpeg.get_ffmpeg_exe()


def make(v: Variant, path: str | Path) -> Truth:
    """Render variant ``v``, encode it (H.264, real timestamps) to ``path``, write
    ``<path>.calib.yaml``; return the truth at every frame in the file."""
    path = Path(path)
    scene = Scene(v)
    n = int(round(v.duration * v.fps))
    keep = [i for i in range(n) if i not in set(v.drops)]
    expr = "N"
    prev = -1
    for m, i in enumerate(keep):
        if m > 0 and i - prev > 1:
            expr += f"+gte(N\\,{m})*{i - prev - 1}"
        prev = i
    fps = int(round(v.fps))
    cmd = [ffmpeg_exe(), "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "bgr24",
           "-s", f"{v.width}x{v.height}", "-r", str(fps), "-i", "-",
           "-vf", f"setpts=({expr})/({fps}*TB)", "-c:v", "libx264", "-preset", "veryfast",
           "-b:v", f"{v.bitrate_kbps}k", "-pix_fmt", "yuv420p", "-fps_mode", "passthrough",
           "-video_track_timescale", str(fps * 10), str(path)]
    proc = subprocess.Popen(cmd, stdin=subprocess.PIPE)
    rows = []
    try:
        for i in keep:
            t = i / v.fps
            img, truth = scene.render(t, 1.0 / v.fps)
            proc.stdin.write(img.tobytes())
            rows.append((t, truth))
    finally:
        proc.stdin.close()
        if proc.wait() != 0:
            raise RuntimeError(f"ffmpeg failed on {path}")
    calib = path.with_suffix(".calib.yaml")
    calib.write_text(yaml.safe_dump(scene.calibration(), sort_keys=False,
                                    default_flow_style=None))
    times = np.array([r[0] for r in rows])
    world = np.array([r[1]["world"] for r in rows])
    pix = np.array([r[1]["pixels"] for r in rows])
    vis = np.array([[r[1]["in_view"][j] and not r[1]["occluded"][j] for j in range(2)]
                    for r in rows])
    return Truth(path, calib, v, times, world[:, 0], world[:, 1], pix[:, 0], pix[:, 1], vis,
                 v.speed)


def run_config_mapping(v: Variant) -> dict:
    """Run-configuration changes (CONTRACT §5) matching the variant's gait."""
    return {"wave": {"frequency": v.frequency, "amplitude": v.beta0, "ramp_cycles": 0.0,
                     "periods": 1.0, "motors": 6}}


def describe(v: Variant) -> dict:
    d = asdict(v)
    d["tags"] = list(v.tags)
    return d
