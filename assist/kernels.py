"""Kernels on normalised states, and the polynomial kernel's explicit feature map."""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from itertools import product
from math import comb, factorial

import numpy as np

KERNELS = ("poly", "rbf")


@dataclass(frozen=True)
class Kernel:
    """k(x, y) = (gamma x.y + coef0)^degree  ("poly")  or  exp(-gamma |x - y|^2)  ("rbf")."""

    name: str = "poly"
    degree: int = 3
    gamma: float = 1.0
    coef0: float = 1.0

    def __post_init__(self):
        if self.name not in KERNELS:
            raise ValueError(f"kernel: expected one of {KERNELS}, got {self.name!r}")
        if not (np.isfinite(self.gamma) and self.gamma > 0):
            raise ValueError(f"gamma: expected a finite number > 0, got {self.gamma!r}")
        if self.name == "poly":
            if int(self.degree) != self.degree or self.degree < 1:
                raise ValueError(f"degree: expected an integer >= 1, got {self.degree!r}")
            if not np.isfinite(self.coef0):
                raise ValueError(f"coef0: expected a finite number, got {self.coef0!r}")

    def __call__(self, X: np.ndarray, Y: np.ndarray) -> np.ndarray:
        """Kernel matrix between the rows of X (m, d) and Y (n, d): shape (m, n)."""
        if self.name == "poly":
            return (self.gamma * (X @ Y.T) + self.coef0) ** int(self.degree)
        sq = (X * X).sum(1)[:, None] + (Y * Y).sum(1)[None, :] - 2.0 * (X @ Y.T)
        return np.exp(-self.gamma * np.maximum(sq, 0.0))

    @property
    def has_features(self) -> bool:
        """True when a finite, real feature map exists (polynomial with coef0 >= 0)."""
        return self.name == "poly" and self.coef0 >= 0

    def n_features(self, dim: int) -> int:
        """Number of weighted monomials of the explicit map, C(d + p, p) (fewer if coef0 == 0)."""
        return len(_monomials(dim, int(self.degree), self.coef0 == 0))

    def features(self, X: np.ndarray) -> np.ndarray:
        """Explicit feature map phi with phi(x).phi(y) = k(x, y); X (m, d) -> (m, F)."""
        if not self.has_features:
            raise ValueError("features: only the polynomial kernel with coef0 >= 0 has a finite feature map")
        p = int(self.degree)
        exps, w = _feature_weights(X.shape[1], p, float(self.gamma), float(self.coef0))
        powers = X[:, :, None] ** np.arange(p + 1)              # (m, d, p+1)
        cols = powers[:, np.arange(X.shape[1])[None, :], exps]  # (m, F, d)
        return cols.prod(2) * w


@lru_cache(maxsize=64)
def _feature_weights(dim: int, p: int, gamma: float, coef0: float) -> tuple[np.ndarray, np.ndarray]:
    """Exponents and weights of the multinomial expansion of (gamma x.y + coef0)^p,
    split symmetrically between x and y."""
    exps = _monomials(dim, p, coef0 == 0)
    tot = exps.sum(1)
    coef = np.array([factorial(p) / (np.prod([factorial(int(a)) for a in e]) * factorial(p - int(t)))
                     for e, t in zip(exps, tot)])
    off = coef0 ** (p - tot) if coef0 else (tot == p).astype(float)
    return exps, np.sqrt(coef * gamma ** tot * off)


@lru_cache(maxsize=64)
def _monomials(dim: int, degree: int, top_only: bool) -> np.ndarray:
    """All exponent vectors alpha in N^dim with |alpha| <= degree (== degree if top_only)."""
    out = [e for e in product(range(degree + 1), repeat=dim)
           if (sum(e) == degree if top_only else sum(e) <= degree)]
    assert len(out) == (comb(dim + degree - 1, degree) if top_only else comb(dim + degree, degree))
    return np.array(out, dtype=int).reshape(-1, dim)
