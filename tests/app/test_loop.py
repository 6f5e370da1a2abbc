"""The shared control tick (TrialRunner) and the input degradation."""
import math

import numpy as np
import pytest

from app.loop import InputDegradation, TrialRunner
from app.robot import Robot
from study.operator import OperatorParams, SimulatedOperator
from study.tasks import get_task

DT = 1 / 60


@pytest.fixture(scope="module")
def robot():
    return Robot.default()


class FakeAssistant:
    """Pulls the target a fixed offset off the user's target; counts its calls."""

    def __init__(self, offset, fail=None):
        self.offset, self.fail, self.calls, self.resets = np.asarray(offset, float), fail, 0, 0

    def reset(self):
        self.resets += 1

    def step(self, s, s_user):
        self.calls += 1
        if self.fail == "raise":
            raise ValueError("boom")
        from types import SimpleNamespace
        target = s_user + self.offset if self.fail != "nan" else np.full_like(s_user, np.nan)
        return SimpleNamespace(target=target, projection=s_user + 2 * self.offset, c1=0.5, c2=0.25,
                               c3=0.125, confidence=0.5, diagnostics={"d_t": 1.5, "theta": 0.1})


def contract_columns(d, k):
    cols = ["tick", "t_s"] + [f"u_{i}" for i in range(k)]
    for name in ("s", "s_user", "proj", "target"):
        cols += [f"{name}_{i}" for i in range(d)]
    return cols + ["c1", "c2", "c3", "c", "deviation_m", "input_age_ms", "paused"]


@pytest.mark.parametrize("name", ["semicircle", "board_wipe"])
def test_record_has_the_contract_columns_in_order(robot, name):
    task = get_task(name)
    run = TrialRunner(robot, task, None)
    rec = run.tick(np.full(task.dim, 0.5))
    cols = contract_columns(task.dim, task.dim)
    assert list(rec)[:len(cols)] == cols
    assert {"progress", "ik_error_m", "ik_clamped", "input_ok", "assist_ok"} <= set(rec)


def test_unassisted_tick_applies_f_and_the_arm_follows(robot):
    task = get_task("line")
    run = TrialRunner(robot, task, None, v_max=0.08)
    u = np.array([1.0, -0.5])
    s_prev = task.from_world(robot.ee_world())
    np.testing.assert_allclose(s_prev, task.start, atol=1e-6)       # reset put it at the start
    for _ in range(30):
        rec = run.tick(u)
    s = np.array([rec["s_0"], rec["s_1"]])
    np.testing.assert_allclose([rec["s_user_0"], rec["s_user_1"]], s + 0.08 * u * DT, atol=1e-15)
    np.testing.assert_allclose([rec["target_0"], rec["target_1"]], [rec["s_user_0"], rec["s_user_1"]])
    assert math.isnan(rec["proj_0"]) and rec["c"] == 0.0 and rec["paused"] == 0
    # f acts on the measured state, so servo lag costs a little speed; the arm keeps up
    moved = task.from_world(robot.ee_world()) - task.start
    want = 30 * 0.08 * u * DT
    assert np.linalg.norm(moved) > 0.9 * np.linalg.norm(want) and np.linalg.norm(moved - want) < 4e-3
    xs = [run.tick(u)["s_0"] for _ in range(60)]
    speed = (xs[-1] - xs[0]) / (59 * DT)
    assert 0.95 * 0.08 < speed <= 0.08 * 1.001          # steady state at full stick
    assert rec["deviation_m"] == pytest.approx(task.deviation(s))
    assert rec["t_s"] == pytest.approx(29 * DT)


def test_assistant_target_is_what_the_arm_tracks(robot):
    task = get_task("line")
    fake = FakeAssistant([0.0, 0.001])
    run = TrialRunner(robot, task, fake)
    assert fake.resets == 1
    for _ in range(60):
        rec = run.tick([0.0, 0.0])
    assert fake.calls == 60
    assert rec["c"] == 0.5 and rec["c3"] == 0.125 and rec["d_t"] == 1.5 and rec["assist_ok"] == 1
    np.testing.assert_allclose(rec["proj_1"] - rec["s_user_1"], 0.002)
    # 1 mm per tick upward for 1 s -> ~6 cm above the line
    assert task.from_world(robot.ee_world())[1] == pytest.approx(0.06, abs=0.003)


def test_reset_leaves_a_wrapped_assistant_clean(robot):
    """The diagnostics probe must not leave a state in the real assistant's window."""
    from assist import AssistConfig, ConstraintAssistant
    task = get_task("line")
    a = ConstraintAssistant(AssistConfig(confidence="c1", window=30), dim=2)
    run = TrialRunner(robot, task, a)
    inner = a.step
    a.step = lambda s, su: inner(s, su)              # as a timing wrapper would
    run.reset()
    assert a.window.n == 0
    assert "d_t" in run.tick([0.5, 0.0])


