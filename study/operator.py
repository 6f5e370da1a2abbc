"""A simulated participant with a joystick, for tests, pilots and benchmarks.

Model, per control tick (any rate; dt is taken from successive `act` calls):
1. Perception: the operator sees the robot's *measured* task state from
   `reaction_delay_s` ago (so assistance feeds back into its commands).
2. Pure pursuit: find the closest path point near its current progress, aim at
   the point `lookahead_m` further along the path, push at `speed` (a fraction
   of full stick), slowing within `slow_radius_m` of the goal. On paths made of
   several pieces (line_to_line, line_to_sine) the look-ahead stops at the end
   of the current piece until the operator is within `switch_distance_m` of it:
   it follows one constraint, then switches to the next.
3. Hand: a first-order lag (`hand_tau_s`) between intention and stick.
4. Stick noise: an Ornstein-Uhlenbeck process (stationary std `noise_std`,
   time constant `noise_tau_s`) plus a constant personal `bias`.
5. Stick: radial deadzone `deadzone`, then saturation to [-1, 1] per axis.
Complacent mode (optional): once the operator feels assistance (measured motion
departs from what its own commands would give, for `complacent_onset_s`), it
stops steering and pushes toward the goal in one fixed direction, as the paper
observed; it steers again close to the goal, or when it finds itself more than
`complacent_recover_m` off the path (and may relax again once it feels help).
"""
from __future__ import annotations

from collections import deque
from dataclasses import asdict, dataclass, fields

import numpy as np


@dataclass(frozen=True)
class OperatorParams:
    lookahead_m: float = 0.05
    reaction_delay_s: float = 0.2
    speed: float = 0.7                # preferred stick magnitude, fraction of full
    slow_radius_m: float = 0.04
    switch_distance_m: float = 0.02
    hand_tau_s: float = 0.08
    noise_std: float = 0.12
    noise_tau_s: float = 0.4
    bias: tuple = (0.0, 0.0)          # constant stick offset (padded/truncated to k)
    deadzone: float = 0.08
    complacent: bool = False
    complacent_onset_s: float = 0.6
    complacent_recover_m: float = 0.04   # this far off the path, a complacent operator steers again
    v_max: float = 0.08               # m/s at full stick; what the operator expects

    def __post_init__(self):
        positive = ("lookahead_m", "speed", "slow_radius_m", "hand_tau_s", "noise_tau_s", "v_max")
        for name in positive:
            v = getattr(self, name)
            if not np.isfinite(v) or v <= 0:
                raise ValueError(f"OperatorParams.{name} must be a positive number, got {v!r}")
        for name in ("reaction_delay_s", "switch_distance_m", "noise_std", "complacent_onset_s",
                     "complacent_recover_m"):
            v = getattr(self, name)
            if not np.isfinite(v) or v < 0:
                raise ValueError(f"OperatorParams.{name} must be >= 0, got {v!r}")
        if not 0 <= self.deadzone < 1:
            raise ValueError(f"OperatorParams.deadzone must be in [0, 1), got {self.deadzone!r}")
        if self.speed > 1:
            raise ValueError(f"OperatorParams.speed must be <= 1 (full stick), got {self.speed!r}")

    @classmethod
    def sample(cls, rng: np.random.Generator, dim: int = 2, complacent: bool = False,
               v_max: float = 0.08) -> "OperatorParams":
        """One simulated person; ranges are plausible for a thumb on a gamepad stick."""
        bias_dir = rng.normal(size=dim)
        bias_dir /= np.linalg.norm(bias_dir)
        return cls(
            lookahead_m=float(rng.uniform(0.03, 0.08)),
            reaction_delay_s=float(rng.uniform(0.15, 0.30)),
            speed=float(rng.uniform(0.5, 0.9)),
            slow_radius_m=float(rng.uniform(0.03, 0.06)),
            switch_distance_m=float(rng.uniform(0.01, 0.03)),
            hand_tau_s=float(rng.uniform(0.05, 0.15)),
            noise_std=float(rng.uniform(0.05, 0.20)),
            noise_tau_s=float(rng.uniform(0.2, 0.8)),
            bias=tuple(float(b) for b in bias_dir * rng.uniform(0.0, 0.05)),
            deadzone=float(rng.uniform(0.05, 0.10)),
            complacent=complacent,
            complacent_onset_s=float(rng.uniform(0.4, 1.0)),
            complacent_recover_m=float(rng.uniform(0.03, 0.06)),
            v_max=v_max,
        )

    def to_dict(self) -> dict:
        d = asdict(self)
        d["bias"] = list(self.bias)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "OperatorParams":
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"OperatorParams: unknown key(s) {sorted(unknown)}; expected {sorted(known)}")
        d = dict(d)
        if "bias" in d:
            d["bias"] = tuple(float(b) for b in d["bias"])
        return cls(**d)


