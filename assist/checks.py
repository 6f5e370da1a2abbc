"""Input checks shared by the assist classes."""
from __future__ import annotations

import numpy as np


def as_state(value, name: str, dim: int) -> np.ndarray:
    """Validate a state: finite floats of shape (dim,); ValueError naming `name` otherwise."""
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected {dim} numbers, got {value!r}") from None
    if a.shape != (dim,):
        raise ValueError(f"{name}: expected shape ({dim},), got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: expected finite numbers, got {a.tolist()}")
    return a.copy()
