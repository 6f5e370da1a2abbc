"""The simulated arm: MuJoCo physics at its own fixed step, driven at the control rate.

Each control period, the differential IK (Pinocchio) moves the commanded joint
positions q_cmd toward the end-effector target; MuJoCo then integrates the
physics over the period with the position servos tracking q_cmd, linearly
interpolated over the substeps, with q_cmd's rate as velocity feed-forward.
IK runs on q_cmd (not on the measured joints) so servo lag never feeds back
into the IK; the measured end effector (`ee_world`) is what the study uses.
A model without position servos on its arm joints is driven kinematically.
Everything is deterministic: no noise, fixed step, same inputs -> same states.
"""
from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np

from .ik import DiffIK, IKConfig, IKInfo
from .kinematics import Kinematics

DEFAULT_MJCF = Path(__file__).with_name("kinova_gen3.xml")
DEFAULT_EE_SITE = "ee"
# Cup upright: tool axis (site z) straight down, fingers fore-aft.
UPRIGHT = np.diag([-1.0, 1.0, -1.0])


def _servo_actuators(model: mujoco.MjModel, joint_ids):
    """Map arm joint -> (position actuator id or -1, velocity actuator id or -1)."""
    pos = {j: -1 for j in joint_ids}
    vel = {j: -1 for j in joint_ids}
    for a in range(model.nu):
        if int(model.actuator_trntype[a]) != int(mujoco.mjtTrn.mjTRN_JOINT):
            continue
        j = int(model.actuator_trnid[a][0])
        if j not in pos:
            continue
        affine = int(model.actuator_biastype[a]) == int(mujoco.mjtBias.mjBIAS_AFFINE)
        kp, b1, b2 = model.actuator_gainprm[a][0], model.actuator_biasprm[a][1], model.actuator_biasprm[a][2]
        if affine and kp > 0 and abs(b1 + kp) < 1e-9 * max(1.0, kp):
            pos[j] = a
        elif affine and kp > 0 and b1 == 0 and abs(b2 + kp) < 1e-9 * max(1.0, kp):
            vel[j] = a
    return pos, vel


