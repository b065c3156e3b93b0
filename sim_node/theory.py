"""Closed-form-ish RFT results used to check the simulator: the smooth infinite swimmer.

For an infinitely long body carrying a steady travelling wave, every wavelength is alike, so the
body does not yaw or drift sideways and its forward speed V follows from one equation: the net
thrust over one wavelength is zero (Maladen et al. 2009, the seed's RFT model). In the frame
moving with the wave the shape is fixed and the body slides along it (head-wards) at
``c = f * Lambda_s`` (``Lambda_s``: arc length per wavelength); in the lab an element moves at
``c * t(s) + (V - f * lambda) * x``. The force law is the same as the simulator's
(CONTRACT §6) but written here independently with numpy, so tests can compare the two.
"""
from __future__ import annotations

import math

import numpy as np

from .model import RFTMedium


def rft_force(v: np.ndarray, axis: np.ndarray, med: RFTMedium) -> np.ndarray:
    """RFT force per unit length (N/m), (..., 2), on elements with velocity ``v`` (..., 2) m/s
    and unit axis ``axis`` (..., 2): CONTRACT §6 with psi from the velocity-axis angle."""
    speed = np.linalg.norm(v, axis=-1)
    normal = np.stack([-axis[..., 1], axis[..., 0]], axis=-1)
    vt = np.sum(v * axis, axis=-1)
    vn = np.sum(v * normal, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        cos_psi = np.where(speed > 0, np.abs(vt) / speed, 0.0)
        sin_psi = np.where(speed > 0, np.abs(vn) / speed, 0.0)
    beta0 = np.arctan(med.cot_gamma0 * sin_psi)
    f_perp = med.C_S * np.sin(beta0) + med.C_F * sin_psi
    f_par = med.C_F * cos_psi + med.C_L * (1.0 - sin_psi) * (speed > 0)
    f = -(np.sign(vt)[..., None] * f_par[..., None] * axis
          + np.sign(vn)[..., None] * f_perp[..., None] * normal)
    return f


def serpenoid(theta_max: float, samples: int = 2000) -> tuple[np.ndarray, np.ndarray, float, float]:
    """One wavelength of the serpenoid curve (heading ``theta_max * cos(2 pi s)``, s in [0, 1)
    arc length): unit tangents (S, 2), arc-length weights (S,), wavelength and amplitude (both
    per unit arc length of one wave)."""
    s = (np.arange(samples) + 0.5) / samples
    th = theta_max * np.cos(2 * np.pi * s)
    tang = np.stack([np.cos(th), np.sin(th)], axis=-1)
    x = np.cumsum(tang[:, 0]) / samples
    y = np.cumsum(tang[:, 1]) / samples
    lam = float(x[-1])
    amp = 0.5 * float(y.max() - y.min())
    return tang, np.full(samples, 1.0 / samples), lam, amp


def sine_wave(ratio: float, samples: int = 4000) -> tuple[np.ndarray, np.ndarray, float, float]:
    """One wavelength of ``y = A sin(2 pi x / lambda)`` with A/lambda = ``ratio`` (lambda = 1):
    unit tangents, arc-length weights, lambda, A."""
    x = (np.arange(samples) + 0.5) / samples
    dy = ratio * 2 * np.pi * np.cos(2 * np.pi * x)
    ds = np.sqrt(1 + dy * dy) / samples
    tang = np.stack([np.ones_like(dy), dy], axis=-1) / np.sqrt(1 + dy * dy)[:, None]
    return tang, ds, 1.0, ratio


def _thrust(tang, ds, lam, speed_ratio, med) -> float:
    """Net x force over one wavelength (f = 1 Hz) when the body moves at V = speed_ratio*lam."""
    arc = float(ds.sum())
    v = arc * tang + np.array([speed_ratio * lam - lam, 0.0])
    return float(np.sum(rft_force(v, tang, med)[:, 0] * ds))


def smooth_body_eta(amplitude_ratio: float, med: RFTMedium, shape: str = "serpenoid",
                    tol: float = 1e-10) -> float:
    """eta = V / (f lambda) of the smooth infinite swimmer at A/lambda = ``amplitude_ratio``.

    ``shape``: ``serpenoid`` (curvature sinusoidal in arc length: the smooth limit of Eq. 3's
    chain) or ``sine`` (lateral displacement sinusoidal in x).
    """
    if shape == "serpenoid":
        lo, hi = 1e-6, 2.0
        for _ in range(200):   # A/lambda grows monotonically with theta_max on (0, ~2.1)
            mid = 0.5 * (lo + hi)
            _, _, lam, amp = serpenoid(mid, 400)
            lo, hi = (mid, hi) if amp / lam < amplitude_ratio else (lo, mid)
            if hi - lo < 1e-9:
                break
        tang, ds, lam, _ = serpenoid(0.5 * (lo + hi))
    elif shape == "sine":
        tang, ds, lam, _ = sine_wave(amplitude_ratio)
    else:
        raise ValueError(f"shape = {shape!r}: serpenoid or sine")
    a, b = 0.0, 1.0            # thrust > 0 at V = 0 and < 0 at V = f*lambda (pure sliding)
    fa = _thrust(tang, ds, lam, a, med)
    if not fa > 0:
        return 0.0
    while b - a > tol:
        m = 0.5 * (a + b)
        if _thrust(tang, ds, lam, m, med) > 0:
            a = m
        else:
            b = m
    return 0.5 * (a + b)
