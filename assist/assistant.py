"""One tick of the method: window push, KPCA, pre-image, confidence, blend (eq. 15)."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from .config import AssistConfig
from .confidence import c1_from, c2_from, motion_angle, residual_sum
from .kernels import Kernel
from .kpca import MovingWindowKPCA
from .checks import as_state
from .preimage import choose_components, fit_preimage

NAN = float("nan")


@dataclass(frozen=True)
class StepResult:
    """What one tick produced. Confidences are in [0, 1] and never NaN."""

    target: np.ndarray       # blended target s_R (eq. 15)
    projection: np.ndarray   # Gamma(P s_user); s_user itself while there is no model
    c1: float
    c2: float
    c3: float
    confidence: float        # the c actually used for the blend
    diagnostics: dict[str, float] = field(default_factory=dict)


class _Window:
    """Ring buffer of (state, commanded step) pairs, with the optional distance spacing."""

    def __init__(self, size: int, dim: int, spacing: float):
        self.size, self.dim, self.spacing = size, dim, spacing
        self.reset()

    def reset(self) -> None:
        self.s = np.zeros((self.size, self.dim))
        self.du = np.zeros((self.size, self.dim))
        self.n, self.head = 0, 0

    def accepts(self, s: np.ndarray) -> bool:
        if self.n == 0 or self.spacing <= 0:
            return True
        last = self.s[(self.head - 1) % self.size]
        return bool(np.linalg.norm(s - last) >= self.spacing)

    def push(self, s: np.ndarray, s_user: np.ndarray) -> None:
        self.s[self.head], self.du[self.head] = s, s_user - s
        self.head = (self.head + 1) % self.size
        self.n = min(self.n + 1, self.size)

    @property
    def full(self) -> bool:
        return self.n == self.size

    def order(self) -> np.ndarray:
        return np.arange(self.n) if self.n < self.size else (self.head + np.arange(self.size)) % self.size

    def deltas(self) -> tuple[np.ndarray, np.ndarray]:
        """delta_u (eq. 16) and delta_s (eq. 17) of the window, oldest to newest."""
        idx = self.order()
        du = self.du[idx].mean(0)
        ds = (self.s[idx[-1]] - self.s[idx[0]]) / max(self.n - 1, 1)
        return du, ds

    def recent_direction(self, min_motion: float) -> np.ndarray:
        """Direction of the recent motion: newest entry minus the one M/10 entries back.

        delta_s spans the whole window, which on a curve is the chord, not the heading.
        Falls back to delta_s when the robot has barely moved lately.
        """
        idx = self.order()
        k = min(max(1, self.size // 10), self.n - 1)
        d = self.s[idx[-1]] - self.s[idx[-1 - k]] if k > 0 else np.zeros(self.dim)
        return d if np.linalg.norm(d) > min_motion * k else self.deltas()[1]


def _blend(s_user, projection, c, normal_only, direction):
    """s_R = s_user + c (Gamma - s_user), optionally only the part normal to `direction`."""
    corr = projection - s_user
    if normal_only:
        n = np.linalg.norm(direction)
        if n > 0:
            t = direction / n
            corr = corr - (corr @ t) * t
    return s_user + c * corr


class ConstraintAssistant:
    """The paper's assistant: infer the constraint from the window, blend toward it."""

    def __init__(self, cfg: AssistConfig, dim: int):
        if isinstance(dim, bool) or not isinstance(dim, (int, np.integer)) or dim < 1:
            raise ValueError(f"dim: expected an integer >= 1, got {dim!r}")
        self.cfg, self.dim = cfg, int(dim)
        kernel = Kernel(cfg.kernel, cfg.degree, cfg.gamma, cfg.coef0)
        self.kpca = MovingWindowKPCA(kernel, self.dim, cfg.window, cfg.n_track, route=cfg.route,
                                     normalize=cfg.normalize, renorm_tol=cfg.renorm_tol)
        self.window = _Window(cfg.window, self.dim, cfg.spacing_m)
        self._n_eig = cfg.n_track

    def reset(self) -> None:
        self.kpca.reset()
        self.window.reset()

    def step(self, state, user_next_state) -> StepResult:
        s = as_state(state, "state", self.dim)
        su = as_state(user_next_state, "user_next_state", self.dim)
        pushed = self.window.accepts(s)
        if pushed:
            self.window.push(s, su)
            self.kpca.push(s)
        diag = self._empty_diagnostics(pushed)
        if not self.window.full:
            return StepResult(su.copy(), su.copy(), 0.0, 0.0, 0.0, 0.0, diag)

        cfg, k = self.cfg, self.kpca
        Zw = k.window_scores()
        Yw = k.normalised(k.states)
        if cfg.components == "auto":
            D, _ = choose_components(Zw, Yw, cfg.ridge, cfg.auto_smooth)
        else:
            D = min(int(cfg.components), Zw.shape[1])
        if D == 0:  # degenerate window (all states equal): nothing to infer
            return StepResult(su.copy(), su.copy(), 0.0, 0.0, 0.0, 0.0, diag)
        gamma = fit_preimage(Zw[:, :D], Yw, cfg.ridge)
        d_t = k.scale * residual_sum(Yw, gamma(Zw[:, :D]))
        proj = k.center + k.scale * gamma(k.scores(su[None], D))[0]
        du, ds = self.window.deltas()
        theta = motion_angle(du, ds, cfg.min_motion)
        c1 = c1_from(d_t, cfg.gamma1)
        c2 = c2_from(theta, cfg.gamma2)
        c3 = c1 * c2
        c = {"none": 0.0, "c1": c1, "c3": c3, "fixed": cfg.fixed_confidence}[cfg.confidence]
        spread = k.window_spread()
        moving = bool(np.linalg.norm(ds) > cfg.min_motion)
        if not (moving and spread >= cfg.min_scale and np.all(np.isfinite(proj))):
            c = 0.0
        if not np.all(np.isfinite(proj)):
            proj = su.copy()
        c = float(min(max(c, 0.0), cfg.max_confidence))
        heading = self.window.recent_direction(cfg.min_motion) if cfg.normal_only else ds
        target = _blend(su, proj, c, cfg.normal_only, heading)
        eig = k.eigenvalues
        for i in range(self._n_eig):
            diag[f"eig_{i}"] = float(eig[i]) if i < len(eig) else NAN
        diag.update(d_t=d_t, theta=theta, n_components=float(D), spread=spread,
                    moving=float(moving), kpca_residual=float(k.stats["residual"]))
        return StepResult(target, proj, c1, c2, c3, c, diag)

    def _empty_diagnostics(self, pushed: bool) -> dict[str, float]:
        d = {"d_t": NAN, "theta": NAN, "n_components": 0.0,
             "window_fill": self.window.n / self.window.size, "pushed": float(pushed),
             "spread": NAN, "moving": 0.0, "kpca_residual": NAN,
             "kpca_resolves": float(self.kpca.stats["resolves"])}
        d.update({f"eig_{i}": NAN for i in range(self._n_eig)})
        return d