class Robot:
    def __init__(self, mjcf_path: str | Path, ee_site: str, home_key: str = "home",
                 orientation=None, ik_config: IKConfig | None = None):
        path = Path(mjcf_path)
        if not path.is_file():
            raise FileNotFoundError(f"robot model {path}: no such file (expected an MJCF .xml)")
        try:
            self.model = mujoco.MjModel.from_xml_path(str(path))
        except Exception as exc:      # mujoco raises ValueError with the parser's message
            raise ValueError(f"robot model {path}: MuJoCo could not load it: {exc}") from None
        self.data = mujoco.MjData(self.model)
        self.mjcf_path = path
        self.ee_site = ee_site
        self.kin = Kinematics(path, ee_site, self.model)
        self.site_id = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, ee_site)
        jids = self.kin.mj_joint_ids
        self.joint_names = list(self.kin.joint_names)
        self._qadr = np.array([self.model.jnt_qposadr[j] for j in jids])
        self._dadr = np.array([self.model.jnt_dofadr[j] for j in jids])
        pos, vel = _servo_actuators(self.model, jids)
        self._pos_act = np.array([pos[j] for j in jids])
        self._vel_act = np.array([vel[j] for j in jids])
        self.mode = "servo" if np.all(self._pos_act >= 0) else "kinematic"

        key = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_KEY, home_key)
        self._key = key
        qref = self.model.key_qpos[key] if key >= 0 else self.model.qpos0
        self.q_home = np.clip(np.asarray(qref)[self._qadr], self.kin.lower, self.kin.upper)
        R = self.kin.fk(self.q_home)[1] if orientation is None else np.asarray(orientation, float)
        self.ik = DiffIK(self.kin, self.q_home, R, ik_config)
        self.last_ik = IKInfo()
        self.physics_resets = 0
        self.reset()

    @classmethod
    def default(cls, ik_config: IKConfig | None = None) -> "Robot":
        """The shipped Kinova Gen3 with a cup, held upright."""
        return cls(DEFAULT_MJCF, DEFAULT_EE_SITE, orientation=UPRIGHT, ik_config=ik_config)

    # -- state ----------------------------------------------------------------
    def reset(self, q=None) -> None:
        """Rest at joint positions q (default: the home posture), zero velocity."""
        q = self.q_home if q is None else np.asarray(q, float)
        if q.shape != (self.kin.n,) or not np.all(np.isfinite(q)):
            raise ValueError(f"reset: q must be {self.kin.n} finite joint positions, got {np.asarray(q).tolist()}")
        if self._key >= 0:
            mujoco.mj_resetDataKeyframe(self.model, self.data, self._key)
        else:
            mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[self._qadr] = q
        self.data.qvel[:] = 0.0
        self.q_cmd = q.copy()
        self._apply_ctrl(q, np.zeros_like(q))
        mujoco.mj_forward(self.model, self.data)
        self.target = self.ee_world()
        self._ctrl_time = 0.0
        self._steps = 0

    def solve_ik(self, xyz, q0=None, tol_m: float = 1e-7, max_iter: int = 400):
        """Joint positions reaching xyz (orientation held), from q0 (default home), kinematic only."""
        q = self.q_home.copy() if q0 is None else np.asarray(q0, float).copy()
        info = IKInfo()
        for _ in range(max_iter):
            q, info = self.ik.step(q, xyz, dt=0.05)
            if info.error_m < tol_m and info.rot_error_rad < tol_m:
                break
        return q, info

    def reset_to(self, task) -> IKInfo:
        """Rest with the end effector at the task's start (IK solved from home)."""
        q, info = self.solve_ik(task.to_world(task.start))
        self.reset(q)
        return info

    def ee_world(self) -> np.ndarray:
        return self.data.site_xpos[self.site_id].copy()

    def ee_rotation(self) -> np.ndarray:
        return self.data.site_xmat[self.site_id].reshape(3, 3).copy()

    def joint_positions(self) -> np.ndarray:
        return self.data.qpos[self._qadr].copy()

    @property
    def time(self) -> float:
        return float(self.data.time)

    # -- control --------------------------------------------------------------
    def set_target_world(self, xyz) -> None:
        x = np.asarray(xyz, float)
        if x.shape != (3,) or not np.all(np.isfinite(x)):
            raise ValueError(f"set_target_world: expected a finite xyz, got {np.asarray(xyz).tolist()}")
        self.target = x.copy()

    def hold(self) -> None:
        """Stop where the arm is commanded to be: it finishes its servo lag and stays."""
        self.target = self.kin.fk(self.q_cmd)[0]

    def step_control(self, dt: float = 1 / 60) -> IKInfo:
        """One control period: IK toward the target, then dt of physics."""
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"step_control: dt must be a positive number of seconds, got {dt!r}")
        q_new, info = self.ik.step(self.q_cmd, self.target, dt)
        self.last_ik = info
        qd = (q_new - self.q_cmd) / dt
        self._ctrl_time += dt
        n = int(round(self._ctrl_time / self.model.opt.timestep)) - self._steps
        if self.mode == "kinematic":
            self.data.qpos[self._qadr] = q_new
            self.data.qvel[self._dadr] = qd
            self.data.time += n * self.model.opt.timestep
            mujoco.mj_forward(self.model, self.data)
        else:
            q0 = self.q_cmd
            for i in range(1, n + 1):
                self._apply_ctrl(q0 + (q_new - q0) * (i / n), qd)
                mujoco.mj_step(self.model, self.data)
            if not np.all(np.isfinite(self.data.qpos)):
                # Never seen with the shipped model; a user's model might diverge.
                self.physics_resets += 1
                t, ct, steps, target = self.data.time, self._ctrl_time, self._steps, self.target
                self.reset(q_new)
                self.data.time, self._ctrl_time, self._steps, self.target = t, ct, steps, target
        self._steps += n
        self.q_cmd = q_new
        return info

    def _apply_ctrl(self, q, qd) -> None:
        if self.mode != "servo":
            return
        self.data.ctrl[self._pos_act] = q
        has_vel = self._vel_act >= 0
        self.data.ctrl[self._vel_act[has_vel]] = qd[has_vel]

    # -- drawing --------------------------------------------------------------
    def body_poses(self) -> list[tuple[str, np.ndarray, np.ndarray]]:
        """(body name, world position (3,), world quaternion wxyz (4,)) of every body but the world."""
        m, d = self.model, self.data
        return [(mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b) or f"body_{b}",
                 d.xpos[b].copy(), d.xquat[b].copy()) for b in range(1, m.nbody)]