class SimulatedOperator:
    def __init__(self, task, params: OperatorParams | None = None, seed: int | None = 0):
        self.task = task
        self.params = params or OperatorParams()
        self.seed = seed
        self.k = task.dim
        self.reset()

    def reset(self) -> None:
        self._rng = np.random.default_rng(self.seed)
        self._seen: deque = deque()           # (t, measured state)
        self._t_last: float | None = None
        self._sigma = 0.0                      # progress along the path, metres
        self._hand = np.zeros(self.k)
        self._noise = np.zeros(self.k)
        self._prev_entry = None
        self._moved = np.zeros(self.k)        # smoothed measured and expected velocity
        self._expected = np.zeros(self.k)
        self._felt_s = 0.0
        self.complacent_active = False
        self.recoveries = 0                    # times complacency ended because it drifted off
        self._push_dir = None
        b = np.zeros(self.k)
        nb = min(self.k, len(self.params.bias))
        b[:nb] = self.params.bias[:nb]
        self._bias = b

    def act(self, t: float, measured_state) -> np.ndarray:
        """Stick command in [-1, 1]^k for time t (s) given the measured task state."""
        p = self.params
        s = np.asarray(measured_state, float)
        if s.shape != (self.k,) or not np.all(np.isfinite(s)):
            raise ValueError(f"SimulatedOperator.act: measured_state must be finite with shape ({self.k},), "
                             f"got {s.tolist()}")
        dt = 0.0 if self._t_last is None else max(0.0, float(t) - self._t_last)
        self._t_last = float(t)
        entry = [float(t), s.copy(), np.zeros(self.k)]     # time, state, command issued then
        self._seen.append(entry)
        # Perceived state: the newest observation at least reaction_delay_s old.
        while len(self._seen) > 1 and self._seen[1][0] <= t - p.reaction_delay_s + 1e-9:
            self._seen.popleft()
        self._update_complacency(self._seen[0])
        intent = self._intent(self._seen[0][1])
        # Hand lag, then OU noise (exact discretisation), then the stick.
        a = 1.0 - np.exp(-dt / p.hand_tau_s)
        self._hand += a * (intent - self._hand)
        if dt > 0 and p.noise_std > 0:
            rho = np.exp(-dt / p.noise_tau_s)
            self._noise = rho * self._noise + p.noise_std * np.sqrt(1 - rho * rho) * self._rng.normal(size=self.k)
        u = self._stick(self._hand + self._noise + self._bias)
        entry[2] = u
        return u

    def _intent(self, seen: np.ndarray) -> np.ndarray:
        p, task = self.params, self.task
        # Progress: search near the last progress so tight or looping paths are not skipped.
        _, _, sigma = task.closest(seen, self._sigma - 0.03, self._sigma + max(0.06, 2 * p.lookahead_m))
        self._sigma = max(self._sigma, sigma)
        to_goal = task.goal - seen
        dist_goal = float(np.linalg.norm(to_goal))
        if self.complacent_active and task.deviation(seen) > p.complacent_recover_m:
            # dragged too far off: take over again (and may relax again later)
            self.complacent_active, self._felt_s = False, 0.0
            self._moved[:] = 0.0
            self._expected[:] = 0.0
            self.recoveries += 1
        if self.complacent_active and dist_goal > p.slow_radius_m + p.lookahead_m:
            return self._push_dir * p.speed
        aim_sigma = self._sigma + p.lookahead_m
        # Constraint switching: hold the look-ahead on the current piece until near its end.
        i = int(np.searchsorted(task.breaks, self._sigma, side="right") - 1)
        if i < len(task.primitives) - 1 and task.breaks[i + 1] - self._sigma > p.switch_distance_m:
            aim_sigma = min(aim_sigma, task.breaks[i + 1])
        aim = task.point_at(aim_sigma) if aim_sigma < task.length else task.goal
        d = aim - seen
        n = float(np.linalg.norm(d))
        if n < 1e-9:
            return np.zeros(self.k)
        mag = p.speed
        if dist_goal < p.slow_radius_m:
            # Slow down near the goal but stay clear of the deadzone so the goal is reached.
            mag = max(p.speed * dist_goal / p.slow_radius_m, p.deadzone + 0.1)
        return d / n * mag

    def _update_complacency(self, entry) -> None:
        """Compare perceived motion with what the commands issued then should have done."""
        p, prev = self.params, self._prev_entry
        self._prev_entry = entry
        if not p.complacent or self.complacent_active or prev is None or prev is entry:
            return
        dt = entry[0] - prev[0]
        if dt <= 0:
            return
        a = 1.0 - np.exp(-dt / 0.2)
        self._moved += a * ((entry[1] - prev[1]) / dt - self._moved)
        self._expected += a * (prev[2] * p.v_max - self._expected)
        felt = np.linalg.norm(self._moved - self._expected) > 0.35 * p.v_max
        self._felt_s = self._felt_s + dt if felt else 0.0
        if self._felt_s >= p.complacent_onset_s:
            self.complacent_active = True
            g = self.task.goal - entry[1]
            self._push_dir = g / max(float(np.linalg.norm(g)), 1e-9)

    def _stick(self, v: np.ndarray) -> np.ndarray:
        dz = self.params.deadzone
        n = float(np.linalg.norm(v))
        if n <= dz:
            return np.zeros(self.k)
        v = v * ((min(n, 1.0) - dz) / (1.0 - dz)) / n     # radial deadzone, rescaled
        return np.clip(v, -1.0, 1.0)
