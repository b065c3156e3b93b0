"""The offline tracking pipeline: video + calibration -> tracks, kinematics and reports.

:func:`track_video` reads every frame in order with its real timestamp (:mod:`.video`), runs the
online :class:`~.link.FrameTracker`, converts pixels to container metres (:mod:`.calibration`),
fills short gaps (:func:`~.link.fill_gaps`), checks head/tail identity against the direction of
travel and computes the kinematics (:mod:`.motion`). :func:`write_outputs` writes
``tracks.csv``, ``summary.json``, ``overlay.mp4`` and ``tracks.png``.
"""
from __future__ import annotations

import csv
import json
import logging
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import link, motion
from .calibration import Calibration
from .video import VideoReader, frame_gaps

log = logging.getLogger(__name__)

CSV_COLUMNS = ["t", "head_x", "head_y", "tail_x", "tail_y", "head_status", "tail_status"]


@dataclass
class TrackResult:
    """Everything :func:`track_video` found; positions in m (container frame), times in s."""

    video: str
    times: np.ndarray
    head: np.ndarray            # T x 2, NaN where lost
    tail: np.ndarray
    head_status: np.ndarray     # T, one of link.STATUSES
    tail_status: np.ndarray
    head_score: np.ndarray      # T, detection score in [0, 1] (0 unless detected)
    tail_score: np.ndarray
    head_px: np.ndarray         # T x 2 image positions (for overlays)
    tail_px: np.ndarray
    swaps: list = field(default_factory=list)
    warnings: list = field(default_factory=list)
    gaps: list = field(default_factory=list)
    kinematics: dict = field(default_factory=dict)
    calibration: Calibration | None = None
    marker_height: float = 0.0
    radius_px: dict = field(default_factory=dict)   # measured ball radius per marker (px)

    def summary(self) -> dict:
        """JSON-ready summary: counts per status, identity swaps, dropped frames, kinematics."""
        def counts(st):
            return {s: int(np.sum(st == s)) for s in link.STATUSES}

        dt = np.diff(self.times)
        return {
            "video": self.video,
            "frames": int(len(self.times)),
            "duration_s": float(self.times[-1] - self.times[0]) if len(self.times) else 0.0,
            "median_frame_interval_s": float(np.median(dt)) if len(dt) else None,
            "head": {"status_counts": counts(self.head_status),
                     "mean_score": float(np.mean(self.head_score[self.head_status == "detected"]))
                     if np.any(self.head_status == "detected") else None},
            "tail": {"status_counts": counts(self.tail_status),
                     "mean_score": float(np.mean(self.tail_score[self.tail_status == "detected"]))
                     if np.any(self.tail_status == "detected") else None},
            "identity_swaps": [{"t": s.t, "reason": s.reason} for s in self.swaps],
            "marker_radius_px": self.radius_px,
            "events": status_events(self.times, {"head": self.head_status,
                                                 "tail": self.tail_status}),
            "dropped_frames": {"gaps": self.gaps,
                               "missing_frames": int(sum(g["missing_frames"] for g in self.gaps))},
            "warnings": list(self.warnings),
            "calibration": {"source": self.calibration.source if self.calibration else None,
                            "residual_rms_m": self.calibration.residual_rms if self.calibration else None,
                            "marker_height_m": self.marker_height},
            "kinematics": self.kinematics,
        }


def status_events(times: np.ndarray, statuses: dict[str, np.ndarray]) -> list[dict]:
    """Runs of frames in which a marker was not detected: what happened, when, for how long.

    ``[{"marker": "head", "status": "interpolated", "t_start": s, "t_end": s, "frames": n}]``
    """
    out = []
    for name, st in statuses.items():
        k, n = 0, len(st)
        while k < n:
            if st[k] == link.DETECTED:
                k += 1
                continue
            j = k
            while j + 1 < n and st[j + 1] == st[k]:
                j += 1
            out.append({"marker": name, "status": str(st[k]), "t_start": float(times[k]),
                        "t_end": float(times[j]), "frames": int(j - k + 1)})
            k = j + 1
    out.sort(key=lambda e: e["t_start"])
    return out


#: Offline, the static background is learned from this much of the video first (s).
PRIME_S = 3.0


def _pairs(frames):
    for fr in frames:
        yield (fr.t, fr.image) if hasattr(fr, "image") else fr


def prime_frames(frames, seconds: float = PRIME_S):
    """The first ``seconds`` of ``frames`` (``(t, bgr)``), for the background."""
    t0 = None
    for t, img in _pairs(frames):
        t0 = t if t0 is None else t0
        if t - t0 > seconds:
            break
        yield t, img


