"""Differential IK: track a position target with a fixed end-effector orientation.

One step (`DiffIK.step`), from joint positions q:
- clamp the target to the reachable workspace (wrist within reach of the
  shoulder, above the table, off the base column) and the per-step Cartesian error to `max_error_m`;
- weighted error e = [p* - p; w_rot * log3(R* R^T)];
- damped least squares dq = J^T (J J^T + lambda^2 I)^-1 e, with lambda growing
  only as the smallest singular value drops below `sigma_min` (so far from
  singularities it is an exact pseudo-inverse; near them it stays bounded);
- null-space posture: (I - J# J) pulls q toward the rest (elbow-up) posture;
- joint limits by clamping: a joint that would pass its limit (minus a margin)
  is fixed there and the step is re-solved without it;
- joint speed caps: the whole step is scaled so no joint exceeds its cap.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from .kinematics import Kinematics


@dataclass(frozen=True)
class IKConfig:
    gain: float = 1.0                 # fraction of the (clamped) error removed per step
    rot_weight_m: float = 0.3         # metres of position error worth one radian of tilt
    damping: float = 0.05             # lambda at a singularity
    sigma_min: float = 0.08           # singular value below which damping fades in
    sigma_null: float = 0.01          # below this a direction fades out of the null-space projector
    max_error_m: float = 0.05         # per-step position error clamp
    posture_gain: float = 2.0         # 1/s, null-space pull toward the rest posture
    limit_margin: float = 0.03        # rad kept clear of each joint limit
    max_joint_speed: tuple = (1.39, 1.39, 1.39, 1.39, 1.22, 1.22, 1.22)   # rad/s, Gen3 spec
    reach_fraction: float = 0.95      # of the shoulder-to-wrist chain's straight length
    min_radius_m: float = 0.18        # keep the target off the base column
    min_height_m: float = 0.01        # ee site above the table top (z = 0)
    iterations: int = 2               # DLS iterations per control step


@dataclass
class IKInfo:
    error_m: float = 0.0              # position error after the step (to the unclamped target)
    rot_error_rad: float = 0.0
    clamped: bool = False             # target was outside the workspace
    sigma_min: float = 0.0            # smallest singular value seen
    limited: list = field(default_factory=list)   # indices of joints held at a limit


class DiffIK:
    def __init__(self, kin: Kinematics, q_rest, R_target, config: IKConfig | None = None):
        self.kin = kin
        self.cfg = config or IKConfig()
        self.q_rest = np.asarray(q_rest, float).copy()
        self.R_target = np.asarray(R_target, float).copy()
        n = kin.n
        caps = np.asarray(self.cfg.max_joint_speed, float)
        self.speed_caps = np.resize(caps, n) if caps.size != n else caps
        self.lo = np.where(kin.limited, kin.lower + self.cfg.limit_margin, -np.inf)
        self.hi = np.where(kin.limited, kin.upper - self.cfg.limit_margin, np.inf)
        self._set_workspace()

    def _anchors(self, q):
        m, d = self.kin.model, self.kin.data
        pin.framesForwardKinematics(m, d, self.kin._pin_q(q))
        M = d.oMf[self.kin.frame_id]
        return [d.oMi[m.getJointId(n)].translation.copy() for n in self.kin.joint_names], M

    def _set_workspace(self) -> None:
        """Workspace of the wrist point: the most proximal joint anchor that is rigid with the
        end effector once its pose is fixed (the last anchor, or the one before it when it
        lies on the last joint's axis, as on the Gen3). Its reach about the shoulder (the
        second joint's anchor) is the straight length of the chain between them."""
        anchors, M = self._anchors(self.q_rest)
        wrist_i = len(anchors) - 1
        if len(anchors) >= 3:
            q2 = self.q_rest.copy()
            q2[-1] += 0.7
            anchors2, M2 = self._anchors(q2)
            a = M.rotation.T @ (anchors[-2] - M.translation)
            b = M2.rotation.T @ (anchors2[-2] - M2.translation)
            if np.linalg.norm(a - b) < 1e-9:
                wrist_i = len(anchors) - 2
        self.shoulder = anchors[1] if len(anchors) > 1 else anchors[0]
        self.wrist_offset = M.rotation.T @ (anchors[wrist_i] - M.translation)    # in the ee frame
        chain = anchors[1:wrist_i + 1] if len(anchors) > 1 else anchors
        length = float(sum(np.linalg.norm(b - a) for a, b in zip(chain, chain[1:])))
        self.reach = self.cfg.reach_fraction * length

    def clamp_target(self, p) -> tuple[np.ndarray, bool]:
        """Nearest reachable target (with the orientation held), and whether p was outside."""
        p = np.asarray(p, float)
        out = p.copy()
        out[2] = max(out[2], self.cfg.min_height_m)
        horiz = np.hypot(out[0], out[1])
        if horiz < self.cfg.min_radius_m:
            direction = np.array([1.0, 0.0]) if horiz < 1e-9 else out[:2] / horiz
            out[:2] = direction * self.cfg.min_radius_m
        off = self.R_target @ self.wrist_offset
        r = out + off - self.shoulder
        dist = float(np.linalg.norm(r))
        if dist > self.reach:
            out = self.shoulder + r * (self.reach / dist) - off
            out[2] = max(out[2], self.cfg.min_height_m)
        return out, bool(np.linalg.norm(out - p) > 1e-12)

    def step(self, q, p_target, dt: float) -> tuple[np.ndarray, IKInfo]:
        """New joint positions after one control period dt toward p_target (world xyz)."""
        cfg = self.cfg
        q = np.asarray(q, float).copy()
        p_target = np.asarray(p_target, float)
        info = IKInfo(sigma_min=np.inf)
        if p_target.shape != (3,) or not np.all(np.isfinite(p_target)):
            raise ValueError(f"IK target must be a finite xyz, got {p_target.tolist()}")
        goal, info.clamped = self.clamp_target(p_target)
        budget = self.speed_caps * dt          # joint travel left in this period
        n_it = max(1, int(cfg.iterations))
        for _ in range(n_it):
            p, R, J = self.kin.fk_and_jacobian(q)
            e = np.empty(6)
            dp = goal - p
            norm = float(np.linalg.norm(dp))
            if norm > cfg.max_error_m:
                dp *= cfg.max_error_m / norm
            e[:3] = dp
            e[3:] = cfg.rot_weight_m * pin.log3(self.R_target @ R.T)
            Jw = J.copy()
            Jw[3:] *= cfg.rot_weight_m
            dq, smin, fixed = self._solve(q, Jw, cfg.gain * e, dt / n_it, budget)
            info.sigma_min = min(info.sigma_min, smin)
            info.limited = sorted(set(info.limited) | set(fixed))
            budget = np.maximum(budget - np.abs(dq), 0.0)
            q = q + dq
        q = np.clip(q, self.kin.lower, self.kin.upper)   # hard limits; guards float drift only
        p, R = self.kin.fk(q)
        info.error_m = float(np.linalg.norm(p_target - p))
        info.rot_error_rad = float(np.linalg.norm(pin.log3(self.R_target @ R.T)))
        return q, info

    def _solve(self, q, J, e, dt, budget):
        n = q.size
        free = np.ones(n, bool)
        dq = np.zeros(n)
        fixed_step = np.zeros(n)
        smin = np.inf
        posture = self.q_rest - q
        # continuous joints: pull the short way round
        posture = np.where(self.kin.limited, posture, (posture + np.pi) % (2 * np.pi) - np.pi)
        for _ in range(n):                      # each pass fixes at least one more joint
            Jf = J[:, free]
            U, S, Vt = np.linalg.svd(Jf, full_matrices=False)
            smin = min(smin, float(S[-1]) if S.size else 0.0)
            lam2 = 0.0
            if S.size and S[-1] < self.cfg.sigma_min:
                lam2 = (1.0 - (S[-1] / self.cfg.sigma_min) ** 2) * self.cfg.damping ** 2
            inv = S / (S * S + lam2 + 1e-12)
            Jpinv = (Vt.T * inv) @ U.T
            r = e - J[:, ~free] @ fixed_step[~free]
            dq_f = Jpinv @ r
            # Null-space projector: exact (not the damped one) away from singularities, so the
            # posture pull never moves the end effector; near one, a direction fades out of the
            # row space smoothly instead of switching, which would make the arm jerk.
            w = np.minimum(1.0, (S / self.cfg.sigma_null) ** 2) if S.size else S
            null = np.eye(Jf.shape[1]) - (Vt.T * w) @ Vt
            dq_f += null @ (self.cfg.posture_gain * dt * posture[free])
            dq[:] = fixed_step
            dq[free] = dq_f
            # joint limits: fix the worst offender at its limit and re-solve
            lo, hi = self.lo - q, self.hi - q
            over = free & ((dq < lo - 1e-12) | (dq > hi + 1e-12))
            if not over.any():
                break
            viol = np.where(over, np.maximum(lo - dq, dq - hi), -np.inf)
            j = int(np.argmax(viol))
            fixed_step[j] = np.clip(dq[j], min(lo[j], 0.0), max(hi[j], 0.0))
            free[j] = False
            if not free.any():
                dq[:] = fixed_step
                break
        # speed caps: scale the whole step, keeping its direction
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(np.abs(dq) > 1e-15, budget / np.abs(dq), np.inf)
        scale = min(1.0, float(np.min(ratio)))
        dq *= scale
        # a joint already past a limit (from outside) may only move back in
        dq = np.clip(dq, np.minimum(self.lo - q, 0.0), np.maximum(self.hi - q, 0.0))
        return dq, smin, list(np.flatnonzero(~free))
