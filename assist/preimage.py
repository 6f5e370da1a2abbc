"""Pre-image Gamma (eq. 10-12) and the automatic choice of the number of components D."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import uniform_filter1d


@dataclass(frozen=True)
class PreImage:
    """Affine map from D component scores to (normalised) task space: y = z W + b."""

    W: np.ndarray  # (D, d)
    b: np.ndarray  # (d,)

    def __call__(self, Z: np.ndarray) -> np.ndarray:
        return np.asarray(Z) @ self.W + self.b


def fit_preimage(Z: np.ndarray, Y: np.ndarray, ridge: float) -> PreImage:
    """Ridge regression of the states Y (n, d) on their scores Z (n, D), bias unpenalised.

    Minimises mean_i |y_i - z_i W - b|^2 + ridge |W|^2 (eq. 11-12, after Bakir et al. 2004).
    """
    zm, ym = Z.mean(0), Y.mean(0)
    Zc, Yc = Z - zm, Y - ym
    n = len(Z)
    A = Zc.T @ Zc / n + ridge * np.eye(Z.shape[1])
    W = np.linalg.solve(A, Zc.T @ Yc / n) if Z.shape[1] else np.zeros((0, Y.shape[1]))
    return PreImage(W, ym - zm @ W)


def fit_preimages(Z: np.ndarray, Y: np.ndarray, ridge: float) -> list[PreImage]:
    """fit_preimage for every leading block Z[:, :D], D = 1..Z.shape[1], sharing the sums."""
    zm, ym = Z.mean(0), Y.mean(0)
    Zc, Yc = Z - zm, Y - ym
    n = len(Z)
    A = Zc.T @ Zc / n
    B = Zc.T @ Yc / n
    out = []
    for D in range(1, Z.shape[1] + 1):
        W = np.linalg.solve(A[:D, :D] + ridge * np.eye(D), B[:D])
        out.append(PreImage(W, ym - zm[:D] @ W))
    return out


def choose_components(Z: np.ndarray, Y: np.ndarray, ridge: float, smooth: int) -> tuple[int, np.ndarray]:
    """Pick D in 1..Z.shape[1] whose pre-image of the window is closest to a smoothed window.

    The window is a trajectory, so a moving average over `smooth` consecutive states is
    a noise-reduced reference that needs no knowledge of the path. Too few components
    bend the pre-image away from it (bias); too many reproduce the noise. The reference is
    only compared on the interior of the window, where the average is centred.
    Returns (D, mean distance per D); D = 0 when Z has no columns.
    """
    if Z.shape[1] == 0:
        return 0, np.zeros(0)
    n = len(Y)
    ref = uniform_filter1d(Y, size=min(smooth, n), axis=0, mode="nearest")
    h = min(smooth // 2, max((n - 1) // 2, 0))
    inner = slice(h, n - h) if n - 2 * h > 0 else slice(0, n)
    errs = np.array([np.linalg.norm(g(Z[inner, :D]) - ref[inner], axis=1).mean()
                     for D, g in enumerate(fit_preimages(Z, Y, ridge), start=1)])
    return int(np.argmin(errs)) + 1, errs