def track_frames(frames, calib: Calibration, cfg=None, params: link.TrackerParams | None = None,
                 progress=None, prime=None, seeds=None):
    """Run the online tracker over an iterable of :class:`~.video.Frame` (or (t, image) pairs).

    ``prime``: frames to learn the static background from first (see :mod:`.acquire`);
    ``seeds``: user pixel positions of the markers in the first frame.
    Returns (times, observations per marker as lists of :class:`~.link.Observation`, tracker).
    """
    tracker = link.FrameTracker(calib, cfg, params, seeds=seeds)
    if prime is not None:
        tracker.prime(prime_frames(prime))
    times, obs = [], {n: [] for n in link.NAMES}
    for fr in frames:
        t, img = (fr.t, fr.image) if hasattr(fr, "image") else fr
        res = tracker.update(img, t)
        times.append(t)
        for n in link.NAMES:
            obs[n].append(res[n])
        if progress is not None:
            progress.update(1)
    return np.array(times), obs, tracker


def track_video(video_path: str | Path, calib: Calibration, cfg=None,
                params: link.TrackerParams | None = None, progress: bool = False,
                start_time: float | None = None, seeds=None) -> TrackResult:
    """Track the head and tail markers through a video file; see the module docstring."""
    bar = None
    with VideoReader(video_path) as primer:
        prime = list(prime_frames(primer))
    with VideoReader(video_path) as reader:
        calib.check_image_size(reader.width, reader.height, f"video {video_path}")
        if progress:
            from tqdm import tqdm
            bar = tqdm(total=reader.frame_count or None, desc="track", unit="frame")
        try:
            result = track_sequence(reader, calib, cfg, params, source=str(video_path),
                                    progress=bar, start_time=start_time, prime=prime,
                                    seeds=seeds)
        finally:
            if bar is not None:
                bar.close()
        result.warnings[:0] = list(reader.warnings)
    return result


def track_sequence(frames, calib: Calibration, cfg=None, params: link.TrackerParams | None = None,
                   source: str = "<frames>", progress=None, start_time: float | None = None,
                   prime=None, seeds=None) -> TrackResult:
    """Track an iterable of frames (:class:`~.video.Frame` or ``(t_s, bgr)`` pairs, in time
    order) - a video file's, or camera images from a bag - into a :class:`TrackResult`.
    ``prime``: frames (e.g. the same ones again) to learn the static background from first."""
    from sandswim_core.config import default_config

    cfg = cfg or default_config()
    params = params or link.TrackerParams()
    times, obs, tracker = track_frames(frames, calib, cfg, params, progress, prime=prime,
                                       seeds=seeds)
    if len(times) == 0:
        from sandswim_core.errors import UserError
        raise UserError(f"{source}: no frames to track")
    res = {}
    for n in link.NAMES:
        px = np.array([[o.x, o.y] for o in obs[n]], float).reshape(-1, 2)
        st = np.array([o.status for o in obs[n]], dtype=object)
        score = np.array([o.score for o in obs[n]], float)
        world = np.full_like(px, np.nan)
        ok = np.all(np.isfinite(px), axis=1)
        if ok.any():
            world[ok] = calib.image_to_world(px[ok])
        world, st = link.fill_gaps(times, world, st, tracker.max_gap, tracker.max_predict)
        res[n] = (world, st, score, px)
    swaps = list(tracker.swaps)
    head, tail = res["head"], res["tail"]
    # Direction of travel over the whole run: the body moves towards the head (unless distinct
    # colour hints already say which is which).
    both = (head[1] == link.DETECTED) & (tail[1] == link.DETECTED)
    if both.sum() >= 2 and not tracker.by_colour:
        body = 0.5 * (head[0][both] + tail[0][both])
        net = body[-1] - body[0]
        ht = (head[0][both] - tail[0][both]).mean(axis=0)
        if np.hypot(*net) > 0.02 and np.dot(net, ht) < 0:
            head, tail = tail, head
            swaps.append(link.SwapEvent(float(times[0]), "the body moved towards the marker "
                                        "labelled tail: head/tail swapped for the whole run"))
    ok_h = np.isin(head[1], (link.DETECTED, link.INTERPOLATED))
    ok_t = np.isin(tail[1], (link.DETECTED, link.INTERPOLATED))
    kin = motion.analyse(times, head[0], tail[0], ok_h, ok_t, cfg, start_time=start_time)
    lost = {n: int(np.sum(r[1] == link.LOST)) for n, r in (("head", head), ("tail", tail))}
    for n, k in lost.items():
        if k:
            log.info("%s marker lost in %d of %d frames", n, k, len(times))
    result = TrackResult(source, times, head[0], tail[0], head[1], tail[1], head[2],
                         tail[2], head[3], tail[3], swaps, [], frame_gaps(times), kin, calib,
                         calib.marker_height)
    result.warnings.extend(honest_warnings(result, tracker))
    result.radius_px = {n: tracker.states[n].radius for n in link.NAMES}
    return result


