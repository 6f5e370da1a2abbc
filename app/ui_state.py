"""Small helpers shared by the server and its tests: tick-record access and
the participant / console state messages."""
from __future__ import annotations

import math

import numpy as np


def vec(rec: dict, name: str) -> np.ndarray | None:
    """A vector field of a tick record, whether stored whole or split into _0, _1, ..."""
    v = rec.get(name)
    if v is not None:
        return np.atleast_1d(np.asarray(v, dtype=float))
    parts = []
    while f"{name}_{len(parts)}" in rec:
        parts.append(float(rec[f"{name}_{len(parts)}"]))
    return np.array(parts) if parts else None


def num(x, default=None):
    """A JSON-safe float (NaN/inf become `default`)."""
    try:
        x = float(x)
    except (TypeError, ValueError):
        return default
    return x if math.isfinite(x) else default


def participant_state(screen, progress: str, role: str, *, time=None, banner=None,
                      confidence=None, received=None, deviation_mm=None) -> dict:
    return {"type": "state", "screen": screen.kind, "screen_id": screen.id, "title": screen.title,
            "text": screen.text, "hint": screen.hint, "button": screen.button, "progress": progress,
            "role": role, "time": time, "banner": banner, "confidence": confidence,
            "received": received, "deviation_mm": deviation_mm, **screen.extra}
