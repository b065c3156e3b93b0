"""Tracking calibration (CONTRACT §7): image pixels <-> container-frame metres.

The file gives >= 4 surface points seen in the image (``image_points``, px) and their container
positions (``world_points``, m, z = 0), the camera centre (``camera_position``, m) and the marker
height (``marker_height``, m); optionally the lens (``camera_matrix``, ``dist_coeffs``, OpenCV
convention). Pixels are first undistorted (when the lens is given), then mapped to the surface
by a homography fitted to the points (OpenCV), then corrected for parallax: a marker at height h
under a camera at height H appears displaced from its ground point by H/(H - h) about the
camera's ground point (REFERENCE.md), so its true x, y is that ground point scaled back by
(H - h)/H.

Optional extra keys: ``marker_diameter`` (m, default 0.02), ``marker_colors`` (``head``/
``tail``/``both`` as ``[r, g, b]`` 0..255 or ``"#rrggbb"``): a colour hint for the detector,
and ``image_size`` ([width, height] px): checked against the video.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import cv2
import numpy as np
import yaml

from sandswim_core.errors import UserError

DEFAULT_MARKER_DIAMETER = 0.020


class CalibrationError(UserError):
    """The tracking calibration file is missing, unreadable or inconsistent."""


@dataclass
class Calibration:
    """A validated tracking calibration; see the module docstring for the geometry."""

    image_points: np.ndarray                 # M x 2 px (as seen, i.e. distorted)
    world_points: np.ndarray                 # M x 2 m
    camera_position: np.ndarray              # 3, m
    marker_height: float                     # m
    camera_matrix: np.ndarray | None = None  # 3 x 3
    dist_coeffs: np.ndarray | None = None    # 5
    marker_diameter: float = DEFAULT_MARKER_DIAMETER
    marker_colors: dict[str, np.ndarray] = field(default_factory=dict)  # name -> BGR float
    source: str = "<calibration>"
    image_size: tuple[int, int] | None = None          # (width, height) px, when the file says
    homography: np.ndarray = field(init=False)          # undistorted px -> surface m
    inverse_homography: np.ndarray = field(init=False)
    residual_rms: float = field(init=False)             # m, of the points through the fit

    def __post_init__(self) -> None:
        und = self.undistort(self.image_points)
        h, _ = cv2.findHomography(und, self.world_points, 0)
        if h is None or not np.all(np.isfinite(h)) or abs(np.linalg.det(h)) < 1e-18:
            raise CalibrationError(f"{self.source}: the calibration points do not define a "
                                   "homography (are 3 or more of them on one line?)")
        self.homography = h
        self.inverse_homography = np.linalg.inv(h)
        res = self._apply(h, und) - self.world_points
        self.residual_rms = float(np.sqrt(np.mean(np.sum(res ** 2, axis=1))))

    # ---- pixel geometry --------------------------------------------------------------------------
    def undistort(self, uv: np.ndarray) -> np.ndarray:
        """Undistorted pixel positions (M x 2) of raw image pixels (same camera matrix)."""
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        if self.camera_matrix is None or self.dist_coeffs is None or not np.any(self.dist_coeffs):
            return uv
        out = cv2.undistortPoints(uv.reshape(-1, 1, 2), self.camera_matrix, self.dist_coeffs,
                                  P=self.camera_matrix)
        return out.reshape(-1, 2)

    def distort(self, uv: np.ndarray) -> np.ndarray:
        """Raw (distorted) pixel positions of undistorted ones (inverse of :meth:`undistort`)."""
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        if self.camera_matrix is None or self.dist_coeffs is None or not np.any(self.dist_coeffs):
            return uv
        k = self.camera_matrix
        xn = (uv[:, 0] - k[0, 2]) / k[0, 0]
        yn = (uv[:, 1] - k[1, 2]) / k[1, 1]
        pts = np.column_stack([xn, yn, np.ones_like(xn)])
        out, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), k, self.dist_coeffs)
        return out.reshape(-1, 2)

    @staticmethod
    def _apply(h: np.ndarray, pts: np.ndarray) -> np.ndarray:
        pts = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
        return cv2.perspectiveTransform(pts.reshape(-1, 1, 2), h).reshape(-1, 2)

    @property
    def parallax_factor(self) -> float:
        """(H - h)/H: marker x, y = camera ground point + factor * (apparent ground point - it)."""
        hgt = float(self.camera_position[2])
        return (hgt - self.marker_height) / hgt

    def image_to_surface(self, uv: np.ndarray) -> np.ndarray:
        """Surface points (M x 2, m) where the rays through raw pixels ``uv`` meet z = 0."""
        return self._apply(self.homography, self.undistort(uv))

    def image_to_world(self, uv: np.ndarray) -> np.ndarray:
        """Marker positions x, y (M x 2, m) for marker-centre pixels ``uv`` (parallax removed)."""
        g = self.image_to_surface(uv)
        c = self.camera_position[:2]
        return c + (g - c) * self.parallax_factor

    def world_to_image(self, xy: np.ndarray) -> np.ndarray:
        """Raw pixels (M x 2) where a marker at ``xy`` (m, at marker height) appears."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        c = self.camera_position[:2]
        g = c + (xy - c) / self.parallax_factor
        return self.distort(self._apply(self.inverse_homography, g))

    def pixels_per_metre(self, uv: np.ndarray | None = None) -> float:
        """Local image scale (px per m) for objects at marker height near pixel ``uv``."""
        if uv is None:
            uv = np.mean(self.image_points, axis=0)
        uv = np.asarray(uv, dtype=np.float64).reshape(2)
        d = 2.0
        pts = np.array([uv, uv + [d, 0.0], uv + [0.0, d]])
        w = self.image_to_world(pts)
        scale = np.sqrt(abs(np.linalg.det(np.column_stack([w[1] - w[0], w[2] - w[0]])))) / d
        return 1.0 / max(scale, 1e-12)

    def marker_radius_px(self, uv: np.ndarray | None = None) -> float:
        """Expected marker ball radius in the image (px)."""
        return 0.5 * self.marker_diameter * self.pixels_per_metre(uv)

    def check_image_size(self, width: int, height: int, what: str = "the video") -> None:
        """Refuse images of another size than the calibration's (when it records one)."""
        if self.image_size is not None and tuple(self.image_size) != (int(width), int(height)):
            raise CalibrationError(f"{self.source}: calibrated for {self.image_size[0]}x"
                                   f"{self.image_size[1]} px images but {what} is {width}x{height}")

    def mast_vector(self, uv: np.ndarray) -> np.ndarray:
        """Pixel vector from a marker seen at raw pixel ``uv`` to the image of the surface point
        below it: where its (vertical) mast lies in the image (CONTRACT §2)."""
        uv = np.asarray(uv, dtype=np.float64).reshape(1, 2)
        ground = self.distort(self._apply(self.inverse_homography, self.image_to_world(uv)))
        return ground[0] - uv[0]

    def camera_ground_pixel(self) -> np.ndarray:
        """The pixel of the camera's ground point (the parallax centre)."""
        return self.distort(self._apply(self.inverse_homography, self.camera_position[:2]))[0]


