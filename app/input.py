"""The participant's input channel: validate browser messages, keep the latest.

The page (app/web/participant.js) reads the gamepad or held keys and sends, at
>= 30 Hz, a JSON message over the app's own WebSocket:

    {"type": "input", "seq": 17, "t": 123456.7, "axes": [x, y, ...],
     "a": false, "source": "gamepad" | "keyboard" | "none", "focused": true}

`axes` are raw stick values in screen terms (x right, y up = away on screen).
Everything that reaches the loop goes through `parse_input` (every field
checked and clamped) and `InputChannel` (out-of-order messages dropped, input
older than `stale_ms` reads as zero). The deadzone and the camera-relative
mapping are applied here, on the server, so one mapping holds for every
participant whatever their browser does.
"""
from __future__ import annotations

import json
import math
import threading
import time
from dataclasses import dataclass

import numpy as np

MAX_MESSAGE_BYTES = 4096
MAX_AXES = 4
SOURCES = ("gamepad", "keyboard", "none", "script")


class InputError(ValueError):
    """A browser message that cannot be used; the text names the field."""


@dataclass(frozen=True)
class InputMessage:
    seq: int
    client_t_ms: float
    axes: tuple[float, ...]
    a: bool
    source: str
    focused: bool


def _number(obj: dict, key: str, lo: float, hi: float) -> float:
    v = obj.get(key)
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise InputError(f"input message: field '{key}' must be a number, got {type(v).__name__}")
    v = float(v)
    if not math.isfinite(v):
        raise InputError(f"input message: field '{key}' must be finite, got {v}")
    return min(max(v, lo), hi)


def parse_input(raw: str | bytes | dict) -> InputMessage:
    """Check one message from a browser; raise InputError naming the bad field."""
    if isinstance(raw, (bytes, bytearray)):
        if len(raw) > MAX_MESSAGE_BYTES:
            raise InputError(f"input message: {len(raw)} bytes, at most {MAX_MESSAGE_BYTES} expected")
        try:
            raw = raw.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise InputError(f"input message: not UTF-8 ({exc.reason})") from None
    if isinstance(raw, str):
        if len(raw) > MAX_MESSAGE_BYTES:
            raise InputError(f"input message: {len(raw)} characters, at most {MAX_MESSAGE_BYTES} expected")
        try:
            raw = json.loads(raw)
        except (ValueError, RecursionError) as exc:
            raise InputError(f"input message: not JSON ({str(exc)[:60]})") from None
    if not isinstance(raw, dict):
        raise InputError(f"input message: a JSON object expected, got {type(raw).__name__}")
    seq = raw.get("seq")
    if isinstance(seq, bool) or not isinstance(seq, int) or not 0 <= seq < 2**53:
        raise InputError("input message: field 'seq' must be an integer in [0, 2^53)")
    t = _number(raw, "t", 0.0, 1e15)
    axes = raw.get("axes")
    if not isinstance(axes, list) or not 1 <= len(axes) <= MAX_AXES:
        raise InputError(f"input message: field 'axes' must be a list of 1..{MAX_AXES} numbers")
    clean = []
    for i, v in enumerate(axes):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
            raise InputError(f"input message: axes[{i}] must be a finite number, got {v!r}"[:120])
        clean.append(min(max(float(v), -1.0), 1.0))
    a = raw.get("a", False)
    if not isinstance(a, bool):
        raise InputError("input message: field 'a' must be true or false")
    source = raw.get("source", "none")
    if source not in SOURCES:
        raise InputError(f"input message: field 'source' must be one of {', '.join(SOURCES)}")
    focused = raw.get("focused", True)
    if not isinstance(focused, bool):
        raise InputError("input message: field 'focused' must be true or false")
    return InputMessage(seq, t, tuple(clean), a, source, focused)


def radial_deadzone(xy: np.ndarray, deadzone: float) -> np.ndarray:
    """Zero inside the circle of radius `deadzone`, then rescaled so the command
    grows from 0 at the edge to 1 at full tilt (no jump when motion starts)."""
    xy = np.asarray(xy, dtype=float)
    r = float(np.linalg.norm(xy))
    if r <= deadzone or r == 0.0:
        return np.zeros_like(xy)
    scaled = min(1.0, (r - deadzone) / (1.0 - deadzone))
    return xy / r * scaled


