"""Differential IK: accuracy across the task plane, robustness on 10,000 random targets."""
import math

import numpy as np
import pytest

from app.robot import IKConfig, Robot
from study.tasks import PLANAR_FRAME, TASKS

DT = 1 / 60


@pytest.fixture(scope="module")
def robot():
    return Robot.default()


def plane_grid():
    """Task-plane points covering every planar task's extent and a margin, row by row
    in a serpentine so each move is short."""
    xs = np.linspace(-0.27, 0.27, 7)
    ys = np.linspace(-0.16, 0.15, 5)
    return [np.array([x, y]) for i, y in enumerate(ys) for x in (xs if i % 2 == 0 else xs[::-1])]


def test_every_task_path_is_inside_the_reachable_workspace(robot):
    for task in TASKS.values():
        for s in task.polyline[::10]:
            w = task.to_world(s)
            clamped, was = robot.ik.clamp_target(w)
            assert not was, f"{task.name}: {s} is outside the IK workspace"


def test_tracking_error_after_settling_is_under_1mm_across_the_task_plane(robot):
    """With physics: move from point to point on the plane, settle 1.5 s, measure the cup."""
    robot.reset()
    worst = 0.0
    for s in plane_grid():
        goal = PLANAR_FRAME.to_world(s)
        robot.set_target_world(goal)
        for _ in range(90):          # 1.5 s
            robot.step_control(DT)
        err = np.linalg.norm(robot.ee_world() - goal)
        tilt = math.acos(min(1.0, -robot.ee_rotation()[2, 2]))
        worst = max(worst, err)
        assert tilt < 1e-3, f"cup tilted {tilt} rad at {s}"
    assert worst < 1e-3


def test_kinematic_convergence_is_exact_inside_the_workspace(robot):
    ik = robot.ik
    q = robot.q_home.copy()
    for s in plane_grid():
        goal = PLANAR_FRAME.to_world(s)
        for _ in range(90):
            q, info = ik.step(q, goal, DT)
        assert info.error_m < 1e-6 and info.rot_error_rad < 1e-6 and not info.clamped


def test_10000_random_targets_never_nan_never_past_limits(robot):
    """Pinocchio only (no physics). Targets in a box far larger than the arm's reach,
    under the table and through the base; one IK step per target from the last q."""
    ik, kin = robot.ik, robot.kin
    rng = np.random.default_rng(42)
    targets = rng.uniform([-1.5, -1.5, -0.6], [1.5, 1.5, 1.9], size=(10_000, 3))
    targets[::7] = PLANAR_FRAME.to_world(rng.uniform(-0.3, 0.3, 2))      # some reachable ones
    targets[3::11] = [0.0, -0.0246, 1.4]                                   # straight up: singular
    q = robot.q_home.copy()
    caps = ik.speed_caps * DT
    lo, hi = kin.lower[kin.limited], kin.upper[kin.limited]
    clamped = 0
    for p in targets:
        q_new, info = ik.step(q, p, DT)
        assert np.all(np.isfinite(q_new))
        assert np.all(np.abs(q_new - q) <= caps + 1e-12)            # never jumps
        ql = q_new[kin.limited]
        assert np.all(ql >= lo) and np.all(ql <= hi)
        clamped += info.clamped
        q = q_new
    assert clamped > 5000        # most of the box is out of reach, and it said so
    # continuous joints did not wind up
    cont = ~kin.limited
    assert np.all(np.abs(q[cont] - robot.q_home[cont]) < 2 * math.pi)


def test_unreachable_targets_are_clamped_and_the_arm_settles_at_the_edge(robot):
    """Too far, too low, through the base: the target is moved to the nearest reachable
    point, and the arm gets there exactly with the cup upright."""
    ik = robot.ik
    for target in ([1.5, 0.0, 0.2], [0.3, -1.2, 0.5], [0.4, 0.0, -0.5], [0.0, 0.0, 0.1]):
        q = robot.q_home.copy()
        for _ in range(600):
            q, info = ik.step(q, target, DT)
        goal, was = ik.clamp_target(target)
        assert was and info.clamped
        assert goal[2] >= ik.cfg.min_height_m
        p, _ = robot.kin.fk(q)
        assert np.linalg.norm(p - goal) < 1e-6 and info.rot_error_rad < 1e-6
        q2, _ = ik.step(q, target, DT)
        assert np.linalg.norm(q2 - q) < 1e-9              # settled, no dithering


def test_targets_beyond_the_joint_limits_settle_without_flipping(robot):
    """Above the shoulder the cup cannot stay upright within joint 6's range: the arm
    holds joint 6 at its limit and comes to rest, no flip and no oscillation."""
    ik = robot.ik
    for target in ([0.0, 0.0, 1.5], [0.2, 0.2, 0.9]):
        q = robot.q_home.copy()
        for _ in range(600):
            q, info = ik.step(q, target, DT)
        assert 5 in info.limited
        steps = []
        for _ in range(60):
            q2, _ = ik.step(q, target, DT)
            steps.append(np.abs(q2 - q).max())
            q = q2
        assert max(steps) < 1e-3


def test_near_singular_targets_stay_bounded(robot):
    """Straight up (all joints aligned) and at full stretch: damping keeps the step small."""
    ik = robot.ik
    q = np.zeros(7)                                     # the zero pose is singular
    for _ in range(200):
        q_new, info = ik.step(q, [0.0, -0.0246, 1.36], DT)
        assert np.all(np.abs(q_new - q) <= ik.speed_caps * DT + 1e-12)
        q = q_new
    assert info.sigma_min < ik.cfg.sigma_min


def test_joint_limits_hold_when_the_target_pulls_past_them():
    """A strict limit on joint 4 with a target that needs more bend: joint stays at the limit."""
    import dataclasses
    robot = Robot.default()
    ik = robot.ik
    ik.lo = ik.lo.copy(); ik.hi = ik.hi.copy()
    ik.hi[3] = robot.q_home[3] + 0.05               # joint 4 may barely bend further
    q = robot.q_home.copy()
    target = PLANAR_FRAME.to_world([0.0, -0.16])    # toward the base: needs more elbow bend
    hit = False
    for _ in range(300):
        q, info = ik.step(q, target, DT)
        assert q[3] <= ik.hi[3] + 1e-12
        hit |= 3 in info.limited
    assert hit and q[3] == pytest.approx(ik.hi[3], abs=1e-6)


def test_speed_caps_follow_the_config(robot):
    cfg = IKConfig(max_joint_speed=(0.2,) * 7)
    r = Robot.default(ik_config=cfg)
    q = r.q_home.copy()
    q2, _ = r.ik.step(q, PLANAR_FRAME.to_world([0.25, 0.1]), DT)
    assert np.abs(q2 - q).max() == pytest.approx(0.2 * DT, rel=1e-9)


def test_nan_target_is_refused(robot):
    with pytest.raises(ValueError, match="finite xyz"):
        robot.ik.step(robot.q_home, [np.nan, 0, 0], DT)


def test_a_start_inside_the_limit_margin_moves_back_smoothly(robot):
    """Starting at the hard limit (inside the margin): no jump, it walks back in."""
    ik = robot.ik
    q = robot.q_home.copy()
    q[5] = robot.kin.upper[5]                       # joint 6 exactly at its limit
    q2, _ = ik.step(q, robot.kin.fk(q)[0], DT)
    assert abs(q2[5] - q[5]) <= ik.speed_caps[5] * DT + 1e-12
    for _ in range(120):
        q2, _ = ik.step(q2, PLANAR_FRAME.to_world([0.0, 0.0]), DT)
    assert q2[5] <= ik.hi[5] + 1e-12
