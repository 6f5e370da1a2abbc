"""The arm model: MJCF contents, FK/Jacobian parity between Pinocchio and MuJoCo, the sim."""
import math

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from app.robot import DEFAULT_MJCF, Kinematics, Robot
from study.tasks import PLANAR_FRAME, get_task

DEG = math.pi / 180


@pytest.fixture(scope="module")
def robot():
    return Robot.default()


def random_q(kin, rng, n):
    lo = np.where(kin.limited, kin.lower, -math.pi)
    hi = np.where(kin.limited, kin.upper, math.pi)
    return rng.uniform(lo, hi, size=(n, kin.n))


def test_mjcf_has_the_published_gen3_kinematics(robot):
    m = robot.model
    names = [f"joint_{i}" for i in range(1, 8)]
    assert robot.joint_names == names
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)          # zero pose: arm straight up
    anchors = {n: d.xanchor[m.joint(n).id] for n in names}
    axes = {n: d.xaxis[m.joint(n).id] for n in names}
    published = {  # DESIGN.md: Kinova Gen3 user guide
        "joint_1": ((0, 0, 0.15643), (0, 0, -1)), "joint_2": ((0, -0.00537, 0.28481), (0, 1, 0)),
        "joint_3": ((0, -0.0118, 0.4952), (0, 0, -1)), "joint_4": ((0, -0.0182, 0.7056), (0, 1, 0)),
        "joint_5": ((0, -0.0246, 0.9140), (0, 0, -1)), "joint_6": ((0, -0.0246, 1.0199), (0, 1, 0)),
        "joint_7": ((0, -0.0246, 1.1258), (0, 0, -1)),
    }
    for n, (pos, axis) in published.items():
        np.testing.assert_allclose(anchors[n], pos, atol=1e-9, err_msg=n)
        np.testing.assert_allclose(axes[n], axis, atol=1e-12, err_msg=n)
    # flange 0.0615 beyond J7 along the last axis (up at the zero pose)
    np.testing.assert_allclose(d.site_xpos[m.site("flange").id], [0, -0.0246, 1.1258 + 0.0615], atol=1e-9)
    limits = {"joint_2": 128.9, "joint_4": 147.8, "joint_6": 120.3}
    for n in names:
        j = m.joint(n)
        if n in limits:
            assert j.limited[0] and j.range[1] == pytest.approx(limits[n] * DEG, abs=1e-4)
            assert j.range[0] == pytest.approx(-limits[n] * DEG, abs=1e-4)
        else:
            assert not j.limited[0], f"{n} is continuous on the Gen3"
    assert m.opt.timestep == pytest.approx(0.002)
    assert robot.mode == "servo"
    total = sum(m.body_mass)
    assert 8.0 < total < 12.0       # Gen3 ~8.2 kg + gripper and cup


def test_task_board_is_the_planar_task_plane(robot):
    m = robot.model
    g = m.geom("task_board")
    top = g.pos[2] + g.size[2]
    # 2 mm under the plane, so the path drawn on the plane and the cup's bottom show above it
    assert 0.0 < PLANAR_FRAME.origin[2] - top <= 0.003
    np.testing.assert_allclose(m.site("task_origin").pos, PLANAR_FRAME.origin, atol=1e-12)
    # every planar task lies on the board
    for name in ("line", "arc", "semicircle", "line_to_line", "line_to_sine", "practice"):
        w = np.array([PLANAR_FRAME.to_world(p) for p in get_task(name).polyline])
        assert np.all(np.abs(w[:, 0] - g.pos[0]) <= g.size[0]) and np.all(np.abs(w[:, 1]) <= g.size[1])


