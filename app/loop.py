"""The one control tick, shared by the live server and headless runs.

    s      = task.from_world(robot.ee_world())   # measured end effector, task coords
    s_user = s + v_max * u * dt                  # f(s, u), what the raw input asks for
    r      = assistant.step(s, s_user)           # blended target s_R (or s_user unassisted)
    robot.set_target_world(task.to_world(r.target)); robot.step_control(dt)

Order within a tick: the record holds the state measured at the start of the
tick and the command computed from it. If that state is at the goal, the trial
ends on this tick (the arm is not moved again). Time limits count active
(unpaused) time only. Input is untrusted: wrong shape or non-finite values
become a zero command with `input_ok = 0`; values are clipped to [-1, 1].
"""
from __future__ import annotations

import copy
import math
from collections import deque

import numpy as np

NAN = float("nan")


class InputDegradation:
    """Degrade the input stream like a worse device or link would.

    Applied in device order: quantise each axis to `quantize_levels` evenly spaced
    values in [-1, 1] (the stick), sample-and-hold at `rate_hz` (the device's
    report rate), then delay by `latency_ms` (the link). 0 turns each one off.
    """

    KEYS = ("latency_ms", "rate_hz", "quantize_levels")

    def __init__(self, latency_ms: float = 0.0, rate_hz: float = 0.0, quantize_levels: int = 0):
        for name, v in (("latency_ms", latency_ms), ("rate_hz", rate_hz)):
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v) or v < 0:
                raise ValueError(f"degradation.{name}: expected a number >= 0 (0 = off), got {v!r}")
        if (not isinstance(quantize_levels, (int, np.integer)) or isinstance(quantize_levels, bool)
                or quantize_levels < 0 or quantize_levels == 1):
            raise ValueError(f"degradation.quantize_levels: expected 0 (off) or an integer >= 2, "
                             f"got {quantize_levels!r}")
        self.latency_ms, self.rate_hz, self.quantize_levels = float(latency_ms), float(rate_hz), int(quantize_levels)
        self.reset()

    @classmethod
    def from_dict(cls, d: dict | None) -> "InputDegradation | None":
        """None, {} or all-zero -> None (no degradation); unknown keys raise ValueError."""
        if not d:
            return None
        unknown = sorted(set(d) - set(cls.KEYS))
        if unknown:
            raise ValueError(f"degradation: unknown key(s) {unknown}; expected {list(cls.KEYS)}")
        deg = cls(**d)
        return deg if deg.active else None

    @property
    def active(self) -> bool:
        return self.latency_ms > 0 or self.rate_hz > 0 or self.quantize_levels > 0

    def reset(self) -> None:
        self._held = None            # (u, sample time, age at sampling)
        self._next_sample = -math.inf
        self._queue: deque = deque()
        self._last_out = None        # newest sample through the link

    def quantize(self, u: np.ndarray) -> np.ndarray:
        n = self.quantize_levels
        if n == 0:
            return u
        step = 2.0 / (n - 1)
        return np.clip(np.round((u + 1.0) / step) * step - 1.0, -1.0, 1.0)

    def apply(self, t: float, u: np.ndarray, age_ms: float = 0.0) -> tuple[np.ndarray, float]:
        """The command the loop sees at time t (s), and its age in ms."""
        u = self.quantize(np.asarray(u, float))
        if self.rate_hz <= 0 or t >= self._next_sample - 1e-9 or self._held is None:
            self._held = (u, t, age_ms)
            if self.rate_hz > 0:
                # next report one period on; if the loop fell behind, one period from now
                period = 1.0 / self.rate_hz
                nxt = self._next_sample + period if math.isfinite(self._next_sample) else t + period
                self._next_sample = nxt if nxt > t else t + period
        held_u, t_sample, age0 = self._held
        self._queue.append((t, held_u, t_sample, age0))
        delay = self.latency_ms / 1000.0
        out = None
        while self._queue and self._queue[0][0] <= t - delay + 1e-9:
            out = self._queue.popleft()
        if out is not None:
            self._last_out = out
        elif self._last_out is None:
            return np.zeros_like(u), NAN      # nothing has arrived through the link yet
        _, u_out, t_sample, age0 = self._last_out
        return u_out.copy(), age0 + (t - t_sample) * 1000.0

    def __repr__(self) -> str:
        return (f"InputDegradation(latency_ms={self.latency_ms}, rate_hz={self.rate_hz}, "
                f"quantize_levels={self.quantize_levels})")


