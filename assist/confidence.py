"""Confidence terms (eq. 13-14, 16-21). Undefined cases give 0, never NaN."""
from __future__ import annotations

import numpy as np


def residual_sum(states: np.ndarray, preimages: np.ndarray) -> float:
    """d_t = sum_i |s_i - Gamma(P s_i)| over the window (eq. 13)."""
    return float(np.linalg.norm(states - preimages, axis=1).sum())


def c1_from(d_t: float, gamma1: float) -> float:
    """c1 = exp(-gamma1 d_t) (eq. 14); 0 if d_t is not finite."""
    return float(np.exp(-gamma1 * d_t)) if np.isfinite(d_t) else 0.0


def motion_angle(delta_u: np.ndarray, delta_s: np.ndarray, min_motion: float) -> float:
    """theta between the mean commanded step and the mean realised step (eq. 16-18).

    NaN when either is shorter than min_motion (no motion: the angle is undefined).
    """
    nu, ns = np.linalg.norm(delta_u), np.linalg.norm(delta_s)
    if not (nu > min_motion and ns > min_motion):
        return float("nan")
    return float(np.arccos(np.clip(delta_u @ delta_s / (nu * ns), -1.0, 1.0)))


def c2_from(theta: float, gamma2: float) -> float:
    """c2 = exp(-gamma2 theta) (eq. 19); 0 when theta is undefined."""
    return float(np.exp(-gamma2 * theta)) if np.isfinite(theta) else 0.0