# --------------------------------------------------------------------------------------------
# Loading and validation
# --------------------------------------------------------------------------------------------
def _points(raw: Any, key: str, source: str) -> np.ndarray:
    try:
        arr = np.asarray(raw, dtype=np.float64)
    except (TypeError, ValueError):
        raise CalibrationError(f"{source}: {key} must be a list of [a, b] number pairs") from None
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise CalibrationError(f"{source}: {key} must be a list of [a, b] number pairs, "
                               f"got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise CalibrationError(f"{source}: {key} contains a non-finite number")
    return arr


def parse_colour(raw: Any, key: str, source: str) -> np.ndarray:
    """An ``[r, g, b]`` or ``"#rrggbb"`` colour -> BGR float array."""
    if isinstance(raw, str):
        s = raw.lstrip("#")
        if len(s) != 6:
            raise CalibrationError(f"{source}: {key} = {raw!r}: use '#rrggbb' or [r, g, b]")
        try:
            rgb = [int(s[i:i + 2], 16) for i in (0, 2, 4)]
        except ValueError:
            raise CalibrationError(f"{source}: {key} = {raw!r}: use '#rrggbb' or [r, g, b]") from None
    else:
        try:
            rgb = [float(v) for v in raw]
        except (TypeError, ValueError):
            raise CalibrationError(f"{source}: {key} = {raw!r}: use '#rrggbb' or [r, g, b]") from None
        if len(rgb) != 3 or not all(0 <= v <= 255 for v in rgb):
            raise CalibrationError(f"{source}: {key} = {raw!r}: need 3 values in 0..255 (r, g, b)")
    return np.array(rgb[::-1], dtype=np.float64)


def from_mapping(raw: Any, source: str = "<calibration>") -> Calibration:
    """Validate a parsed calibration mapping (CONTRACT §7) into a :class:`Calibration`."""
    if not isinstance(raw, Mapping):
        raise CalibrationError(f"{source}: must be a YAML mapping with image_points, world_points, "
                               "camera_position, marker_height")
    for key in ("image_points", "world_points", "camera_position", "marker_height"):
        if key not in raw:
            raise CalibrationError(f"{source}: {key} is missing")
    img = _points(raw["image_points"], "image_points", source)
    world = _points(raw["world_points"], "world_points", source)
    if len(img) != len(world):
        raise CalibrationError(f"{source}: {len(img)} image_points but {len(world)} world_points; "
                               "they must pair up")
    if len(img) < 4:
        raise CalibrationError(f"{source}: {len(img)} calibration points; a homography needs at "
                               "least 4 (image_points / world_points)")
    try:
        cam = np.asarray(raw["camera_position"], dtype=np.float64).reshape(3)
        h = float(raw["marker_height"])
    except (TypeError, ValueError):
        raise CalibrationError(f"{source}: camera_position must be [x, y, height] (m) and "
                               "marker_height a number (m)") from None
    if not (np.all(np.isfinite(cam)) and np.isfinite(h)):
        raise CalibrationError(f"{source}: camera_position and marker_height must be finite")
    if h < 0 or cam[2] <= h:
        raise CalibrationError(f"{source}: camera height {cam[2]:g} m must exceed marker_height "
                               f"{h:g} m >= 0")
    k = d = None
    if raw.get("camera_matrix") is not None or raw.get("dist_coeffs") is not None:
        try:
            k = np.asarray(raw.get("camera_matrix"), dtype=np.float64).reshape(3, 3)
            d = np.asarray(raw.get("dist_coeffs", [0, 0, 0, 0, 0]), dtype=np.float64).ravel()
        except (TypeError, ValueError):
            raise CalibrationError(f"{source}: camera_matrix must be 3 x 3 and dist_coeffs "
                                   "[k1, k2, p1, p2, k3] (both needed for undistortion)") from None
        if d.size not in (4, 5, 8, 12, 14) or not (np.all(np.isfinite(k)) and np.all(np.isfinite(d))):
            raise CalibrationError(f"{source}: dist_coeffs must be 4, 5, 8, 12 or 14 finite numbers")
        if k[0, 0] <= 0 or k[1, 1] <= 0:
            raise CalibrationError(f"{source}: camera_matrix focal lengths must be positive")
    diameter = float(raw.get("marker_diameter", DEFAULT_MARKER_DIAMETER))
    if not 0 < diameter < 1:
        raise CalibrationError(f"{source}: marker_diameter = {diameter:g}: must be in (0, 1) m")
    colours: dict[str, np.ndarray] = {}
    mc = raw.get("marker_colors")
    if mc is not None:
        if not isinstance(mc, Mapping):
            raise CalibrationError(f"{source}: marker_colors must map head/tail/both to a colour")
        for name, val in mc.items():
            if name not in ("head", "tail", "both"):
                raise CalibrationError(f"{source}: marker_colors.{name}: use head, tail or both")
            colours[name] = parse_colour(val, f"marker_colors.{name}", source)
        if "both" in colours:
            colours.setdefault("head", colours["both"])
            colours.setdefault("tail", colours.pop("both"))
    size = raw.get("image_size")
    if size is not None:
        try:
            size = (int(size[0]), int(size[1]))
        except (TypeError, ValueError, IndexError):
            raise CalibrationError(f"{source}: image_size must be [width, height] (px)") from None
    return Calibration(img, world, cam, h, k, d, diameter, colours, source, size)


def load_calibration(path: str | Path) -> Calibration:
    """Load and validate a calibration YAML file; any problem is a one-line CalibrationError."""
    p = Path(path)
    try:
        text = p.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise CalibrationError(f"cannot read calibration file {p}: "
                               f"{getattr(exc, 'strerror', None) or exc}") from None
    try:
        raw = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark else ""
        raise CalibrationError(f"{p}: malformed YAML{where}") from None
    return from_mapping(raw, source=str(p))