def test_fk_parity_with_mujoco_on_200_configurations(robot):
    kin, m = robot.kin, robot.model
    d = mujoco.MjData(m)
    site = m.site("ee").id
    worst_p = worst_r = 0.0
    for q in random_q(kin, np.random.default_rng(0), 200):
        d.qpos[robot._qadr] = q
        mujoco.mj_kinematics(m, d)
        p, R = kin.fk(q)
        worst_p = max(worst_p, np.abs(p - d.site_xpos[site]).max())
        worst_r = max(worst_r, np.abs(R - d.site_xmat[site].reshape(3, 3)).max())
    assert worst_p < 1e-9 and worst_r < 1e-9


def test_jacobian_matches_finite_differences_and_mujoco(robot):
    kin, m = robot.kin, robot.model
    d = mujoco.MjData(m)
    site = m.site("ee").id
    h = 1e-6
    for q in random_q(kin, np.random.default_rng(1), 20):
        J = kin.jacobian(q)
        p0, R0 = kin.fk(q)
        fd = np.zeros((6, kin.n))
        for i in range(kin.n):
            dq = np.zeros(kin.n); dq[i] = h
            pp, Rp = kin.fk(q + dq)
            pm, Rm = kin.fk(q - dq)
            fd[:3, i] = (pp - pm) / (2 * h)
            fd[3:, i] = pin.log3(Rp @ Rm.T) / (2 * h)
        assert np.abs(J - fd).max() < 1e-7
        _, _, J2 = kin.fk_and_jacobian(q)
        np.testing.assert_allclose(J2, J, atol=1e-14)
        d.qpos[robot._qadr] = q
        mujoco.mj_forward(m, d)
        jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        mujoco.mj_jacSite(m, d, jp, jr, site)
        assert np.abs(J[:3] - jp[:, robot._dadr]).max() < 1e-9
        assert np.abs(J[3:] - jr[:, robot._dadr]).max() < 1e-9


def test_home_pose_holds_the_cup_upright_over_the_task_origin(robot):
    robot.reset()
    np.testing.assert_allclose(robot.ee_world(), PLANAR_FRAME.origin, atol=1e-4)
    z = robot.ee_rotation()[:, 2]
    assert z @ np.array([0, 0, -1.0]) > math.cos(0.1 * DEG)    # tool axis down = cup upright
    # elbow up: joint 4's anchor is well above the shoulder
    d = robot.data
    assert d.xanchor[robot.model.joint("joint_4").id][2] > d.xanchor[robot.model.joint("joint_2").id][2] + 0.3


def test_reset_to_task_start_and_hold_still(robot):
    task = get_task("line_to_sine")
    info = robot.reset_to(task)
    assert info.error_m < 1e-6
    start = task.to_world(task.start)
    np.testing.assert_allclose(robot.ee_world(), start, atol=1e-6)
    for _ in range(120):                 # 2 s with the target left alone: gravity is compensated
        robot.step_control()
    assert np.linalg.norm(robot.ee_world() - start) < 1e-5
    assert robot.time == pytest.approx(2.0, abs=1e-9)


def test_control_period_runs_the_right_number_of_physics_steps(robot):
    robot.reset()
    for _ in range(60):
        robot.step_control(1 / 60)
    assert robot._steps == 500 and robot.time == pytest.approx(1.0)
    robot.reset()
    for _ in range(7):
        robot.step_control(1 / 30)
    assert robot._steps == round(7 / 30 / 0.002)


def test_tracking_while_moving_along_a_path(robot):
    """At the study's full speed (0.08 m/s) the measured cup lags its target by < 2 mm."""
    task = get_task("semicircle")
    robot.reset_to(task)
    lag = []
    for i in range(int(task.length / 0.08 * 60)):
        robot.set_target_world(task.to_world(task.point_at(0.08 * i / 60)))
        robot.step_control()
        lag.append(np.linalg.norm(robot.ee_world() - robot.target))
    assert max(lag) < 0.002
    assert max(lag) > 1e-5          # it is a physical servo, not a kinematic copy