@pytest.mark.parametrize("mode", ["nan", "raise"])
def test_failing_assistant_falls_back_to_the_raw_input(robot, mode):
    task = get_task("line")
    run = TrialRunner(robot, task, FakeAssistant([0.0, 0.01], fail=mode))
    rec = run.tick([1.0, 0.0])
    assert rec["assist_ok"] == 0 and rec["c"] == 0.0
    assert rec["target_0"] == rec["s_user_0"] and rec["target_1"] == rec["s_user_1"]
    assert mode != "raise" or "boom" in run.last_error


@pytest.mark.parametrize("bad", [None, "left", [1.0], [[1.0, 0.0]], [float("nan"), 0.5], {"x": 1}])
def test_untrusted_input_never_crashes_the_loop(robot, bad):
    task = get_task("line")
    run = TrialRunner(robot, task, None)
    rec = run.tick(bad, input_age_ms=float("inf"))
    assert rec["input_ok"] == 0 and math.isnan(rec["input_age_ms"])
    if isinstance(bad, list) and len(bad) == 2:
        assert rec["u_0"] == 0.0 and rec["u_1"] == 0.5        # the finite part is kept
    else:
        assert rec["u_0"] == 0.0 and rec["u_1"] == 0.0
    rec = run.tick([5.0, -7.0], input_age_ms=12.0)           # out of range: clipped, still valid
    assert (rec["u_0"], rec["u_1"], rec["input_ok"], rec["input_age_ms"]) == (1.0, -1.0, 1, 12.0)


def test_pause_holds_the_arm_and_stops_the_clock(robot):
    task = get_task("line")
    fake = FakeAssistant([0.0, 0.0])
    run = TrialRunner(robot, task, fake, time_limit_s=1.0)
    for _ in range(20):
        run.tick([1.0, 0.0])
    here = robot.ee_world()
    for _ in range(120):
        rec = run.tick([1.0, 0.0], paused=True)
    assert rec["paused"] == 1 and fake.calls == 20 and not run.finished
    assert np.linalg.norm(robot.ee_world() - here) < 2e-3        # only the servo's coast
    assert run.elapsed_s == pytest.approx(20 * DT)
    for _ in range(40):
        run.tick([1.0, 0.0])
    assert run.finished and run.summary()["status"] == "timeout"
    assert run.summary()["duration_s"] == pytest.approx(1.0)
    assert len(run.records) == 180


def test_goal_reached_ends_the_trial_and_summary_matches_the_records(robot):
    task = get_task("line")
    run = TrialRunner(robot, task, None)
    n = 0
    while not run.finished and n < 2000:
        s = task.from_world(robot.ee_world())
        d = task.goal - s
        run.tick(d / max(np.linalg.norm(d), 1e-9) + np.array([0.0, 0.3 * math.sin(n / 10)]))
        n += 1
    sm = run.summary()
    assert sm["goal_reached"] and sm["status"] == "completed"
    last = run.records[-1]
    assert task.done(np.array([last["s_0"], last["s_1"]]))
    dev = [r["deviation_m"] for r in run.records]
    assert sm["mean_deviation_m"] == pytest.approx(np.mean(dev)) and sm["max_deviation_m"] == max(dev)
    assert sm["mean_deviation_m"] > 1e-3                          # the wiggle shows
    assert sm["duration_s"] == pytest.approx((len(run.records) - 1) * DT)
    held = robot.ee_world()
    rec = run.tick([1.0, 1.0])                                    # after the end: held, not recorded
    assert len(run.records) == n and np.linalg.norm(robot.ee_world() - held) < 1e-3
    assert rec["target_0"] == rec["s_0"]


def test_headless_run_is_deterministic_for_a_seed(robot):
    task = get_task("semicircle")
    outs = []
    for _ in range(2):
        run = TrialRunner(robot, task, None)
        op = SimulatedOperator(task, OperatorParams.sample(np.random.default_rng(3)), seed=3)
        outs.append((run.run(op, max_ticks=240), [r["s_0"] for r in run.records]))
    assert outs[0] == outs[1]
    assert len(outs[0][1]) == 240


def test_full_trial_with_the_real_assistant_has_stable_columns(robot):
    from assist import AssistConfig, ConstraintAssistant
    task = get_task("line")
    a = ConstraintAssistant(AssistConfig(confidence="c3", window=60), dim=2)
    run = TrialRunner(robot, task, a)
    op = SimulatedOperator(task, OperatorParams.sample(np.random.default_rng(1)), seed=1)
    run.tick([0.0, 0.0], paused=True)               # the first row is paused: columns still complete
    run.run(op, max_ticks=200)
    keys = [list(r) for r in run.records]
    assert all(k == keys[0] for k in keys) and "d_t" in keys[0]
    cs = [r["c"] for r in run.records]
    assert all(0.0 <= c <= 1.0 for c in cs) and max(cs) > 0.0


