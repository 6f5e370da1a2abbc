"""Noisy traces of the paper's three paths (line, arc, semicircle), any dimension."""
from __future__ import annotations

import numpy as np


def path(kind: str, n: int) -> np.ndarray:
    """Dense samples of the true path in the plane (metres)."""
    t = np.linspace(0.0, 1.0, n)
    if kind == "line":
        return np.c_[0.4 * t, 0.1 * t]
    if kind == "arc":
        a = t * np.pi / 3
        return 0.6 * np.c_[np.sin(a), 1 - np.cos(a)]
    if kind == "semicircle":
        a = t * np.pi
        return 0.12 * np.c_[1 - np.cos(a), np.sin(a)]
    raise ValueError(kind)


def noisy_trace(kind: str, n: int, noise: float = 0.004, dim: int = 2, seed: int = 0) -> np.ndarray:
    """The path embedded in R^dim (extra axes small and tilted), plus Gaussian noise."""
    rng = np.random.default_rng(seed)
    P = path(kind, n)
    X = np.zeros((n, dim))
    X[:, :2] = P[:, : min(2, dim)] if dim >= 2 else P[:, :1]
    if dim > 2:
        X[:, 2:] = 0.05 * P[:, :1] * np.arange(1, dim - 1)
    return X + rng.normal(scale=noise, size=X.shape) + 0.3  # offset: normalisation must cope


def distance_to(P: np.ndarray, X: np.ndarray) -> np.ndarray:
    """Distance of each row of X to the dense polyline samples P."""
    return np.sqrt(((X[:, None, :] - P[None, :, :]) ** 2).sum(-1)).min(1)