def test_simulation_is_deterministic():
    a, b = Robot.default(), Robot.default()
    task = get_task("arc")
    out = []
    for r in (a, b):
        r.reset_to(task)
        rng = np.random.default_rng(5)
        for _ in range(90):
            r.set_target_world(r.ee_world() + rng.normal(scale=0.01, size=3))
            r.step_control()
        out.append((r.data.qpos.copy(), r.data.qvel.copy()))
    np.testing.assert_array_equal(out[0][0], out[1][0])
    np.testing.assert_array_equal(out[0][1], out[1][1])


def test_body_poses_for_drawing(robot):
    robot.reset()
    poses = robot.body_poses()
    names = [p[0] for p in poses]
    assert names[0] == "base_link" and "bracelet_link" in names and len(poses) == robot.model.nbody - 1
    for name, pos, quat in poses:
        assert pos.shape == (3,) and quat.shape == (4,)
        assert abs(np.linalg.norm(quat) - 1) < 1e-9
    bracelet = dict((n, (p, q)) for n, p, q in poses)["bracelet_link"]
    R = np.zeros(9); mujoco.mju_quat2Mat(R, bracelet[1])
    np.testing.assert_allclose(R.reshape(3, 3)[:, 2], [0, 0, -1], atol=1e-3)   # wxyz order


def test_bad_targets_and_configs_are_rejected(robot):
    with pytest.raises(ValueError, match="finite xyz"):
        robot.set_target_world([0.4, float("nan"), 0.1])
    with pytest.raises(ValueError, match="finite xyz"):
        robot.set_target_world([0.4, 0.1])
    with pytest.raises(ValueError, match="7 finite joint positions"):
        robot.reset(np.zeros(6))
    with pytest.raises(ValueError, match="dt must be"):
        robot.step_control(0.0)


USER_ARM = """<mujoco model="two_link">
  <worldbody>
    <body name="l1" pos="0 0 0.1">
      <joint name="a" axis="0 0 1"/>
      <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.02"/>
      <body name="l2" pos="0.3 0 0">
        <joint name="b" axis="0 1 0" range="-2 2"/>
        <geom type="capsule" fromto="0 0 0 0.25 0 0" size="0.02"/>
        <body name="l3" pos="0.25 0 0">
          <joint name="c" axis="0 1 0" range="-2 2"/>
          <geom type="capsule" fromto="0 0 0 0 0 -0.1" size="0.02"/>
          <site name="tip" pos="0 0 -0.1"/>
        </body>
      </body>
    </body>
    <body name="loose" pos="1 1 0.1"><freejoint/><geom type="box" size="0.02 0.02 0.02"/></body>
  </worldbody>
</mujoco>"""


def test_a_users_own_mjcf_loads_and_is_driven_kinematically(tmp_path):
    path = tmp_path / "arm.xml"
    path.write_text(USER_ARM)
    r = Robot(path, "tip")
    assert r.mode == "kinematic" and r.joint_names == ["a", "b", "c"]
    m, d = r.model, mujoco.MjData(r.model)
    for q in random_q(r.kin, np.random.default_rng(2), 20):
        d.qpos[r._qadr] = q
        mujoco.mj_kinematics(m, d)
        np.testing.assert_allclose(r.kin.fk(q)[0], d.site_xpos[m.site("tip").id], atol=1e-9)
    r.reset()
    goal = r.ee_world() + np.array([-0.05, 0.05, 0.0])
    r.set_target_world(goal)
    for _ in range(120):
        r.step_control()
    assert np.all(np.isfinite(r.data.qpos))


def test_bad_model_paths_name_the_problem(tmp_path):
    with pytest.raises(FileNotFoundError, match="no such file"):
        Robot(tmp_path / "missing.xml", "ee")
    bad = tmp_path / "bad.xml"
    bad.write_text("<mujoco><worldbody><body></mujoco>")
    with pytest.raises(ValueError, match="bad.xml.*could not load"):
        Robot(bad, "ee")
    with pytest.raises(ValueError, match="no site named 'tool'"):
        Robot(DEFAULT_MJCF, "tool")
    with pytest.raises(ValueError, match="no site named"):
        Kinematics(DEFAULT_MJCF, "nope")