# -- input degradation --------------------------------------------------------
def feed(deg, values, hz=60):
    return [deg.apply(i / hz, np.array([v, 0.0])) for i, v in enumerate(values)]


def test_latency_delays_a_step_by_the_latency():
    deg = InputDegradation(latency_ms=100)
    out = feed(deg, [0.0] * 30 + [1.0] * 30)
    first = next(i for i, (u, _) in enumerate(out) if u[0] == 1.0)
    assert first == 30 + 6                                  # 100 ms = 6 ticks at 60 Hz
    assert math.isnan(out[0][1])                           # nothing through the link yet
    assert out[40][1] == pytest.approx(100.0)              # its age is the latency


def test_lower_rate_holds_samples():
    deg = InputDegradation(rate_hz=10)
    values = np.linspace(-1, 1, 60)
    out = feed(deg, values)
    us = np.array([u[0] for u, _ in out])
    changes = np.flatnonzero(np.diff(us)) + 1
    np.testing.assert_array_equal(changes, np.arange(6, 60, 6))     # a new sample every 6 ticks
    ages = [a for _, a in out[:6]]
    np.testing.assert_allclose(ages, np.arange(6) * 1000 / 60)       # held samples age


def test_quantized_stick_levels():
    deg = InputDegradation(quantize_levels=3)
    np.testing.assert_array_equal(deg.quantize(np.array([0.4, 0.6, -0.7, -0.2])), [0, 1, -1, 0])
    deg5 = InputDegradation(quantize_levels=5)
    np.testing.assert_allclose(deg5.quantize(np.array([0.3, 0.8, -0.26, 1.0])), [0.5, 1.0, -0.5, 1.0])


def test_degradation_config_errors_name_the_field():
    with pytest.raises(ValueError, match="latency_ms.*>= 0"):
        InputDegradation(latency_ms=-5)
    with pytest.raises(ValueError, match="quantize_levels"):
        InputDegradation(quantize_levels=1)
    with pytest.raises(ValueError, match=r"unknown key\(s\) \['lag'\]"):
        InputDegradation.from_dict({"lag": 3})
    assert InputDegradation.from_dict({"latency_ms": 0, "rate_hz": 0, "quantize_levels": 0}) is None


def test_runner_applies_degradation_to_the_recorded_input(robot):
    task = get_task("line")
    run = TrialRunner(robot, task, None, degradation={"latency_ms": 50, "rate_hz": 0, "quantize_levels": 3})
    recs = [run.tick([0.7, 0.2], input_age_ms=5.0) for _ in range(10)]
    assert recs[0]["u_0"] == 0.0 and math.isnan(recs[0]["input_age_ms"])
    assert recs[9]["u_0"] == 1.0 and recs[9]["u_1"] == 0.0           # quantised to 3 levels
    assert recs[9]["input_age_ms"] == pytest.approx(5.0 + 50.0)
    run.reset()
    assert run.tick([0.7, 0.2])["u_0"] == 0.0                         # the link was emptied


def test_runner_rejects_bad_settings(robot):
    with pytest.raises(ValueError, match="v_max"):
        TrialRunner(robot, get_task("line"), None, v_max=0)
    with pytest.raises(ValueError, match="control_hz"):
        TrialRunner(robot, get_task("line"), None, control_hz=float("nan"))


# -- the headless one-trial command ---------------------------------------------
def test_simulate_trial_command_writes_readable_ticks_and_refuses_to_overwrite(tmp_path, capsys):
    import argparse

    from app import simulate_trial
    from study.storage import read_ticks

    p = argparse.ArgumentParser()
    simulate_trial.add_arguments(p)
    out = tmp_path / "trial.csv"
    args = p.parse_args(["--task", "line", "--assist", "none", "--seed", "2", "--out", str(out), "--json"])
    assert simulate_trial.run(args) == 0
    import json
    summary = json.loads(capsys.readouterr().out)
    assert summary["status"] == "completed" and summary["goal_reached"] is True
    ticks, problems = read_ticks(out)
    assert problems == [] and len(ticks) == summary["ticks"]
    dev = np.asarray(ticks["deviation_m"], float)
    assert dev.mean() == pytest.approx(summary["mean_deviation_m"], rel=1e-9)
    # same seed -> same trial
    args2 = p.parse_args(["--task", "line", "--seed", "2", "--out", str(out), "--force", "--json"])
    assert simulate_trial.run(args2) == 0
    assert json.loads(capsys.readouterr().out)["mean_deviation_m"] == summary["mean_deviation_m"]
    assert simulate_trial.run(p.parse_args(["--task", "line", "--out", str(out)])) == 2
    assert "exists" in capsys.readouterr().err
    assert simulate_trial.run(p.parse_args(["--task", "line", "--assist-param", "window"])) == 2
    assert "KEY=VALUE" in capsys.readouterr().err
