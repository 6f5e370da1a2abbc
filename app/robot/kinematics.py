"""Pinocchio kinematics built from the same MJCF file MuJoCo loads (one source of truth).

Only the joints on the chain from the world to the end-effector site are
controlled ("arm joints"); any other joint of a user's model is locked at its
reference value. Arm joint order is the MuJoCo qpos order.
"""
from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pinocchio as pin


def arm_joint_ids(model: mujoco.MjModel, site_id: int) -> list[int]:
    """MuJoCo ids of the hinge/slide joints between the world and the site's body, root first."""
    ids = []
    body = int(model.site_bodyid[site_id])
    while body > 0:
        start, num = int(model.body_jntadr[body]), int(model.body_jntnum[body])
        for j in range(start + num - 1, start - 1, -1):
            ids.append(j)
        body = int(model.body_parentid[body])
    ids.reverse()
    bad = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in ids
           if int(model.jnt_type[j]) not in (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))]
    if bad:
        raise ValueError(f"the chain to the end-effector site has non-hinge/slide joints {bad}; "
                         "expected a fixed-base serial arm")
    if not ids:
        raise ValueError("the end-effector site is not on a moving body (no joints on its chain)")
    return sorted(ids, key=lambda j: int(model.jnt_qposadr[j]))


class Kinematics:
    """FK and Jacobian of the end-effector site, in the world (robot base) frame."""

    def __init__(self, mjcf_path: str | Path, ee_site: str, mj_model: mujoco.MjModel | None = None):
        self.mjcf_path = Path(mjcf_path)
        mj = mj_model if mj_model is not None else mujoco.MjModel.from_xml_path(str(mjcf_path))
        site = mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_SITE, ee_site)
        if site < 0:
            raise ValueError(f"{mjcf_path}: no site named {ee_site!r}")
        jids = arm_joint_ids(mj, site)
        self.joint_names = [mujoco.mj_id2name(mj, mujoco.mjtObj.mjOBJ_JOINT, j) for j in jids]
        if any(not n for n in self.joint_names):
            raise ValueError(f"{mjcf_path}: every arm joint needs a name (Pinocchio matches joints by name)")
        full = pin.buildModelFromMJCF(str(mjcf_path))
        # Lock everything that is not an arm joint at MuJoCo's reference configuration.
        lock = [i for i in range(1, full.njoints) if full.names[i] not in self.joint_names]
        if lock:
            q_ref = pin.neutral(full)
            full = pin.buildReducedModel(full, lock, q_ref)
        missing = [n for n in self.joint_names if not full.existJointName(n)]
        if missing:
            raise ValueError(f"{mjcf_path}: Pinocchio did not build joints {missing}")
        self.model = full
        self.data = self.model.createData()
        if self.model.nq != len(jids) or self.model.nv != len(jids):
            raise ValueError(f"{mjcf_path}: Pinocchio arm model has nq={self.model.nq}, nv={self.model.nv}; "
                             f"expected {len(jids)} one-DOF joints")
        # pin index of each arm joint, in MuJoCo order
        self._iq = np.array([self.model.joints[self.model.getJointId(n)].idx_q for n in self.joint_names])
        if not self.model.existFrame(ee_site):
            raise ValueError(f"{mjcf_path}: Pinocchio has no frame {ee_site!r} (sites become frames)")
        self.frame_id = self.model.getFrameId(ee_site)
        self.n = len(jids)
        self.limited = np.array([bool(mj.jnt_limited[j]) for j in jids])
        self.lower = np.where(self.limited, [mj.jnt_range[j][0] for j in jids], -np.inf)
        self.upper = np.where(self.limited, [mj.jnt_range[j][1] for j in jids], np.inf)
        self.mj_joint_ids = jids

    def _pin_q(self, q) -> np.ndarray:
        qp = np.empty(self.n)
        qp[self._iq] = q
        return qp

    def fk(self, q) -> tuple[np.ndarray, np.ndarray]:
        """Site position (3,) and rotation (3, 3) for arm joints q (MuJoCo order)."""
        pin.framesForwardKinematics(self.model, self.data, self._pin_q(q))
        M = self.data.oMf[self.frame_id]
        return M.translation.copy(), M.rotation.copy()

    def jacobian(self, q) -> np.ndarray:
        """(6, n) Jacobian [linear; angular] of the site, world-aligned axes, columns in MuJoCo order."""
        J = pin.computeFrameJacobian(self.model, self.data, self._pin_q(q), self.frame_id,
                                     pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        return J[:, self._iq]

    def fk_and_jacobian(self, q):
        qp = self._pin_q(q)
        pin.computeJointJacobians(self.model, self.data, qp)
        pin.updateFramePlacements(self.model, self.data)
        M = self.data.oMf[self.frame_id]
        J = pin.getFrameJacobian(self.model, self.data, self.frame_id, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        return M.translation.copy(), M.rotation.copy(), J[:, self._iq]
