"""Linking detections into the head and tail tracks: identity, prediction, gaps, status.

:class:`FrameTracker` runs frame by frame (the offline pipeline and the live ROS node share
it). Each marker is searched in a small window around its constant-velocity prediction; a
marker that is not found is ``predicted`` for up to ``max_predict_s`` and ``lost`` after that;
lost (or never seen) markers are searched in the whole frame and re-acquired only where the
geometry fits (distance to the other marker, distance to where it was). Candidates must look
like the marker: its colour is learned from the first confident detections (or given by the
calibration's colour hint), which keeps hands, the tether wire and bed look-alikes out.

Identity: at the start the head is the marker further along the expected heading
(``robot.start.heading``); afterwards by continuity. Whenever both are seen the head must be
ahead of the tail along the direction of travel; if not, the labels are swapped back and the
swap is reported. :func:`fill_gaps` then (offline) interpolates short gaps between detections
and marks long ones ``lost`` - positions are never invented over long gaps.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from collections import Counter, deque

from . import acquire, locate, preprocess
from .calibration import Calibration
from .template import BallTemplate

DETECTED, PREDICTED, INTERPOLATED, LOST = "detected", "predicted", "interpolated", "lost"
STATUSES = (DETECTED, PREDICTED, INTERPOLATED, LOST)
NAMES = ("head", "tail")


@dataclass
class TrackerParams:
    """Tuning of the linker (times in s, speeds in m/s, colours in BGR units)."""

    min_score: float = 0.55          # snr >= ~6
    max_predict_s: float = 0.10      # online prediction horizon before a marker is lost
    max_gap_s: float = 0.25          # offline: longest gap that is interpolated
    #: Both horizons are also capped to this fraction of a wave cycle: a marker swings
    #: sinusoidally, and a cubic across 0.15 cycle stays within ~0.2 mm of it.
    max_gap_cycles: float = 0.15

    def horizons(self, frequency: float | None) -> tuple[float, float]:
        """(prediction, interpolation) horizons in s for a wave of ``frequency`` Hz."""
        if not frequency:
            return self.max_predict_s, self.max_gap_s
        cap = self.max_gap_cycles / frequency
        return min(self.max_predict_s, cap), min(self.max_gap_s, cap)
    max_speed: float = 1.5           # fastest credible marker speed (sets search windows)
    #: Max distance between unit BGR vectors (chromaticity, so light changes do not matter)
    #: of a candidate and the learned marker colour, and the accepted brightness ratio.
    colour_tol: float = 0.10
    brightness_range: tuple[float, float] = (0.5, 2.0)
    area_range: tuple[float, float] = (0.7, 1.4)  # accepted blob size / learned size
    learn_frames: int = 15           # detections used to learn each marker's colour
    global_every: int = 2            # frames between whole-frame searches while a marker is lost
    #: To start tracking, both markers must stand out from every other blob of their size in
    #: the frame by this snr factor (a bed of look-alikes alone never starts a track).
    init_contrast: float = 1.25


#: Above this mean fraction of background samples in doubt (acquire.Background.unsure), a
#: difference to the background does not show that something moves there.
GHOST_UNSURE = 0.3
#: A marker must move at least this far (px) over its first :data:`STILL_FRAMES`
#: detections (as its template places them); one that does not is a "ghost": where something stood
#: still while the background was learned (a hand held over the bed), the bed seen again
#: differs from the background, and stays put.
STILL_PX = 0.3
STILL_FRAMES = 6
#: Motion is seen against a frame this far away in time (s); a blob of which less than
#: MOVED_FRACTION of the pixels changed over it does not move.
MOTION_LAG = 0.05
MOVED_FRACTION = 0.4
#: Detections of a marker before its appearance template starts learning.
TEMPLATE_AFTER = 15


@dataclass
class MarkerState:
    name: str
    xy: np.ndarray | None = None      # last detected pixel position
    vel: np.ndarray = field(default_factory=lambda: np.zeros(2))  # px/s
    t_last: float = -math.inf        # time of the last detection (s)
    colour: np.ndarray | None = None  # learned BGR appearance
    area: float | None = None        # learned blob size (see locate.Candidate.area)
    n_det: int = 0
    noise: tuple[float, float] | None = None
    noise_age: int = 0
    radius: float | None = None      # ball radius in the image (px), measured at acquisition
    template: BallTemplate | None = None   # the ball's mean appearance, once its size is known
    #: Detections made before the template was ready, with the image around each (offline
    #: results are placed again by the template once it is; see FrameTracker._place_early).
    early: list = field(default_factory=list)

    def predict(self, t: float) -> np.ndarray | None:
        if self.xy is None:
            return None
        return self.xy + self.vel * (t - self.t_last)


@dataclass
class Observation:
    """One marker in one frame: pixel position (NaN when lost), score in [0, 1], status."""

    x: float
    y: float
    score: float
    status: str


@dataclass
class SwapEvent:
    t: float
    reason: str


class FrameTracker:
    """Online head/tail tracker: call :meth:`update` with each frame (BGR) and its time (s)."""

    def __init__(self, calib: Calibration, cfg=None, params: TrackerParams | None = None,
                 seeds: dict[str, tuple[float, float]] | None = None):
        """``seeds``: optional first-frame pixel positions ``{"head": (u, v), "tail": ...}``
        given by the user (DLTdv/Tracker style); each starts its marker's track."""
        self.calib = calib
        self.seeds = dict(seeds or {})
        self.params = params or TrackerParams()
        self.max_predict, self.max_gap = self.params.horizons(
            cfg.wave.frequency if cfg is not None else None)
        self.radius = calib.marker_radius_px()
        heading = float(cfg.robot.start.heading) if cfg is not None else 0.0
        self.travel = np.array([math.cos(heading), math.sin(heading)])   # world unit vector
        if cfg is not None:
            sep = (cfg.robot.segments - 1) * cfg.robot.segment_length
        else:
            sep = 0.41
        self.sep_range = (0.45 * sep, 1.15 * sep)                       # head-tail distance, m
        self.states = {n: MarkerState(n) for n in NAMES}
        self.specs: dict[str, preprocess.FeatureSpec] | None = None
        self.swaps: list[SwapEvent] = []
        self.frame_index = 0
        self._last_global = -10**9
        self._last_t: float | None = None
        self._frame_dt = 0.01          # s, refined from the frame times
        # The static scene (bed, walls, floor), learned over time: markers are what moves.
        self.background = acquire.Background(
            factor=max(1, int(acquire.SCALE_RANGE[0] * self.radius / 2.0)))
        #: Why the markers could not be found, frame by frame (reason -> frames), per marker.
        self.reasons = {n: Counter() for n in NAMES}
        #: The last acquisition attempt (candidates and choice), for previews.
        self.last_attempt: acquire.PairChoice | None = None
        self.hinted = {n: n in calib.marker_colors for n in NAMES}
        #: Ghosts found (px): blobs that were taken for a marker but never moved.
        self._ghosts: list[np.ndarray] = []
        #: The frame being tracked (set by update), for the tests that look at it again.
        self._frame: np.ndarray | None = None
        #: Frames to see motion against: the last few, and (offline) the first ones of the
        #: video from prime(), so that the very first frame can be judged too.
        self._recent: deque = deque(maxlen=8)
        self._ahead: list = []

    def prime(self, frames) -> None:
        """Learn the static background from frames ``(t_s, bgr)`` sampled over the video
        before tracking it (offline: the first seconds), so acquisition can start at once."""
        for t, img in frames:
            self.background.offer(img, t)
            if not self._ahead or t - self._ahead[0][0] <= 2 * MOTION_LAG:
                self._ahead.append((t, img))

    # ---- set-up on the first frame ------------------------------------------------------------------
    def _init_specs(self, img: np.ndarray) -> None:
        bed = preprocess.bed_colour(img)
        self.bed = bed
        specs = {}
        for n in NAMES:
            hint = self.calib.marker_colors.get(n)
            d = preprocess.colour_direction(hint, bed) if hint is not None else None
            specs[n] = preprocess.FeatureSpec(self.radius, preprocess.unit(bed), d)
        self.specs = specs
        hh, th = specs["head"].hint, specs["tail"].hint
        #: Distinct colour hints decide identity on their own (no direction-of-travel rule).
        self.by_colour = hh is not None and th is not None and not np.allclose(hh, th, atol=0.05)

    # ---- geometry helpers ---------------------------------------------------------------------------
    def _world(self, xy: np.ndarray) -> np.ndarray:
        return self.calib.image_to_world(np.asarray(xy, float).reshape(1, 2))[0]

    def _max_step_px(self, dt: float) -> float:
        """Farthest a marker can move in ``dt`` s (px)."""
        return self.params.max_speed * dt * self.calib.pixels_per_metre()

    def _learn_appearance(self, img: np.ndarray, n: str, blob: acquire.Blob) -> None:
        """Radius and feature of marker ``n`` from a confident acquisition ``blob``: the ball's
        colour against the bed under it (from the background); a ball of the bed's own colour
        is tracked by its difference to the background."""
        st = self.states[n]
        st.radius = float(blob.radius)
        if self.hinted[n]:
            self.specs[n] = preprocess.FeatureSpec(st.radius, self.specs[n].bed, self.specs[n].hint)
            return
        c_m = locate.ball_colour(img, blob.x, blob.y, st.radius)
        bg = self.background.region(int(blob.x - st.radius), int(blob.y - st.radius),
                                    int(blob.x + st.radius) + 1, int(blob.y + st.radius) + 1)
        c_b = (bg.reshape(-1, 3).mean(axis=0) if bg is not None and bg.size else self.bed)
        d = preprocess.colour_direction(c_m, c_b)
        weak = d is None or float(np.linalg.norm(np.asarray(c_m, float) - c_b)) < 30.0
        # With a background, the difference to it is the feature: static look-alikes (grains,
        # bolts, clutter) vanish from it whatever their colour.
        self.specs[n] = preprocess.FeatureSpec(st.radius, preprocess.unit(c_b),
                                               None if weak else d,
                                               motion=self.background.ready,
                                               motion_level=0.4 * float(blob.contrast))
        st.colour, st.area, st.n_det, st.noise = None, None, 0, None
        self.radius = float(np.mean([s.radius for s in self.states.values()
                                     if s.radius is not None]))

    def _blob_candidate(self, img: np.ndarray, n: str, blob: acquire.Blob
                        ) -> locate.Candidate | None:
        """Refine an acquisition blob with marker ``n``'s feature into a candidate."""
        spec = self.specs[n]
        found, _ = locate.locate_roi(img, blob.xy, int(math.ceil(blob.radius)) + 2, spec,
                                     max_n=1, noise=(0.0, locate.MIN_SIGMA),
                                     background=self.background,
                                     mast=self.calib.mast_vector(blob.xy))
        c = found[0] if found else None
        if c is None or np.hypot(*(c.xy - blob.xy)) > blob.radius:
            c = locate.Candidate(blob.x, blob.y, blob.contrast, 0.0, 0.0,
                                 locate.ball_colour(img, blob.x, blob.y, blob.radius), 0.0)
        c.snr = blob.contrast
        c.score = 0.9
        return c

    def _looks_right(self, c: locate.Candidate, st: MarkerState, near: bool = False,
                     template: bool = True) -> bool:
        """Whether candidate ``c`` can be marker ``st``. ``near``: found next to the marker's
        prediction (continuity): there its learned template replaces the size test; a
        candidate found anywhere else (re-acquisition) must pass both, and move.
        ``template=False``: colour and size only (who counts as a look-alike rival)."""
        if c.score < self.params.min_score:
            return False
        frame = self._frame
        r = st.radius or self.radius
        if frame is not None and r:
            # A ball cut by the frame's edge: its centre would be measured inwards (so the
            # margin: the radius, its blur and the codec's edge blocks).
            m = r + 1.0
            if not (m <= c.x <= frame.shape[1] - 1 - m and m <= c.y <= frame.shape[0] - 1 - m):
                return False
        if st.colour is not None and st.n_det >= 3 and self.specs[st.name].motion:
            # Found by motion (any colour, dark ones included): a looser, absolute test that
            # still refuses a hand or the wire, as chromaticity is noisy for dark balls.
            dist = float(np.linalg.norm(np.asarray(c.colour, float) - st.colour))
            if dist > max(45.0, 0.4 * float(np.linalg.norm(st.colour))):
                return False
        elif st.colour is not None and st.n_det >= 3:
            a, b = c.colour, st.colour
            nc = math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])
            ns = math.sqrt(b[0] * b[0] + b[1] * b[1] + b[2] * b[2])
            if nc <= 0 or ns <= 0:
                return False
            dc = math.sqrt(sum((a[k] / nc - b[k] / ns) ** 2 for k in range(3)))
            if dc > self.params.colour_tol:
                return False
            lo, hi = self.params.brightness_range
            if not lo <= nc / ns <= hi:
                return False
        tpl = st.template if template else None
        if tpl is not None and tpl.ready and self._frame is not None:
            # The learned appearance says it better than the blob's size: a ball partly
            # hidden (hand, frame edge) or merged with something does not match it.
            p = tpl.refine(self._frame, c.xy, search=self._tpl_search(st))
            if p is None:
                return False
            if not np.all(np.isfinite(p)):
                return False    # learned, but no room to match it: the ball is cut by the edge
            if near:
                c.x, c.y, c.placed = float(p[0]), float(p[1]), True
                return True
            # Elsewhere the template only vetoes: placing a far candidate by it would move a
            # look-alike onto whatever matches best nearby.
            motion = self._moves(c, st)
            if motion is False:
                return False    # matches the ball's look but is part of the static bed
            if motion is None and not tpl.convincing():
                # Where the background is in doubt (a hand stood there) motion proves
                # nothing: the ball's own look must carry the whole weight.
                return False
        settled = st.n_det >= (self.params.learn_frames if self.specs[st.name].motion else 3)
        if st.area is not None and settled:
            lo, hi = self.params.area_range
            if not lo * st.area <= c.area <= hi * st.area:
                return False  # partly hidden (hand, wire) or merged with something: not trusted
        return True

    @staticmethod
    def _tpl_search(st: MarkerState) -> float:
        """How far (px) the template looks around a candidate: half the ball's radius."""
        return max(2.0, 0.5 * st.radius)

    def _motion_ref(self, t: float) -> np.ndarray | None:
        """The frame (past, or offline the video's first ones) nearest :data:`MOTION_LAG` s
        away from ``t``; None without one at least half that far."""
        best, best_d = None, math.inf
        for tr, img in list(self._recent) + self._ahead:
            lag = abs(tr - t)
            if lag >= 0.5 * MOTION_LAG and abs(lag - MOTION_LAG) < best_d:
                best, best_d = img, abs(lag - MOTION_LAG)
        return best

    def _changed(self, b: acquire.Blob, ref: np.ndarray) -> float:
        """Fraction of the pixels of blob ``b``'s disc (1.2 radii) that differ between the
        current frame and ``ref`` by more than the motion level."""
        img = self._frame
        r = int(math.ceil(1.2 * b.radius))
        x, y = int(round(b.x)), int(round(b.y))
        h, w = img.shape[:2]
        x0, x1, y0, y1 = max(x - r, 0), min(x + r + 1, w), max(y - r, 0), min(y + r + 1, h)
        if x1 <= x0 or y1 <= y0 or ref.shape != img.shape:
            return 1.0
        d = acquire.difference(img[y0:y1, x0:x1], ref[y0:y1, x0:x1], 1.0)
        yy, xx = np.mgrid[y0:y1, x0:x1]
        disc = np.hypot(xx - b.x, yy - b.y) <= 1.2 * b.radius
        return float(np.mean(d[disc] > locate.MOTION_LEVEL)) if disc.any() else 1.0

    def _near_ghost(self, xy: np.ndarray) -> bool:
        return any(np.hypot(*(xy - g)) < 2.0 * self.radius for g in self._ghosts)

    def _is_ghost(self, st: MarkerState) -> bool:
        """Whether the early detections of ``st`` (placed by its template, to a tenth of a
        pixel) never moved, where the background is in doubt: then the track was a ghost, and
        is dropped - its observations become lost, and acquisition avoids the place."""
        obs = [o for o, *_ in st.early[:STILL_FRAMES] if o.status == DETECTED]
        if len(obs) < STILL_FRAMES:
            return False
        pts = np.array([[o.x, o.y] for o in obs])
        if float(np.max(np.hypot(*(pts - pts[0]).T))) >= STILL_PX:
            return False
        # Standing still is not enough (a robot at rest before its wave starts): a ghost is
        # where the background itself is in doubt.
        x, y = (int(round(v)) for v in pts.mean(axis=0))
        r = int(math.ceil(st.radius or self.radius))
        if self.background.unsure(x - r, y - r, x + r + 1, y + r + 1) <= GHOST_UNSURE:
            return False
        self._ghosts.append(pts.mean(axis=0))
        for o, *_ in st.early:
            o.x, o.y, o.score, o.status = math.nan, math.nan, 0.0, LOST
        self.reasons[st.name]["a blob that never moved (the background was learned with "
                              "something standing there)"] += len(st.early)
        self.states[st.name] = MarkerState(st.name)
        return True

    def _moves(self, c: locate.Candidate, st: MarkerState) -> bool | None:
        """Whether the frame differs from the static background at ``c`` (a marker moves
        with the body; a look-alike of the bed's own colour is part of the bed); None where
        the background itself is in doubt (:meth:`.acquire.Background.unsure`)."""
        if not self.background.ready or self._frame is None:
            return True
        r = max(1, int(0.7 * (st.radius or self.radius)))
        x, y = int(round(c.x)), int(round(c.y))
        h, w = self._frame.shape[:2]
        if not (r <= x < w - r and r <= y < h - r):
            return True
        bg = self.background.region(x - r, y - r, x + r + 1, y + r + 1)
        if bg is None or bg.shape[:2] != (2 * r + 1, 2 * r + 1):
            return True
        d = acquire.difference(self._frame[y - r:y + r + 1, x - r:x + r + 1], bg,
                               self.background.frame_gain)
        level = max(locate.MOTION_LEVEL, 0.5 * self.specs[st.name].motion_level)
        if self.background.unsure(x - r, y - r, x + r + 1, y + r + 1) > GHOST_UNSURE:
            return None      # the background is in doubt there: no evidence either way
        return float(np.median(d)) >= level

    # ---- per frame ------------------------------------------------------------------------------------
    def update(self, img: np.ndarray, t: float) -> dict[str, Observation]:
        """Track both markers in frame ``img`` taken at ``t`` s; returns name -> Observation."""
        if self.specs is None:
            self._init_specs(img)
        if self._last_t is not None and t > self._last_t:
            # Typical frame interval (s), robust to the odd dropped frame.
            self._frame_dt += 0.1 * (min(t - self._last_t, 3 * self._frame_dt) - self._frame_dt) \
                if self.frame_index > 1 else (t - self._last_t) - self._frame_dt
        self._last_t = t
        self.background.offer(img, t)
        self.background.set_frame(img)
        self._frame = img            # for the template and motion tests of _looks_right
        found: dict[str, locate.Candidate | None] = {n: None for n in NAMES}
        if self.seeds and self.frame_index == 0:
            self._start_from_seeds(img, found)
        for n in NAMES:
            st = self.states[n]
            if st.xy is None or t - st.t_last > self.max_predict:
                continue
            found[n] = self._search_near(img, st, t)
        # Two markers never share a detection.
        if found["head"] is not None and found["tail"] is not None and \
                np.hypot(*(found["head"].xy - found["tail"].xy)) < 2 * self.radius:
            worse = min(NAMES, key=lambda n: found[n].score)
            found[worse] = None
        missing = [n for n in NAMES if found[n] is None]
        if missing and self.frame_index - self._last_global >= self.params.global_every:
            self._last_global = self.frame_index
            self._reacquire(img, t, found, missing)
        self._check_identity(found, t)
        for n in NAMES:
            if found[n] is not None:
                self._by_template(img, self.states[n], found[n])
        self._note_reasons(img, found, t)
        out = {}
        for n in NAMES:
            st = self.states[n]
            c = found[n]
            if c is not None:
                self._accept(st, c, t)
                out[n] = Observation(c.x, c.y, c.score, DETECTED)
                self._keep_early(img, st, out[n])
            elif st.xy is not None and t - st.t_last <= self.max_predict:
                p = st.predict(t)
                out[n] = Observation(float(p[0]), float(p[1]), 0.0, PREDICTED)
            else:
                out[n] = Observation(math.nan, math.nan, 0.0, LOST)
        self._recent.append((t, img))
        self.frame_index += 1
        return out

    def _search_near(self, img: np.ndarray, st: MarkerState, t: float) -> locate.Candidate | None:
        pred = st.predict(t)
        dt = t - st.t_last
        speed = float(np.hypot(*st.vel))
        r = st.radius or self.radius
        half = 1.5 * r + 3.0 + 0.5 * speed * dt
        if dt > 1.5 * self._frame_dt:  # after misses it may have turned: widen with the time missed
            half += min(self._max_step_px(dt), 8 * r)
        spec = self.specs[st.name]
        refresh = st.noise is None or st.noise_age >= 10
        placed = st.template is not None and st.template.ready
        cands, noise = locate.locate_roi(img, pred, int(math.ceil(half)), spec,
                                         noise=None if refresh else st.noise,
                                         background=self.background,
                                         mast=self.calib.mast_vector(pred),
                                         fit=1 if placed else 2)
        if refresh:
            st.noise, st.noise_age = noise, 0
        st.noise_age += 1
        # The cheapest-looking first: the first that passes is taken (each test may match the
        # template, the costly part).
        for c in sorted(cands, key=lambda c: np.hypot(*(c.xy - pred)) / r + 2 * (1 - c.score)):
            if self._looks_right(c, st, near=True):
                return c
        return None

    def _reacquire(self, img: np.ndarray, t: float, found: dict, missing: list[str]) -> None:
        """Whole-frame search for the ``missing`` markers, gated by geometry and appearance.

        With a static background learned, by motion first (it measures each ball and learns
        its appearance, so the track then follows the ball's silhouette); the spatial
        band-pass search takes what it misses, and is all there is before a background."""
        if self.background.ready:
            self._reacquire_moving(img, t, found, missing)
            missing = [n for n in missing if found[n] is None]
        if missing:
            self._reacquire_spatial(img, t, found, missing)

    def _reacquire_spatial(self, img: np.ndarray, t: float, found: dict, missing: list[str]
                           ) -> None:
        """Whole-frame band-pass search at the nominal scale (markers that stand out in
        colour or brightness from the bed); :meth:`_reacquire_moving` takes what it misses."""
        hh, th = self.specs["head"].hint, self.specs["tail"].hint
        shared = (hh is None and th is None) or (
            hh is not None and th is not None and np.allclose(hh, th, atol=0.05))
        pools = {}
        if shared:
            cands = locate.locate_global(img, self.specs["head"], max_n=10)
            pools = {n: cands for n in NAMES}
        else:
            pools = {n: locate.locate_global(img, self.specs[n], max_n=6) for n in missing}
        taken = [found[n].xy for n in NAMES if found[n] is not None]

        def free(c):
            return all(np.hypot(*(c.xy - p)) > 2 * self.radius for p in taken)

        if len(missing) == 2:
            # Both gone (never seen, or lost together, e.g. after a run of dropped frames): find
            # them as a pair. Searched one by one, each would count the other as a look-alike
            # rival and neither would ever be re-acquired.
            self._initialise(found, pools)
            for n in NAMES:
                if found[n] is not None and t - self.states[n].t_last > self.max_predict:
                    self.states[n].vel = np.zeros(2)  # velocity unknown after a loss
            return
        for n in missing:
            st = self.states[n]
            other = "tail" if n == "head" else "head"
            best, best_cost = None, math.inf
            for c in pools.get(n, []):
                if not free(c) or not self._looks_right(c, st):
                    continue
                w = self._world(c.xy)
                cost = 2 * (1 - c.score)
                if found[other] is not None:
                    d = float(np.hypot(*(w - self._world(found[other].xy))))
                    if not self.sep_range[0] <= d <= self.sep_range[1]:
                        continue
                    # The head lies ahead of the tail along the direction of travel.
                    ahead = float(np.dot(w - self._world(found[other].xy), self.travel))
                    if not self.by_colour and (n == "head") != (ahead > 0):
                        continue
                if st.xy is not None:
                    reach = self._max_step_px(t - st.t_last) + 3 * self.radius
                    dist = float(np.hypot(*(c.xy - st.xy)))
                    if dist > reach:
                        continue
                    cost += dist / reach
                if cost < best_cost:
                    best, best_cost = c, cost
            if best is not None:
                # Like the start: the re-found marker must stand out from the other blobs that
                # look like it (a same-coloured bed offers many), else keep waiting.
                rivals = [c.snr for c in pools.get(n, []) if c is not best and free(c)
                          and np.hypot(*(c.xy - best.xy)) > 2 * self.radius
                          and self._looks_right(c, st, template=False)]
                if rivals and best.snr < self.params.init_contrast * max(rivals):
                    continue
                found[n] = best
                taken.append(best.xy)
                # Velocity is unknown after a loss: start again from rest.
                if t - st.t_last > self.max_predict:
                    st.vel = np.zeros(2)

    def _reacquire_moving(self, img: np.ndarray, t: float, found: dict, missing: list[str]
                          ) -> None:
        """Acquisition by motion: ball-shaped blobs that differ from the static background,
        at any scale; both missing -> a pair (:func:`acquire.choose_pair`), one missing -> the
        blob that fits the other marker and its own last position."""
        r_nom = self.calib.marker_radius_px()
        blobs, _ = acquire.moving_blobs(img, self.background, r_nom)
        taken = [found[n].xy for n in NAMES if found[n] is not None]
        blobs = [b for b in blobs if all(np.hypot(*(b.xy - p)) > 1.5 * b.radius for p in taken)]
        if len(missing) == 2:
            # Blobs found to stand still where a marker was taken (ghosts) are not markers;
            # nor blobs that do not change from a frame a moment away (the bed seen again
            # where the background was learned wrong), while others do.
            blobs = [b for b in blobs if not self._near_ghost(b.xy)]
            ref = self._motion_ref(t)
            if ref is not None:
                moving = [b for b in blobs if self._changed(b, ref) >= MOVED_FRACTION]
                if len(moving) >= 2:
                    blobs = moving
            choice = acquire.choose_pair(blobs, self._world, self.sep_range, self.travel)
            self.last_attempt = choice
            if choice.head is None:
                self._acq_reason = choice.reason
                return
            for n, b in (("head", choice.head), ("tail", choice.tail)):
                if self.states[n].n_det == 0:
                    self._learn_appearance(img, n, b)
                found[n] = self._blob_candidate(img, n, b)
                if t - self.states[n].t_last > self.max_predict:
                    self.states[n].vel = np.zeros(2)
            return
        n = missing[0]
        other = "tail" if n == "head" else "head"
        st = self.states[n]
        w_other = self._world(found[other].xy) if found[other] is not None else None
        fits = []
        for b in blobs:
            b.world = self._world(b.xy)
            if not acquire.inside_container(b.world):
                continue
            # Wide: the learned radius is a silhouette fit (low by up to a third on patchy
            # silhouettes) and a moving blob carries blur.
            if st.radius is not None and not 0.5 <= b.radius / st.radius <= 2.0:
                continue
            cost = 0.0
            if w_other is not None:
                d = float(np.hypot(*(b.world - w_other)))
                if not self.sep_range[0] <= d <= self.sep_range[1]:
                    continue
                ahead = float(np.dot(b.world - w_other, self.travel))
                if not self.by_colour and (n == "head") != (ahead > 0):
                    continue
            if st.xy is not None:
                reach = self._max_step_px(t - st.t_last) + 3 * (st.radius or self.radius)
                dist = float(np.hypot(*(b.xy - st.xy)))
                if dist > reach:
                    continue
                cost += dist / reach
            # A marker seen before keeps what was learned about it (a hand must not teach it).
            c = self._blob_candidate(img, n, b) if st.n_det > 0 else None
            if c is not None and st.n_det >= 3 and not self._looks_right(c, st):
                continue
            fits.append((cost - 0.02 * b.contrast, b, c))
        if not fits:
            self._acq_reason = acquire.NO_BLOB if not blobs else acquire.NO_PAIR
            return
        fits.sort(key=lambda f: f[0])
        if len(fits) > 1 and fits[1][1].contrast * acquire.PAIR_MARGIN > fits[0][1].contrast \
                and st.xy is None:
            self._acq_reason = acquire.AMBIGUOUS
            return
        _, b, c = fits[0]
        if st.n_det == 0:
            self._learn_appearance(img, n, b)
            c = self._blob_candidate(img, n, b)
        found[n] = c
        if t - st.t_last > self.max_predict:
            st.vel = np.zeros(2)

    def _start_from_seeds(self, img: np.ndarray, found: dict) -> None:
        """First frame with user seeds: the strongest marker-like blob near each seed, else
        the seed itself (its colour learned there)."""
        h, w = img.shape[:2]
        r_nom = self.calib.marker_radius_px()
        for n, (u, v) in self.seeds.items():
            best = None
            for scale in (0.5, 0.75, 1.0, 1.5, 2.0, 3.0):
                spec = preprocess.FeatureSpec(scale * r_nom, preprocess.unit(self.bed),
                                              self.specs[n].hint)
                cands, _ = locate.locate_roi(img, np.array([u, v]), int(2 * r_nom) + 2, spec,
                                             max_n=1)
                for c in cands:
                    if np.hypot(c.x - u, c.y - v) <= 1.5 * scale * r_nom + 2 and (
                            best is None or c.snr > best[0].snr):
                        best = (c, scale * r_nom)
            if best is None:
                c = locate.Candidate(float(u), float(v), 0.0, 0.0, 0.9,
                                     locate.ball_colour(img, u, v, r_nom), 0.0)
                best = (c, r_nom)
            c, r = best
            c.score = max(c.score, 0.9)
            self._learn_appearance(img, n, acquire.Blob(c.x, c.y, r, c.snr))
            found[n] = c

    def _note_reasons(self, img: np.ndarray, found: dict, t: float) -> None:
        """Count why each marker without a detection in this frame is missing."""
        reason = getattr(self, "_acq_reason", None) or (
            acquire.NO_BACKGROUND if not self.background.ready else acquire.NO_BLOB)
        h, w = img.shape[:2]
        for n in NAMES:
            if found[n] is not None:
                continue
            st = self.states[n]
            p = st.predict(t)
            r = st.radius or self.radius
            if p is not None and not (r <= p[0] <= w - 1 - r and r <= p[1] <= h - 1 - r):
                self.reasons[n]["the marker left the frame"] += 1
            elif st.xy is not None and t - st.t_last <= self.max_predict:
                self.reasons[n]["hidden or not marker-like for a moment (predicted)"] += 1
            else:
                self.reasons[n][reason] += 1
        self._acq_reason = None

    def _initialise(self, found: dict, pools: dict) -> None:
        """First sight of both: the best-scoring pair at a plausible head-tail distance; the
        head is the one further along the expected heading."""
        best, best_s = None, -1.0
        heads = [c for c in pools["head"] if c.score >= self.params.min_score]
        tails = [c for c in pools["tail"] if c.score >= self.params.min_score]
        for a in heads:
            for b in tails:
                if a is b:
                    continue
                wa, wb = self._world(a.xy), self._world(b.xy)
                if not (acquire.inside_container(wa) and acquire.inside_container(wb)):
                    continue
                d = float(np.hypot(*(wa - wb)))
                if not self.sep_range[0] <= d <= self.sep_range[1]:
                    continue
                if not self.by_colour and np.dot(wa - wb, self.travel) <= 0:
                    continue
                s = a.score + b.score
                if s > best_s:
                    best, best_s = (a, b), s
        if best is None:
            return
        a, b = best
        others = [c.snr for c in list(pools["head"]) + list(pools["tail"])
                  if c is not a and c is not b and
                  min(np.hypot(*(c.xy - a.xy)), np.hypot(*(c.xy - b.xy))) > 2 * self.radius]
        if others and min(a.snr, b.snr) < self.params.init_contrast * max(others):
            return  # the pair does not stand out from the look-alikes: wait for a clearer frame
        found["head"], found["tail"] = best

    def _check_identity(self, found: dict, t: float) -> None:
        h, tl = found["head"], found["tail"]
        if h is None or tl is None:
            return
        wh, wt = self.calib.image_to_world(np.array([h.xy, tl.xy]))
        d = wh - wt
        if not self.by_colour and float(np.dot(d, self.travel)) < 0:
            found["head"], found["tail"] = tl, h
            sh, stt = self.states["head"], self.states["tail"]
            # Swap the learned states too so continuity follows the corrected labels.
            # Everything learned about a physical marker moves with its corrected label.
            for attr in ("xy", "vel", "t_last", "noise", "colour", "area", "n_det", "radius",
                         "template", "early"):
                a, b = getattr(sh, attr), getattr(stt, attr)
                setattr(sh, attr, b)
                setattr(stt, attr, a)
            self.specs["head"], self.specs["tail"] = self.specs["tail"], self.specs["head"]
            self.swaps.append(SwapEvent(float(t), "head fell behind the tail along the direction "
                                                  "of travel; labels swapped back"))
        else:
            # Follow slow turns: the travel direction is the running mean head-tail direction.
            u = d / max(float(np.hypot(*d)), 1e-9)
            v = 0.99 * self.travel + 0.01 * u
            self.travel = v / max(float(np.hypot(*v)), 1e-9)

    #: Early detections kept for placing again (each a small crop of the frame).
    MAX_EARLY = 80

    def _keep_early(self, img: np.ndarray, st: MarkerState, obs: Observation) -> None:
        """Keep a crop around a detection made while the template is not ready yet."""
        if (st.template is not None and st.template.ready) or st.radius is None or \
                len(st.early) >= self.MAX_EARLY:
            return
        r = int(math.ceil(2.6 * st.radius)) + 6   # the template's size and search, with room
        x, y = int(round(obs.x)), int(round(obs.y))
        h, w = img.shape[:2]
        x0, y0 = max(x - r, 0), max(y - r, 0)
        st.early.append((obs, img[y0:min(y + r + 1, h), x0:min(x + r + 1, w)].copy(), x0, y0))

    def _place_early(self, st: MarkerState) -> None:
        """Once the template is ready, place the detections made before it by the template
        too (the objects already returned are updated: offline tracks use them at the end)."""
        for obs, crop, x0, y0 in st.early:
            p = st.template.refine(crop, np.array([obs.x - x0, obs.y - y0]),
                                   search=self._tpl_search(st))
            if p is not None and np.all(np.isfinite(p)):
                obs.x, obs.y = float(p[0] + x0), float(p[1] + y0)
        if not self._is_ghost(st):
            st.early = []

    def _by_template(self, img: np.ndarray, st: MarkerState, c: locate.Candidate) -> None:
        """Place detection ``c`` by the ball's learned appearance (see :mod:`.template`) and
        teach the template this frame's ball. The template is started after
        :data:`TEMPLATE_AFTER` detections (the radius roughly known: its mask is refitted when
        it is centred) so that it is ready when the learned colour and size would take over."""
        if st.radius is None or st.n_det < TEMPLATE_AFTER:
            return
        if st.template is None:
            st.template = BallTemplate(st.radius)
        if c.placed:
            p = c.xy
        else:
            p = st.template.refine(img, c.xy, search=self._tpl_search(st))
            if p is not None and np.all(np.isfinite(p)):
                c.x, c.y, c.placed = float(p[0]), float(p[1]), True
            else:
                p = None
        if st.template.ready:
            if p is not None:
                st.template.offer(img, c.xy)
            return
        bg, origin = None, (0, 0)
        if self.background.ready:
            r = st.template.half + 3
            x, y = int(round(c.x)), int(round(c.y))
            reg = self.background.region(x - r, y - r, x + r + 1, y + r + 1)
            if reg is not None and reg.shape[:2] == (2 * r + 1, 2 * r + 1):
                bg = reg.astype(np.float32) / (self.background.frame_gain or 1.0)
                origin = (x - r, y - r)
        st.template.offer(img, c.xy, bg, mast=self.calib.mast_vector(c.xy), bg_origin=origin)
        if st.template.ready:
            self._place_early(st)

    def _accept(self, st: MarkerState, c: locate.Candidate, t: float) -> None:
        if st.xy is not None and 0 < t - st.t_last <= self.max_predict:
            st.vel = (c.xy - st.xy) / (t - st.t_last)
        st.xy = c.xy
        st.t_last = t
        if st.n_det < self.params.learn_frames:
            st.colour = c.colour if st.colour is None else (st.colour * st.n_det + c.colour) / (st.n_det + 1)
            spec = self.specs[st.name]
            if spec.motion and c.area > 0 and st.radius is not None:
                # The acquisition measured the size roughly; the disc fitted to the ball's
                # silhouette refines it (else the support's area).
                r_new = c.radius if c.radius > 0 else 1.08 * math.sqrt(c.area / math.pi)
                r_nom = self.calib.marker_radius_px()
                r_new = min(max(r_new, acquire.SCALE_RANGE[0] * r_nom),
                            acquire.SCALE_RANGE[1] * r_nom)
                st.radius += (r_new - st.radius) / (st.n_det + 2)
                self.specs[st.name] = preprocess.FeatureSpec(
                    st.radius, spec.bed, spec.hint, spec.motion, spec.motion_level)
        # The size adapts slowly (blur and perspective change it a little across the view).
        if st.area is None:
            st.area = c.area
        else:
            st.area += (c.area - st.area) * (1.0 / (st.n_det + 1) if st.n_det < self.params.learn_frames
                                             else 0.02)
        st.n_det += 1