class OracleAssistant:
    """The same blend toward the true path: project(s) -> (closest_point, unit_tangent).

    confidence "fixed" applies fixed_confidence from the first tick; "c1"/"c3" use the
    same formulas with Gamma replaced by the true projection (c = 0 until the window is
    full); "none" never assists. max_confidence caps c; normal_only removes the part of
    the correction along the path tangent.
    """

    def __init__(self, project: Callable, cfg: AssistConfig, dim: int):
        if not callable(project):
            raise ValueError("project: expected a callable s -> (closest_point, unit_tangent)")
        if isinstance(dim, bool) or not isinstance(dim, (int, np.integer)) or dim < 1:
            raise ValueError(f"dim: expected an integer >= 1, got {dim!r}")
        self.project, self.cfg, self.dim = project, cfg, int(dim)
        self.window = _Window(cfg.window, self.dim, cfg.spacing_m)
        self._dist = np.zeros(cfg.window)

    def reset(self) -> None:
        self.window.reset()
        self._dist[:] = 0.0

    def step(self, state, user_next_state) -> StepResult:
        s = as_state(state, "state", self.dim)
        su = as_state(user_next_state, "user_next_state", self.dim)
        cfg = self.cfg
        point, tangent = self.project(su)
        point = as_state(point, "project(...)[0]", self.dim)
        tangent = as_state(tangent, "project(...)[1]", self.dim)
        pushed = self.window.accepts(s)
        if pushed and cfg.confidence in ("c1", "c3"):
            dist = float(np.linalg.norm(s - as_state(self.project(s)[0], "project(...)[0]", self.dim)))
            self._dist[self.window.head] = dist
        if pushed:
            self.window.push(s, su)
        c1 = c2 = c3 = 0.0
        d_t = theta = NAN
        if self.window.full:
            d_t = float(self._dist.sum())
            du, ds = self.window.deltas()
            theta = motion_angle(du, ds, cfg.min_motion)
            c1, c2 = c1_from(d_t, cfg.gamma1), c2_from(theta, cfg.gamma2)
            c3 = c1 * c2
        c = {"none": 0.0, "c1": c1, "c3": c3, "fixed": cfg.fixed_confidence}[cfg.confidence]
        c = float(min(max(c, 0.0), cfg.max_confidence))
        target = _blend(su, point, c, cfg.normal_only, tangent)
        diag = {"d_t": d_t, "theta": theta, "n_components": 0.0,
                "window_fill": self.window.n / self.window.size, "pushed": float(pushed)}
        return StepResult(target, point, c1, c2, c3, c, diag)