#: Below this fraction of frames detected a marker gets a warning that says why.
WARN_BELOW = 0.95
#: A marker whose rim stands out from the bed over less than this fraction of it gets a
#: warning (its learned template, and so its centre, may sit off the ball's true centre).
RIM_WARN = 0.8
#: A track scattering more than this about a smooth path (m RMS) gets a warning.
NOISY_TRACK_M = 0.8e-3


def plausibility_warnings(result: TrackResult, sep_range: tuple[float, float]) -> list[str]:
    """Warnings when "detected" points do not behave like the two markers of one body: a
    head-tail distance the body cannot have, points outside the container, or a track that
    stays put while the other swings (a static look-alike followed instead of a marker)."""
    from .acquire import inside_container

    out = []
    hd = result.head_status == link.DETECTED
    td = result.tail_status == link.DETECTED
    both = hd & td
    if both.sum() >= 5:
        d = np.hypot(*(result.head[both] - result.tail[both]).T)
        bad = (d < sep_range[0]) | (d > sep_range[1])
        if bad.mean() > 0.05:
            out.append(f"the head-tail distance is outside what the body allows "
                       f"({sep_range[0]:.2f}-{sep_range[1]:.2f} m) in {100 * bad.mean():.0f} % of "
                       "the frames with both detected: one marker is probably a look-alike")
    spread = {}
    for name, xy, det in (("head", result.head, hd), ("tail", result.tail, td)):
        if det.sum() < 5:
            continue
        jitter = motion.position_noise(result.times, xy, det)
        if math.isfinite(jitter) and jitter > NOISY_TRACK_M:
            out.append(f"{name} marker: the track scatters {1000 * jitter:.1f} mm RMS about a "
                       "smooth path (low contrast, a marker too small in the image, or "
                       "look-alikes nearby): positions may be off by more than that")
        outside = np.array([not inside_container(p) for p in xy[det]])
        if outside.mean() > 0.05:
            out.append(f"{name} marker: {100 * outside.mean():.0f} % of its detections map "
                       "outside the container (a look-alike, or the calibration is wrong)")
        spread[name] = float(np.max(np.ptp(xy[det], axis=0)))
    if len(spread) == 2:
        lo, hi = sorted(spread, key=spread.get)
        if spread[lo] < 0.004 and spread[hi] > 0.02:
            out.append(f"the {lo} track does not move (range {1000 * spread[lo]:.1f} mm) while "
                       f"the {hi} moves {1000 * spread[hi]:.0f} mm: a static look-alike was "
                       f"probably followed as the {lo} marker")
    return out


def honest_warnings(result: TrackResult, tracker) -> list[str]:
    """One warning per marker detected in fewer than 95 % of the frames, naming the main
    reasons the tracker recorded (no plausible blob, look-alikes, left the frame, ...), and
    one when the kinematics could not be computed."""
    out = []
    n = len(result.times)
    labels_swapped = any("whole run" in s.reason for s in result.swaps)
    for name, st in (("head", result.head_status), ("tail", result.tail_status)):
        det = int(np.sum(st == link.DETECTED))
        if n == 0 or det >= WARN_BELOW * n:
            continue
        # Reasons were counted under the online label; a whole-run swap exchanges them.
        src = {"head": "tail", "tail": "head"}[name] if labels_swapped else name
        reasons = tracker.reasons[src].most_common(3)
        why = "; ".join(f"{r} ({k} frames)" for r, k in reasons) or "no reason recorded"
        if det == 0:
            out.append(f"no {name} marker found in any frame: {why}")
        else:
            out.append(f"{name} marker detected in only {det} of {n} frames "
                       f"({100.0 * det / n:.0f} %): {why}")
    for name in link.NAMES:
        src = {"head": "tail", "tail": "head"}[name] if labels_swapped else name
        tpl = tracker.states[src].template
        if tpl is not None and tpl.rim_seen is not None and tpl.rim_seen < RIM_WARN:
            r_m = tpl.mask_radius / result.calibration.pixels_per_metre()
            out.append(f"{name} marker: only {100 * tpl.rim_seen:.0f} % of its rim stands out "
                       f"from the bed (a ball that looks like the bed behind it): its centre may "
                       f"be off by up to about {1000 * (1 - tpl.rim_seen) * r_m:.1f} mm")
    out.extend(plausibility_warnings(result, tracker.sep_range))
    if result.kinematics.get("speed") is None and n:
        out.append("no speed or eta: " + str(result.kinematics.get("note",
                                                                 "not enough tracked cycles")))
    return out