# --------------------------------------------------------------------------------------------
# Offline gap handling
# --------------------------------------------------------------------------------------------
def fill_gaps(t: np.ndarray, xy: np.ndarray, status: np.ndarray, max_gap_s: float,
              max_predict_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Replace online predictions by what the whole track supports.

    ``xy`` (T x 2) and ``status`` come from the online pass. A run of frames without detection
    whose bracketing detections are at most ``max_gap_s`` apart is ``interpolated`` (a cubic
    through up to 4 detections on each side); a run at the end of the track (no detection
    after it) keeps its ``predicted`` points within ``max_predict_s`` of the last detection;
    everything else is ``lost`` with NaN positions.
    """
    t = np.asarray(t, float)
    xy = np.array(xy, float)
    status = np.array(status, dtype=object)
    det = np.nonzero(status == DETECTED)[0]
    i = 0
    n = len(t)
    while i < n:
        if status[i] == DETECTED:
            i += 1
            continue
        j = i
        while j < n and status[j] != DETECTED:
            j += 1
        # Frames i..j-1 have no detection.
        before = i - 1 if i > 0 else None
        after = j if j < n else None
        if before is not None and after is not None and t[after] - t[before] <= max_gap_s:
            k = np.searchsorted(det, before)
            lo, hi = max(0, k - 3), min(len(det), k + 5)
            idx = det[lo:hi]
            deg = min(3, len(idx) - 1)
            tt = t[idx] - t[before]
            for d in range(2):
                coef = np.polyfit(tt, xy[idx, d], deg)
                xy[i:j, d] = np.polyval(coef, t[i:j] - t[before])
            status[i:j] = INTERPOLATED
        elif before is not None and after is None:
            for k in range(i, j):
                if status[k] == PREDICTED and t[k] - t[before] <= max_predict_s:
                    continue
                status[k] = LOST
                xy[k] = np.nan
        else:
            status[i:j] = LOST
            xy[i:j] = np.nan
        i = j
    return xy, status
