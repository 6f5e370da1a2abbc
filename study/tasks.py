"""The task library: paths in a task frame, completion rules and the deviation metric.

A task is a path made of exact primitives (line segments and circular arcs) in
task coordinates (metres). Planar tasks (dim 2) live in a horizontal task plane
in front of the arm: task x points to the participant's right (world -y), task y
away from the participant (world +x), seen from behind the robot. 3-D tasks
(dim 3) use their own frame (a tilted board, a vertical plane) and coordinates
(u, v, n), n along the plane normal.

Deviation (the paper's metric, "the component of motion normal to the
instantaneous direction of the path"): for a state s let p be the closest point
on the path and t the unit tangent there. The per-tick deviation is
|(s - p) - ((s - p) . t) t|. Inside the path s - p is already normal to t, so
this is the distance to the path; beyond either end it drops the component
along the end tangent, so moving along the path's direction before the start or
past the goal is not a deviation. A trial's mean and max deviation are the mean
and max of the per-tick values (see `deviation_stats`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

# Spacing of `Task.polyline` samples; display and metrics use the exact primitives.
POLYLINE_STEP_M = 0.002


class _Line:
    def __init__(self, a, b):
        self.a = np.asarray(a, float)
        self.b = np.asarray(b, float)
        d = self.b - self.a
        self.length = float(np.linalg.norm(d))
        self.t = d / self.length

    def point(self, sigma: float) -> np.ndarray:
        return self.a + self.t * sigma

    def tangent(self, sigma: float) -> np.ndarray:
        return self.t

    def closest(self, q: np.ndarray) -> float:
        return float(np.clip(np.dot(q - self.a, self.t), 0.0, self.length))


class _Arc:
    """Circle arc c + r (cos th u + sin th v), th from th0 over `sweep` (signed, rad)."""

    def __init__(self, c, r, th0, sweep, u=None, v=None):
        self.c = np.asarray(c, float)
        dim = self.c.size
        self.u = np.eye(dim)[0] if u is None else np.asarray(u, float)
        self.v = np.eye(dim)[1] if v is None else np.asarray(v, float)
        self.r, self.th0, self.sweep = float(r), float(th0), float(sweep)
        self.sign = 1.0 if sweep > 0 else -1.0
        self.length = self.r * abs(self.sweep)

    def _theta(self, sigma: float) -> float:
        return self.th0 + self.sign * sigma / self.r

    def point(self, sigma: float) -> np.ndarray:
        th = self._theta(sigma)
        return self.c + self.r * (math.cos(th) * self.u + math.sin(th) * self.v)

    def tangent(self, sigma: float) -> np.ndarray:
        th = self._theta(sigma)
        return self.sign * (-math.sin(th) * self.u + math.cos(th) * self.v)

    def closest(self, q: np.ndarray) -> float:
        w = q - self.c
        phi = math.atan2(float(w @ self.v), float(w @ self.u))
        alpha = ((phi - self.th0) * self.sign) % (2 * math.pi)
        span = abs(self.sweep)
        if alpha <= span:
            return alpha * self.r
        # Outside the arc's angular range: the nearer end wins.
        ends = (0.0, self.length)
        return min(ends, key=lambda s: float(np.linalg.norm(q - self.point(s))))


@dataclass(frozen=True)
class TaskFrame:
    """world = origin + axes @ s; `axes` has orthonormal columns, shape (3, dim)."""

    origin: np.ndarray
    axes: np.ndarray

    def to_world(self, s) -> np.ndarray:
        return self.origin + self.axes @ np.asarray(s, float)

    def from_world(self, x) -> np.ndarray:
        return self.axes.T @ (np.asarray(x, float) - self.origin)


@dataclass(frozen=True, eq=False)
class Task:
    name: str
    description: str
    frame: TaskFrame
    primitives: tuple
    time_limit_s: float = 30.0
    goal_tolerance_m: float = 0.015
    polyline: np.ndarray = field(init=False, repr=False)
    breaks: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        lengths = [p.length for p in self.primitives]
        object.__setattr__(self, "breaks", np.concatenate([[0.0], np.cumsum(lengths)]))
        pts = []
        for prim in self.primitives:
            n = max(2, int(math.ceil(prim.length / POLYLINE_STEP_M)) + 1)
            pts.extend(prim.point(s) for s in np.linspace(0.0, prim.length, n)[(1 if pts else 0):])
        object.__setattr__(self, "polyline", np.array(pts))
        self.polyline.setflags(write=False)

    # -- geometry -------------------------------------------------------------
    @property
    def dim(self) -> int:
        return int(self.frame.axes.shape[1])

    @property
    def length(self) -> float:
        return float(self.breaks[-1])

    @property
    def start(self) -> np.ndarray:
        return self.primitives[0].point(0.0)

    @property
    def goal(self) -> np.ndarray:
        return self.primitives[-1].point(self.primitives[-1].length)

    def to_world(self, s) -> np.ndarray:
        return self.frame.to_world(self._check(s))

    def from_world(self, x) -> np.ndarray:
        return self.frame.from_world(x)

    def point_at(self, sigma: float) -> np.ndarray:
        """Point at arc-length sigma (clamped to the path)."""
        i, local = self._locate(sigma)
        return self.primitives[i].point(local)

    def tangent_at(self, sigma: float) -> np.ndarray:
        i, local = self._locate(sigma)
        return self.primitives[i].tangent(local)

    def closest(self, s, s_min: float | None = None, s_max: float | None = None):
        """Closest path point -> (point, unit tangent, arc-length).

        s_min/s_max restrict the search to a stretch of the path (the simulated
        operator uses this to follow its progress on self-crossing or tight paths).
        """
        q = self._check(s)
        lo = 0.0 if s_min is None else max(0.0, float(s_min))
        hi = self.length if s_max is None else min(self.length, float(s_max))
        if hi < lo:
            lo = hi = min(max(lo, 0.0), self.length)
        best = None
        for i, prim in enumerate(self.primitives):
            a, b = self.breaks[i], self.breaks[i + 1]
            if b < lo or a > hi:
                continue
            local = prim.closest(q)
            local = min(max(local, lo - a), hi - a, prim.length)
            local = max(local, 0.0)
            p = prim.point(local)
            d = float(np.linalg.norm(q - p))
            if best is None or d < best[0]:
                best = (d, p, prim.tangent(local), a + local)
        _, p, t, sigma = best
        return p, t, float(sigma)

    def deviation(self, s) -> float:
        """Normal distance to the path (module docstring has the exact definition)."""
        return self.deviation_and_progress(s)[0]

    def progress(self, s) -> float:
        """Fraction of the path's length covered by the closest point, in [0, 1]."""
        return self.closest(s)[2] / self.length

    def deviation_and_progress(self, s) -> tuple[float, float]:
        """Both from one closest-point search (the control tick logs both every tick)."""
        p, t, sigma = self.closest(s)
        e = np.asarray(s, float) - p
        if sigma <= 1e-12 or sigma >= self.length - 1e-12:
            e = e - (e @ t) * t
        return float(np.linalg.norm(e)), sigma / self.length

    def done(self, s) -> bool:
        return bool(np.linalg.norm(self._check(s) - self.goal) <= self.goal_tolerance_m)

    def _locate(self, sigma: float):
        sigma = min(max(float(sigma), 0.0), self.length)
        i = int(np.searchsorted(self.breaks, sigma, side="right") - 1)
        i = min(max(i, 0), len(self.primitives) - 1)
        return i, sigma - self.breaks[i]

    def _check(self, s) -> np.ndarray:
        q = np.asarray(s, dtype=float)
        if q.shape != (self.dim,):
            raise ValueError(f"task {self.name!r}: state must have shape ({self.dim},), got {q.shape}")
        if not np.all(np.isfinite(q)):
            raise ValueError(f"task {self.name!r}: state must be finite, got {q.tolist()}")
        return q


