"""The simulated operator: determinism, stick model, pursuit, switching, complacency."""
import dataclasses

import numpy as np
import pytest

from study.operator import OperatorParams, SimulatedOperator
from study.tasks import get_task

DT = 1 / 60


def point_mass_run(task, op, v_max=0.08, steps=None, assist=None):
    """Closed loop with an ideal robot: s <- s + v_max u dt (optionally bent by `assist`)."""
    s = task.start.copy()
    us, states = [], []
    for i in range(steps or int(task.time_limit_s / DT)):
        u = op.act(i * DT, s)
        step = v_max * u * DT
        s = s + (assist(s, step) if assist else step)
        us.append(u); states.append(s)
        if steps is None and task.done(s):
            break
    return np.array(us), np.array(states)


def test_same_seed_same_commands_different_seed_different():
    task = get_task("semicircle")
    p = OperatorParams.sample(np.random.default_rng(4))
    a, _ = point_mass_run(task, SimulatedOperator(task, p, seed=7), steps=200)
    b, _ = point_mass_run(task, SimulatedOperator(task, p, seed=7), steps=200)
    c, _ = point_mass_run(task, SimulatedOperator(task, p, seed=8), steps=200)
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 1e-3
    op = SimulatedOperator(task, p, seed=7)
    point_mass_run(task, op, steps=50)
    op.reset()
    d, _ = point_mass_run(task, op, steps=200)
    np.testing.assert_array_equal(a, d)


def test_sampled_parameters_are_per_person_and_in_range():
    ps = [OperatorParams.sample(np.random.default_rng(i)) for i in range(50)]
    assert ps[0] == OperatorParams.sample(np.random.default_rng(0))
    delays = [p.reaction_delay_s for p in ps]
    assert min(delays) >= 0.15 and max(delays) <= 0.30 and np.std(delays) > 0.02
    assert all(0.5 <= p.speed <= 0.9 and 0.05 <= p.deadzone <= 0.10 for p in ps)
    assert len({p.lookahead_m for p in ps}) == 50
    assert OperatorParams.from_dict(ps[3].to_dict()) == ps[3]


def test_bad_parameters_are_named():
    with pytest.raises(ValueError, match="deadzone"):
        OperatorParams(deadzone=1.5)
    with pytest.raises(ValueError, match="speed"):
        OperatorParams(speed=-1)
    with pytest.raises(ValueError, match="unknown key.*'lookahead'"):
        OperatorParams.from_dict({"lookahead": 0.1})
    op = SimulatedOperator(get_task("line"))
    with pytest.raises(ValueError, match="measured_state"):
        op.act(0.0, [0.0, float("nan")])


@pytest.mark.parametrize("name", ["line", "arc", "semicircle", "line_to_line", "line_to_sine", "door_arc"])
def test_reaches_the_goal_with_small_deviation(name):
    task = get_task(name)
    for seed in range(3):
        p = OperatorParams.sample(np.random.default_rng(seed), dim=task.dim)
        us, states = point_mass_run(task, SimulatedOperator(task, p, seed=seed))
        assert task.done(states[-1]), f"{name} seed {seed} did not reach the goal"
        dev = [task.deviation(s) for s in states]
        assert np.mean(dev) < 0.03 and np.mean(dev) > 1e-4    # noisy, yet on the path
        assert np.all(np.abs(us) <= 1.0) and us.shape[1] == task.dim


def test_stick_saturates_and_has_a_deadzone():
    task = get_task("line")
    op = SimulatedOperator(task, OperatorParams(deadzone=0.1, noise_std=0.0), seed=0)
    np.testing.assert_array_equal(op._stick(np.array([0.05, 0.05])), [0.0, 0.0])
    np.testing.assert_allclose(op._stick(np.array([3.0, 0.0])), [1.0, 0.0])
    out = op._stick(np.array([0.55, 0.0]))       # rescaled: (0.55 - 0.1) / 0.9
    np.testing.assert_allclose(out, [0.5, 0.0])


def test_reaction_delay_shows_in_the_response():
    """A state jump is acted on only after the reaction delay."""
    task = get_task("line")
    p = OperatorParams(noise_std=0.0, reaction_delay_s=0.25, hand_tau_s=0.01, bias=(0.0, 0.0))
    op = SimulatedOperator(task, p, seed=0)
    s = np.array([0.0, 0.0])
    off = np.array([0.0, 0.06])               # jump off the line (above it)
    before = None
    for i in range(60):
        t = i * DT
        u = op.act(t, s if t < 0.5 else s + off)
        if t < 0.5:
            before = u
        elif t < 0.5 + 0.25 - 1e-9:
            np.testing.assert_allclose(u, before, atol=1e-6)   # still reacting to the old state
        elif t > 0.5 + 0.25 + 0.1:
            assert u[1] < -0.2                                  # now steering back down
            break


def test_speed_preference_sets_the_pace():
    task = get_task("line")
    times = []
    for speed in (0.5, 0.9):
        p = OperatorParams(speed=speed, noise_std=0.0)
        _, states = point_mass_run(task, SimulatedOperator(task, p, seed=0))
        times.append(len(states) * DT)
    assert times[0] > 1.5 * times[1]


def test_switches_constraint_at_the_corner():
    """On line_to_line it keeps to the first leg until near the corner, then turns."""
    task = get_task("line_to_line")
    base = OperatorParams(noise_std=0.0, lookahead_m=0.08)
    _, late = point_mass_run(task, SimulatedOperator(task, dataclasses.replace(base, switch_distance_m=0.0)))
    _, early = point_mass_run(task, SimulatedOperator(task, dataclasses.replace(base, switch_distance_m=0.5)))
    corner = np.array([0.10, -0.12])
    miss = lambda states: np.linalg.norm(states - corner, axis=1).min()
    # holding the first constraint until the corner goes through the corner; blending cuts it
    assert miss(late) < 0.005 and miss(early) > 0.02
    assert task.done(late[-1])


def test_complacent_operator_pushes_one_direction_once_assistance_is_felt():
    task = get_task("semicircle")
    p = OperatorParams(noise_std=0.0, complacent=True, complacent_onset_s=0.3, speed=0.5)

    def path_assist(s, step):      # the "robot" carries it along the path at full speed, not at 0.5
        _, t, sigma = task.closest(s)
        return 0.08 * DT * task.tangent_at(sigma + 0.01) + (task.closest(s)[0] - s) * 0.5

    op = SimulatedOperator(task, p, seed=0)
    us, states = point_mass_run(task, op, steps=150, assist=path_assist)
    assert op.complacent_active and op.recoveries == 0
    late = us[-30:]
    np.testing.assert_allclose(late, np.repeat(late[:1], len(late), axis=0), atol=1e-6)
    g = task.goal - task.start          # it pushes roughly toward the goal, not along the path
    assert late[0] @ g / (np.linalg.norm(late[0]) * np.linalg.norm(g)) > 0.95
    # no assistance: the motion is what the stick asks, never felt
    op2 = SimulatedOperator(task, p, seed=0)
    point_mass_run(task, op2, steps=300)
    assert not op2.complacent_active


def test_complacent_operator_takes_over_when_dragged_off_the_path():
    task = get_task("semicircle")
    p = OperatorParams(noise_std=0.0, complacent=True, complacent_onset_s=0.3, complacent_recover_m=0.03)

    def chord_assist(s, step):     # the "robot" cuts straight across toward the goal
        g = task.goal - s
        return 0.08 * DT * g / np.linalg.norm(g)

    op = SimulatedOperator(task, p, seed=0)
    _, states = point_mass_run(task, op, steps=400, assist=chord_assist)
    assert op.recoveries >= 1