# --------------------------------------------------------------------------------------------
# Outputs
# --------------------------------------------------------------------------------------------
def write_csv(result: TrackResult, path: str | Path) -> Path:
    """``t,head_x,head_y,tail_x,tail_y,head_status,tail_status`` (s, m); lost -> empty x, y."""
    path = Path(path)

    def fmt(v):
        return "" if not math.isfinite(v) else f"{v:.6f}"

    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(CSV_COLUMNS)
        for k, t in enumerate(result.times):
            w.writerow([f"{t:.6f}", fmt(result.head[k, 0]), fmt(result.head[k, 1]),
                        fmt(result.tail[k, 0]), fmt(result.tail[k, 1]),
                        result.head_status[k], result.tail_status[k]])
    return path


def write_summary(result: TrackResult, path: str | Path) -> Path:
    path = Path(path)
    path.write_text(json.dumps(result.summary(), indent=2, default=_json_default) + "\n")
    return path


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o).__name__)


STATUS_COLOURS = {link.DETECTED: (0, 200, 0), link.PREDICTED: (0, 200, 255),
                  link.INTERPOLATED: (255, 160, 0), link.LOST: (0, 0, 255)}


def write_overlay(result: TrackResult, path: str | Path, trail_s: float = 1.0,
                  progress: bool = False, frames=None, fps: float | None = None) -> Path:
    """Draw each marker (circle coloured by status), label and trail on the frames again.

    ``frames`` is an iterable of ``(t_s, bgr)`` (e.g. bag images); default: re-read
    ``result.video``. ``fps`` is the overlay's nominal rate (default: the video's).
    """
    import cv2

    path = Path(path)
    calib = result.calibration
    index = {round(float(t), 6): k for k, t in enumerate(result.times)}
    px = {}
    for name, xy in (("head", result.head), ("tail", result.tail)):
        p = np.full_like(xy, np.nan)
        ok = np.all(np.isfinite(xy), axis=1)
        if ok.any():
            p[ok] = calib.world_to_image(xy[ok])
        px[name] = p
    status = {"head": result.head_status, "tail": result.tail_status}
    r = int(round(calib.marker_radius_px() * 1.6)) + 2
    writer = None
    bar = None
    reader = None
    if frames is None:
        reader = VideoReader(result.video)
        fps = fps or reader.nominal_fps
        frames = ((f.t, f.image) for f in reader)
    if not fps:
        dt = np.median(np.diff(result.times)) if len(result.times) > 1 else 0.0
        fps = 1.0 / dt if dt > 0 else 30.0
    try:
        if progress:
            from tqdm import tqdm
            bar = tqdm(total=len(result.times), desc="overlay", unit="frame")
        for t_frame, img in frames:
            k = index.get(round(float(t_frame), 6))
            if k is None:
                continue
            if not (img.flags.writeable and img.flags.c_contiguous):
                img = np.array(img)           # decoded message buffers are read-only
            if img.ndim == 2:
                img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
            if writer is None:
                writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps,
                                         (img.shape[1], img.shape[0]))
            lo = np.searchsorted(result.times, result.times[k] - trail_s)
            for name in ("head", "tail"):
                trail = px[name][lo:k + 1]
                trail = trail[np.all(np.isfinite(trail), axis=1)]
                if len(trail) > 1:
                    cv2.polylines(img, [np.round(trail).astype(np.int32).reshape(-1, 1, 2)], False,
                                  (255, 255, 255), 1, cv2.LINE_AA)
                st = status[name][k]
                colour = STATUS_COLOURS[st]
                p = px[name][k]
                if np.all(np.isfinite(p)):
                    c = (int(round(p[0])), int(round(p[1])))
                    cv2.circle(img, c, r, colour, 2, cv2.LINE_AA)
                    cv2.putText(img, f"{name} {st}", (c[0] + r + 3, c[1] - r), cv2.FONT_HERSHEY_SIMPLEX,
                                0.45, colour, 1, cv2.LINE_AA)
            cv2.putText(img, f"t = {t_frame:.3f} s", (10, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6,
                        (255, 255, 255), 2, cv2.LINE_AA)
            y = 44
            for name in ("head", "tail"):
                st = status[name][k]
                cv2.putText(img, f"{name}: {st}", (10, y), cv2.FONT_HERSHEY_SIMPLEX, 0.5,
                            STATUS_COLOURS[st], 1, cv2.LINE_AA)
                y += 20
            writer.write(img)
            if bar is not None:
                bar.update(1)
    finally:
        if reader is not None:
            reader.close()
        if bar is not None:
            bar.close()
        if writer is not None:
            writer.release()
    return path


def write_preview(source, calib: Calibration, cfg=None, path: str | Path = "preview.png",
                  seeds=None, frames_tried: int = 30) -> Path:
    """PNG of the first frames as the tracker sees them: every candidate blob with its
    contrast and radius, the chosen pair (green) or why none was chosen, look-alikes outside
    the container (red). ``source``: a video path or an iterable of ``(t, bgr)``."""
    import cv2

    from . import acquire

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if isinstance(source, (str, Path)):
        with VideoReader(source) as primer:
            prime = list(prime_frames(primer))
    else:
        prime = list(prime_frames(source))
    if not prime:
        raise ValueError("no frames for a preview")
    tracker = link.FrameTracker(calib, cfg, seeds=seeds)
    tracker.prime(prime)
    shown, title = prime[0][1], "first frame"
    blobs, choice = [], None
    for k, (t, img) in enumerate(prime[:frames_tried]):
        if tracker.background.ready:
            blobs, _ = acquire.moving_blobs(img, tracker.background, calib.marker_radius_px())
            choice = acquire.choose_pair(blobs, tracker._world, tracker.sep_range,
                                         tracker.travel)
            shown, title = img, f"t = {t:.3f} s: moving marker-sized blobs (contrast, radius px)"
            if choice.head is not None:
                break
    if choice is None:
        title = "no static background could be learned from the first frames"
    cv2.imwrite(str(path), acquire.draw_preview(shown, blobs, choice, title))
    return path


def write_plot(result: TrackResult, path: str | Path) -> Path:
    """PNG: the two tracks in the container plane, and x/y against time with status marks."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    fig, axes = plt.subplots(3, 1, figsize=(9, 9), constrained_layout=True)
    ax = axes[0]
    for name, xy, c in (("head", result.head, "tab:red"), ("tail", result.tail, "tab:blue")):
        ax.plot(xy[:, 0], xy[:, 1], "-", color=c, lw=1, label=name)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(loc="upper right")
    kin = result.kinematics
    if kin.get("eta") is not None:
        ax.set_title(f"speed {kin['speed'] * 1000:.1f} ± {kin['speed_err'] * 1000:.1f} mm/s, "
                     f"eta {kin['eta']:.3f} ± {kin['eta_err']:.2g} "
                     f"(lambda {kin['wavelength']:.3f} m from the configuration)")
    for ax, d, lab in ((axes[1], 0, "x (m)"), (axes[2], 1, "y (m)")):
        for name, xy, st, c in (("head", result.head, result.head_status, "tab:red"),
                                ("tail", result.tail, result.tail_status, "tab:blue")):
            ax.plot(result.times, xy[:, d], "-", color=c, lw=1, label=name)
            for s, m in ((link.INTERPOLATED, "o"), (link.PREDICTED, "x")):
                sel = st == s
                if sel.any():
                    ax.plot(result.times[sel], xy[sel, d], m, color=c, ms=3, label=f"{name} {s}")
            lost = st == link.LOST
            if lost.any():
                ax.plot(result.times[lost], np.full(lost.sum(), np.nanmin(xy[:, d]) if
                        np.isfinite(xy[:, d]).any() else 0.0), "|", color=c, ms=6,
                        label=f"{name} lost")
        ax.set_xlabel("t (s)")
        ax.set_ylabel(lab)
    axes[1].legend(loc="upper right", fontsize=7, ncol=3)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_outputs(result: TrackResult, out_dir: str | Path, overlay: bool = True,
                  progress: bool = False, frames=None) -> dict[str, Path]:
    """Write tracks.csv, summary.json, tracks.png and (unless ``overlay`` is False) overlay.mp4
    (drawn on ``frames``, an iterable of ``(t_s, bgr)``, or the re-read video)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"csv": write_csv(result, out / "tracks.csv"),
             "summary": write_summary(result, out / "summary.json"),
             "plot": write_plot(result, out / "tracks.png")}
    if overlay:
        paths["overlay"] = write_overlay(result, out / "overlay.mp4", progress=progress,
                                         frames=frames)
    return paths