def screen_mapping(plane_axes_world: np.ndarray, cam_right: np.ndarray, cam_up: np.ndarray) -> np.ndarray:
    """Matrix taking a stick direction on screen (x right, y up) to task-plane
    coordinates, so that 'up' on the stick moves the arm up/away on screen.

    `plane_axes_world` is (2, 3): the task plane's unit axes in world frame.
    The task-to-screen map S is inverted and its columns normalised, so full
    tilt along either stick axis asks for full speed.
    """
    e = np.asarray(plane_axes_world, dtype=float)
    if e.shape != (2, 3):
        raise ValueError(f"plane_axes_world: shape (2, 3) expected, got {e.shape}")
    r = np.asarray(cam_right, dtype=float)
    u = np.asarray(cam_up, dtype=float)
    s = np.array([[e[0] @ r, e[1] @ r], [e[0] @ u, e[1] @ u]])
    if abs(np.linalg.det(s)) < 1e-3:
        raise ValueError("screen_mapping: the task plane is seen edge-on from this camera; choose another view")
    m = np.linalg.inv(s)
    return m / np.linalg.norm(m, axis=0, keepdims=True)


@dataclass
class InputSample:
    """What the loop reads each tick."""
    u: np.ndarray          # command in task coordinates, each in [-1, 1]
    raw: tuple[float, ...]  # clamped stick as sent
    age_ms: float          # since the last accepted message (inf if none)
    stale: bool
    seq: int
    source: str
    focused: bool
    a: bool


@dataclass
class ChannelStats:
    accepted: int = 0
    malformed: int = 0
    out_of_order: int = 0
    not_controller: int = 0
    last_error: str = ""


class InputChannel:
    """Latest input from the one controlling browser, thread-safe.

    `mapping` (dim x n_axes) takes the dead-zoned stick to task coordinates;
    `sensitivity` scales it (then clipped to [-1, 1]).
    """

    def __init__(self, mapping: np.ndarray | None = None, deadzone: float = 0.15,
                 sensitivity: float = 1.0, stale_ms: float = 250.0, clock=time.monotonic):
        if not 0.0 <= deadzone < 1.0:
            raise ValueError(f"deadzone: a value in [0, 1) expected, got {deadzone}")
        if not sensitivity > 0:
            raise ValueError(f"sensitivity: a positive number expected, got {sensitivity}")
        self.mapping = np.eye(2) if mapping is None else np.asarray(mapping, dtype=float)
        self.deadzone = float(deadzone)
        self.sensitivity = float(sensitivity)
        self.stale_ms = float(stale_ms)
        self.clock = clock
        self.stats = ChannelStats()
        self._lock = threading.Lock()
        self._msg: InputMessage | None = None
        self._recv_t = -math.inf
        self._a_presses = 0
        self._owner: object | None = None

    @property
    def dim(self) -> int:
        return self.mapping.shape[0]

    def reset(self, owner: object | None = None) -> None:
        """Forget the last message (a new controller starts its own sequence)."""
        with self._lock:
            self._msg = None
            self._recv_t = -math.inf
            self._owner = owner

    def submit(self, raw, owner: object | None = None) -> bool:
        """Offer one message; returns whether it was accepted. Never raises."""
        try:
            msg = parse_input(raw)
        except InputError as exc:
            self._count("malformed", str(exc))
            return False
        except Exception as exc:  # a message must never take the loop down
            self._count("malformed", f"input message: {type(exc).__name__}")
            return False
        with self._lock:
            if owner is not None and self._owner is not None and owner is not self._owner:
                self.stats.not_controller += 1
                return False
            if self._msg is not None and msg.seq <= self._msg.seq:
                self.stats.out_of_order += 1
                return False
            if msg.a and not (self._msg is not None and self._msg.a):
                self._a_presses += 1
            self._msg = msg
            self._recv_t = self.clock()
            self.stats.accepted += 1
        return True

    def _count(self, kind: str, text: str) -> None:
        with self._lock:
            setattr(self.stats, kind, getattr(self.stats, kind) + 1)
            self.stats.last_error = text

    def take_a_presses(self) -> int:
        """A-button presses (rising edges) since the last call."""
        with self._lock:
            n, self._a_presses = self._a_presses, 0
            return n

    def latest(self) -> InputSample:
        with self._lock:
            msg, recv_t = self._msg, self._recv_t
        age_ms = (self.clock() - recv_t) * 1000.0 if msg is not None else math.inf
        zero = np.zeros(self.dim)
        if msg is None:
            return InputSample(zero, (), age_ms, True, -1, "none", False, False)
        stale = age_ms > self.stale_ms
        n = self.mapping.shape[1]
        stick = np.zeros(n)
        k = min(n, len(msg.axes))
        stick[:k] = msg.axes[:k]
        if stale or not msg.focused:
            u = zero
        else:
            stick[:2] = radial_deadzone(stick[:2], self.deadzone)
            if n > 2:  # extra axes (3-D tasks) get the same deadzone, one by one
                stick[2:] = [radial_deadzone(np.array([v]), self.deadzone)[0] for v in stick[2:]]
            u = np.clip(self.sensitivity * (self.mapping @ stick), -1.0, 1.0)
        return InputSample(u, msg.axes, age_ms, stale, msg.seq, msg.source, msg.focused, msg.a)