def assistant_from_table(table: dict | None, task, default_confidence: str = "none"):
    """The assistant an [assistance] table asks for; None when it asks for none.

    confidence "oracle" blends toward the task's true path (a virtual fixture with
    the constraint known), with c = 0.6 unless the table sets fixed_confidence.
    """
    from assist import AssistConfig, ConstraintAssistant, OracleAssistant  # noqa: PLC0415
    a = dict(table or {})
    conf = a.get("confidence", default_confidence)
    if conf == "none":
        return None
    if conf == "oracle":
        a["confidence"] = "fixed"
        a.setdefault("fixed_confidence", 0.6)
        return OracleAssistant(lambda s: task.closest(s)[:2], AssistConfig.from_dict(a), task.dim)
    return ConstraintAssistant(AssistConfig.from_dict(a), dim=task.dim)


class TrialRunner:
    def __init__(self, robot, task, assistant=None, v_max: float = 0.08, control_hz: float = 60,
                 degradation: dict | InputDegradation | None = None, time_limit_s: float | None = None):
        if not (math.isfinite(v_max) and v_max > 0):
            raise ValueError(f"v_max: expected a speed > 0 in m/s, got {v_max!r}")
        if not (math.isfinite(control_hz) and control_hz > 0):
            raise ValueError(f"control_hz: expected a rate > 0 in Hz, got {control_hz!r}")
        self.robot, self.task, self.assistant = robot, task, assistant
        self.v_max, self.control_hz, self.dt = float(v_max), float(control_hz), 1.0 / float(control_hz)
        if isinstance(degradation, dict) or degradation is None:
            degradation = InputDegradation.from_dict(degradation)
        self.degradation = degradation
        self.time_limit_s = float(task.time_limit_s if time_limit_s is None else time_limit_s)
        self.k = task.dim
        self.reset()

    def reset(self) -> None:
        """Arm to the task's start pose, assistant and input filters cleared."""
        self.robot.reset_to(self.task)
        # Probe first: a wrapped step() (timing, logging) may reach the real assistant,
        # and the reset below wipes whatever the probe did to it.
        self._diag_keys = self._probe_diagnostics()
        if self.assistant is not None and hasattr(self.assistant, "reset"):
            self.assistant.reset()
        if self.degradation is not None:
            self.degradation.reset()
        self.records: list[dict] = []
        self._tick = 0
        self._active = 0
        self.finished = False
        self.goal_reached = False
        self.last_error: str | None = None

    def _probe_diagnostics(self) -> list[str]:
        """The assistant's diagnostic keys, from a throwaway copy, so every row has the same columns."""
        if self.assistant is None:
            return []
        try:
            s = self.task.from_world(self.robot.ee_world())
            probe = copy.deepcopy(self.assistant)
            return [k for k in probe.step(s, s).diagnostics]
        except Exception:
            return []

    @property
    def elapsed_s(self) -> float:
        """Active (unpaused) trial time."""
        return self._active * self.dt

    def _sanitize(self, u) -> tuple[np.ndarray, bool]:
        try:
            a = np.asarray(u, dtype=float)
        except (TypeError, ValueError):
            return np.zeros(self.k), False
        if a.shape != (self.k,):
            return np.zeros(self.k), False
        ok = bool(np.all(np.isfinite(a)))
        a = np.where(np.isfinite(a), a, 0.0)
        return np.clip(a, -1.0, 1.0), ok

    def tick(self, u, input_age_ms: float = 0.0, paused: bool = False) -> dict:
        """One control period; returns its record (appended to `records` until finished)."""
        t = self._tick * self.dt
        u, ok = self._sanitize(u)
        try:
            age = float(input_age_ms)
        except (TypeError, ValueError):
            age = NAN
        if not math.isfinite(age) or age < 0:
            age = NAN
        if self.degradation is not None:
            u, age = self.degradation.apply(t, u, age)
        s = self.task.from_world(self.robot.ee_world())
        was_finished = self.finished
        hold = paused or self.finished
        if not hold and self.task.done(s):
            self.finished, self.goal_reached, hold = True, True, True

        proj = np.full(self.k, NAN)
        c1 = c2 = c3 = c = 0.0
        diag: dict = {}
        assist_ok = 1
        if hold:
            s_user, target = s.copy(), s.copy()
            if hasattr(self.robot, "hold"):
                self.robot.hold()
            else:
                self.robot.set_target_world(self.robot.ee_world())
        else:
            s_user = s + self.v_max * u * self.dt
            target = s_user
            if self.assistant is not None:
                # A failing assistant must not stop a live session: fall back to the raw input.
                try:
                    r = self.assistant.step(s, s_user)
                    r_target = np.asarray(r.target, float)
                    if r_target.shape == s.shape and np.all(np.isfinite(r_target)):
                        target = r_target
                        proj = np.asarray(r.projection, float).reshape(self.k)
                        c1, c2, c3, c = (float(np.clip(x, 0.0, 1.0)) for x in (r.c1, r.c2, r.c3, r.confidence))
                    else:
                        assist_ok = 0
                    diag = r.diagnostics
                except Exception as exc:      # noqa: BLE001 - logged in the record and last_error
                    assist_ok = 0
                    self.last_error = f"assistant.step: {exc!r}"
            self.robot.set_target_world(self.task.to_world(target))
        self.robot.step_control(self.dt)

        rec = {"tick": self._tick, "t_s": t}
        rec.update({f"u_{i}": float(v) for i, v in enumerate(u)})
        rec.update({f"s_{i}": float(v) for i, v in enumerate(s)})
        rec.update({f"s_user_{i}": float(v) for i, v in enumerate(s_user)})
        rec.update({f"proj_{i}": float(v) for i, v in enumerate(proj)})
        rec.update({f"target_{i}": float(v) for i, v in enumerate(target)})
        deviation, progress = self.task.deviation_and_progress(s)
        rec.update(c1=c1, c2=c2, c3=c3, c=c, deviation_m=deviation,
                   input_age_ms=age, paused=int(bool(paused)))
        rec.update(progress=progress, ik_error_m=self.robot.last_ik.error_m,
                   ik_clamped=int(self.robot.last_ik.clamped), input_ok=int(ok), assist_ok=assist_ok)
        for key in self._diag_keys:
            v = diag.get(key, NAN)
            rec[key] = float(v) if isinstance(v, (int, float, np.floating, np.integer)) else NAN

        self._tick += 1
        if not was_finished:
            self.records.append(rec)
            if not hold:
                self._active += 1
                if self.elapsed_s >= self.time_limit_s - 1e-9:
                    self.finished = True
        return rec

    def summary(self) -> dict:
        """Trial metrics over the active ticks (mean/max of per-tick deviation)."""
        dev = [r["deviation_m"] for r in self.records if not r["paused"]]
        return {
            "duration_s": self.elapsed_s,
            "mean_deviation_m": float(np.mean(dev)) if dev else NAN,
            "max_deviation_m": float(np.max(dev)) if dev else NAN,
            "goal_reached": bool(self.goal_reached),
            "status": "completed" if self.goal_reached else "timeout",
        }

    def run(self, operator, max_ticks: int | None = None) -> dict:
        """Headless: drive the trial with a simulated operator until it finishes."""
        limit = max_ticks if max_ticks is not None else int(math.ceil(self.time_limit_s * self.control_hz)) + 2
        for _ in range(limit):
            if self.finished:
                break
            s = self.task.from_world(self.robot.ee_world())
            self.tick(operator.act(self._tick * self.dt, s))
        return self.summary()