def deviation_stats(task: Task, states) -> tuple[float, float]:
    """(mean, max) per-tick deviation over a trajectory of task states, metres."""
    states = np.asarray(states, float).reshape(-1, task.dim)
    if len(states) == 0:
        raise ValueError("deviation_stats: no states given")
    dev = np.array([task.deviation(s) for s in states])
    return float(dev.mean()), float(dev.max())


# -- the library --------------------------------------------------------------
# Planar tasks: horizontal plane 0.10 m above the table top, 0.42 m in front of
# the arm's base, where the cup's bottom centre (site "ee") travels. The shipped
# MJCF draws a board whose top is this plane (app/robot/kinova_gen3.xml).
PLANAR_ORIGIN = np.array([0.42, 0.0, 0.10])
PLANAR_FRAME = TaskFrame(PLANAR_ORIGIN, np.array([[0.0, 1.0], [-1.0, 0.0], [0.0, 0.0]]))


def _frame3(origin, u, v) -> TaskFrame:
    u = np.asarray(u, float) / np.linalg.norm(u)
    v = np.asarray(v, float)
    v = v - (v @ u) * u
    v /= np.linalg.norm(v)
    return TaskFrame(np.asarray(origin, float), np.column_stack([u, v, np.cross(u, v)]))


def _build() -> dict[str, Task]:
    pi = math.pi
    tasks = []
    P = PLANAR_FRAME
    tasks.append(Task("line", "straight line, 0.40 m", P, (_Line([-0.2, 0.0], [0.2, 0.0]),)))
    half = math.asin(0.2 / 0.6)
    tasks.append(Task("arc", "large-radius arc (R = 0.60 m), low curvature", P,
                      (_Arc([0.0, -0.6 * math.cos(half)], 0.6, pi / 2 + half, -2 * half),)))
    tasks.append(Task("semicircle", "small-radius semicircle (R = 0.12 m), high curvature", P,
                      (_Arc([0.0, -0.06], 0.12, pi, -pi),)))
    tasks.append(Task("line_to_line", "two perpendicular 0.25 m segments", P,
                      (_Line([-0.15, -0.12], [0.10, -0.12]), _Line([0.10, -0.12], [0.10, 0.13]))))
    r = 0.05
    tasks.append(Task("line_to_sine", "0.20 m line, then three R = 0.05 m semicircles (sine-like)", P,
                      (_Line([-0.25, 0.0], [-0.05, 0.0]),
                       _Arc([0.0, 0.0], r, pi, -pi), _Arc([0.1, 0.0], r, pi, pi),
                       _Arc([0.2, 0.0], r, pi, -pi)),
                      time_limit_s=40.0))
    tasks.append(Task("practice", "diagonal practice line, 0.34 m", P,
                      (_Line([-0.15, -0.08], [0.15, 0.08]),), time_limit_s=60.0))
    # Board tilted 30 deg up away from the participant; u to the right, v up the slope.
    board = _frame3([0.45, 0.0, 0.22], [0, -1, 0], [math.cos(pi / 6), 0, math.sin(pi / 6)])
    tasks.append(Task("board_wipe", "3-D: wipe stroke on a board tilted 30 deg (out, U-turn, back)",
                      board,
                      (_Line([-0.12, -0.05, 0], [0.12, -0.05, 0]),
                       _Arc([0.12, 0.0, 0], 0.05, -pi / 2, pi, u=[1, 0, 0], v=[0, 1, 0]),
                       _Line([0.12, 0.05, 0], [-0.12, 0.05, 0])), time_limit_s=40.0))
    # Vertical plane facing the participant: u to the right, v up.
    door = _frame3([0.42, 0.0, 0.22], [0, -1, 0], [0, 0, 1])
    tasks.append(Task("door_arc", "3-D: door-like quarter arc (R = 0.20 m) in a vertical plane", door,
                      (_Arc([0.0, -0.05, 0.0], 0.2, 0.0, pi / 2, u=[1, 0, 0], v=[0, 1, 0]),)))
    return {t.name: t for t in tasks}


TASKS: dict[str, Task] = _build()


def get_task(name: str) -> Task:
    try:
        return TASKS[name]
    except KeyError:
        raise ValueError(f"unknown task {name!r}; expected one of: {', '.join(TASKS)}") from None
