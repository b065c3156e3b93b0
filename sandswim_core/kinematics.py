"""Planar chain kinematics and the shape measures of CONTRACT §2 (A, lambda, A/lambda).

The chain has ``n_seg`` rigid segments of equal length joined by ``n_seg - 1`` joints; joint i
(1-based, head to tail) turns segment i+1 relative to segment i, positive counter-clockwise seen
from above. Angles in rad, lengths in m.
"""
from __future__ import annotations

import numpy as np


def segment_headings(joint_angles: np.ndarray, head_heading: float = 0.0) -> np.ndarray:
    """Absolute heading (rad) of each segment, head first: shape (..., N+1) from (..., N) joints."""
    joint_angles = np.asarray(joint_angles, dtype=float)
    zeros = np.zeros(joint_angles.shape[:-1] + (1,))
    return head_heading + np.concatenate([zeros, np.cumsum(joint_angles, axis=-1)], axis=-1)


def chain_vertices(joint_angles: np.ndarray, segment_length: float,
                   head_heading: float = 0.0) -> np.ndarray:
    """The N+2 points of the chain (head tip, joints, tail tip), shape (..., N+2, 2), m.

    The head tip is at the origin and the head points along ``head_heading``; the chain extends
    backwards (towards -heading) from the head tip, as the robot swims head first.
    """
    h = segment_headings(joint_angles, head_heading)
    steps = -segment_length * np.stack([np.cos(h), np.sin(h)], axis=-1)
    zeros = np.zeros(steps.shape[:-2] + (1, 2))
    return np.concatenate([zeros, np.cumsum(steps, axis=-2)], axis=-2)


def principal_axes(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centroid, unit principal axis and unit lateral axis of a 2-D point set (M x 2)."""
    centroid = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - centroid, full_matrices=False)
    axis = vt[0]
    lateral = np.array([-axis[1], axis[0]])
    return centroid, axis, lateral


def shape_amplitude_wavelengths(points: np.ndarray, periods: float) -> tuple[np.ndarray, np.ndarray]:
    """A and lambda (m) of many shapes at once: ``points`` (..., M, 2) -> two arrays (...).

    Same definition as :func:`shape_amplitude_wavelength`; the principal axis is the leading
    eigenvector of each shape's 2 x 2 scatter matrix (what the SVD gives), batched.
    """
    points = np.asarray(points, dtype=float)
    d = points - points.mean(axis=-2, keepdims=True)
    scatter = np.einsum("...mi,...mj->...ij", d, d)
    _, vecs = np.linalg.eigh(scatter)           # eigenvalues ascending: last column leads
    axis = vecs[..., :, 1]
    lateral = np.stack([-axis[..., 1], axis[..., 0]], axis=-1)
    lon = np.einsum("...mi,...i->...m", d, axis)
    lat = np.einsum("...mi,...i->...m", d, lateral)
    amplitude = 0.5 * (lat.max(axis=-1) - lat.min(axis=-1))
    wavelength = (lon.max(axis=-1) - lon.min(axis=-1)) / periods
    return amplitude, wavelength


def shape_amplitude_wavelength(points: np.ndarray, periods: float) -> tuple[float, float]:
    """A (half peak-to-peak lateral excursion) and lambda (extent along the axis / xi), m.

    CONTRACT §2: the principal axis of the points (joint and end points), not of the curve.
    """
    a, lam = shape_amplitude_wavelengths(points, periods)
    return float(a), float(lam)


def cycle_shape(points_over_cycle: np.ndarray, periods: float) -> dict[str, float]:
    """Average A, lambda and A/lambda over shapes sampled through one cycle (K x M x 2).

    ``ratio`` is the mean of the per-instant A/lambda (the CONTRACT §2 average over one cycle).
    """
    a, lam = shape_amplitude_wavelengths(points_over_cycle, periods)
    return {"amplitude": float(a.mean()), "wavelength": float(lam.mean()),
            "ratio": float((a / lam).mean())}
