"""The overhead camera model and its tracking calibration (CONTRACT §7 file writer).

A pinhole camera (optionally with OpenCV lens distortion ``k1, k2, p1, p2, k3``) above the
container; :meth:`Camera.calibration_dict` / :meth:`Camera.write_calibration` give the exact
CONTRACT §7 calibration of it. The simulator's renderer (``sim_node.render``) draws through this
camera, and the tracker's tests and tools use it without importing the simulator.

Units: metres and radians in the container frame (origin at a corner on the sand surface, z up);
pixels for the image (u to the right, v down).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np
import yaml

from sandswim_core.constants import CONTAINER_LENGTH_M as CONTAINER_LENGTH
from sandswim_core.constants import CONTAINER_WIDTH_M as CONTAINER_WIDTH


@dataclass(frozen=True)
class Camera:
    """Pinhole camera above the container.

    ``position`` is the camera centre (x, y, height) in m in the container frame. The optical
    axis points down (tilted by ``roll``/``pitch`` rad, rotated about the vertical by ``yaw``
    rad); with zero angles image u runs along +x and image v along -y. ``fx, fy, cx, cy`` are
    pixels; ``dist_coeffs`` are OpenCV's ``k1, k2, p1, p2, k3``.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    position: tuple[float, float, float]
    yaw: float = 0.0
    roll: float = 0.0
    pitch: float = 0.0
    dist_coeffs: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)

    @classmethod
    def default_for(cls, cfg=None, width: int = 1280, height: int = 720, camera_height: float = 1.5,
                    margin: float = 0.03, dist_coeffs: Sequence[float] | None = None,
                    region: tuple[float, float, float, float] | None = None) -> "Camera":
        """A camera ``camera_height`` m above the centre of ``region`` that just sees all of it.

        ``region`` = (x_min, y_min, x_max, y_max) in m on the surface (default: the whole
        container plus ``margin`` m). ``cfg`` (a RunConfig) may give ``camera.height`` (m, extra
        key) to override ``camera_height``. ``dist_coeffs`` adds lens distortion.
        """
        if cfg is not None:
            camera_height = float(cfg.camera.extra.get("height", camera_height))
        if region is None:
            region = (-margin, -margin, CONTAINER_LENGTH + margin, CONTAINER_WIDTH + margin)
        x0, y0, x1, y1 = region
        # The markers stand above the surface, so leave room for their parallax too.
        f = min(width * camera_height / (x1 - x0), height * camera_height / (y1 - y0))
        return cls(width=width, height=height, fx=f, fy=f, cx=(width - 1) / 2.0,
                   cy=(height - 1) / 2.0,
                   position=((x0 + x1) / 2.0, (y0 + y1) / 2.0, float(camera_height)),
                   dist_coeffs=tuple(float(v) for v in (dist_coeffs or (0, 0, 0, 0, 0))))

    def with_resolution(self, width: int, height: int) -> "Camera":
        """The same view at another resolution (intrinsics scaled)."""
        s = width / self.width
        return replace(self, width=width, height=height, fx=self.fx * s, fy=self.fy * s,
                       cx=(width - 1) / 2.0, cy=(height - 1) / 2.0)

    @property
    def camera_matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def rotation(self) -> np.ndarray:
        """World-to-camera rotation matrix (3 x 3)."""
        # Looking straight down: camera x = +x, camera y = -y, camera z (optical axis) = -z.
        base = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])
        cy_, sy_ = math.cos(self.yaw), math.sin(self.yaw)
        yaw = np.array([[cy_, sy_, 0], [-sy_, cy_, 0], [0, 0, 1.0]])
        rx, _ = cv2.Rodrigues(np.array([self.roll, 0.0, 0.0]))
        ry, _ = cv2.Rodrigues(np.array([0.0, self.pitch, 0.0]))
        return rx @ ry @ base @ yaw

    def extrinsics(self) -> tuple[np.ndarray, np.ndarray]:
        """OpenCV ``rvec, tvec`` (world -> camera)."""
        r = self.rotation()
        t = -r @ np.asarray(self.position, dtype=float)
        rvec, _ = cv2.Rodrigues(r)
        return rvec, t

    def project(self, points: np.ndarray) -> np.ndarray:
        """Pixel positions (M x 2, distorted) of world points (M x 3, m)."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        rvec, tvec = self.extrinsics()
        uv, _ = cv2.projectPoints(pts, rvec, tvec, self.camera_matrix,
                                  np.asarray(self.dist_coeffs, dtype=np.float64))
        return uv.reshape(-1, 2)

    def depth(self, points: np.ndarray) -> np.ndarray:
        """Distance along the optical axis (m) of world points (M x 3)."""
        pts = np.asarray(points, dtype=float).reshape(-1, 3)
        return (pts - np.asarray(self.position)) @ self.rotation()[2]

    def pixels_per_metre(self, z: float = 0.0) -> float:
        """Image scale (px/m) at the image centre for objects at height ``z`` m."""
        return self.fx / (self.position[2] - z)

    def calibration_dict(self, marker_height: float = 0.08, grid: tuple[int, int] = (5, 3),
                         inset: float = 0.02, extra: dict | None = None) -> dict:
        """The CONTRACT §7 tracking calibration for this camera.

        ``image_points`` are the (distorted) pixels of a ``grid`` of surface points spread over
        the container, ``inset`` m from its walls; ``camera_matrix``/``dist_coeffs`` describe
        the lens exactly.
        """
        xs = np.linspace(inset, CONTAINER_LENGTH - inset, grid[0])
        ys = np.linspace(inset, CONTAINER_WIDTH - inset, grid[1])
        world = np.array([[x, y] for y in ys for x in xs])
        uv = self.project(np.column_stack([world, np.zeros(len(world))]))
        calib = {
            "image_points": [[round(float(u), 4), round(float(v), 4)] for u, v in uv],
            "world_points": [[round(float(x), 6), round(float(y), 6)] for x, y in world],
            "camera_position": [float(v) for v in self.position],
            "marker_height": float(marker_height),
            "camera_matrix": self.camera_matrix.tolist(),
            "dist_coeffs": [float(v) for v in self.dist_coeffs],
            "image_size": [self.width, self.height],
        }
        if extra:
            calib.update(extra)
        return calib

    def write_calibration(self, path: str | Path, marker_height: float = 0.08, **kwargs) -> Path:
        """Write :meth:`calibration_dict` as YAML to ``path``; returns the path."""
        path = Path(path)
        path.write_text(yaml.safe_dump(self.calibration_dict(marker_height, **kwargs),
                                       sort_keys=False, default_flow_style=None))
        return path
