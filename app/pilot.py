"""Simulated participants driving the live control tick: the trial function of a pilot.

`SimulatedParticipant(index, seed)` is one person: operator parameters
(study.operator.OperatorParams.sample) and an answering style (study.rating.Rater),
both drawn from (seed, index). `participant.trial_fn(spec, tick_sink)` runs one trial
exactly as the live server does: `app.server.make_runner` builds the TrialRunner and
assistant from the TrialSpec, and every tick is `TrialRunner.tick(u)` with the
simulated operator's stick instead of the browser's. `participant.answer_fn` fills in
the questionnaire. Together they plug into `study.runner.run_session`.

`Profile` splits a trial's wall time into physics (MuJoCo), IK (Pinocchio),
inference (assistant.step), operator and the rest (records, storage).
"""
from __future__ import annotations

import dataclasses
import time
from collections import defaultdict

import numpy as np

from study.operator import OperatorParams, SimulatedOperator
from study.rating import Rater, felt_assistance
from study.tasks import get_task

CONTROL_HZ = 60.0   # the live server's default control rate (app.server.SessionServer)


class Profile:
    """Accumulated wall seconds per part of the tick."""
    PARTS = ("physics", "ik", "inference", "operator", "other")

    def __init__(self):
        self.seconds = defaultdict(float)
        self.ticks = 0
        self.trials = 0

    def add(self, other: dict) -> None:
        for k, v in other.get("seconds", {}).items():
            self.seconds[k] += v
        self.ticks += other.get("ticks", 0)
        self.trials += other.get("trials", 0)

    def to_dict(self) -> dict:
        return {"seconds": {k: self.seconds.get(k, 0.0) for k in self.PARTS}, "ticks": self.ticks,
                "trials": self.trials}


def _timed(fn, profile: Profile, part: str):
    def wrapper(*a, **kw):
        t0 = time.perf_counter()
        try:
            return fn(*a, **kw)
        finally:
            profile.seconds[part] += time.perf_counter() - t0
    return wrapper


class SimulatedParticipant:
    def __init__(self, index: int, seed: int = 0, complacent: bool = False, robot=None,
                 control_hz: float = CONTROL_HZ):
        self.index, self.seed = int(index), int(seed)
        rng = np.random.default_rng([self.seed, self.index])
        # dim=3: one person for planar and 3-D tasks (the bias is truncated to the task's k)
        self.params = OperatorParams.sample(rng, dim=3, complacent=complacent)
        self.rater = Rater.sample(rng)
        self.control_hz = float(control_hz)
        self._robot = robot
        self.profile = Profile()
        self._felt: dict[int, float] = {}

    @property
    def robot(self):
        if self._robot is None:
            from app.robot import Robot  # noqa: PLC0415 - MuJoCo loads only when a trial runs
            self._robot = Robot.default()
            self._instrument(self._robot)
        return self._robot

    def _instrument(self, robot) -> None:
        """Time IK and physics separately on this robot instance only."""
        p = self.profile
        ik_step = robot.ik.step
        robot.ik.step = _timed(ik_step, p, "ik")
        step_control = robot.step_control

        def timed_control(dt=1 / 60):
            t0 = time.perf_counter()
            before = p.seconds["ik"]
            try:
                return step_control(dt)
            finally:
                p.seconds["physics"] += time.perf_counter() - t0 - (p.seconds["ik"] - before)
        robot.step_control = timed_control

    def operator(self, spec) -> SimulatedOperator:
        task = get_task(spec.task)
        v_max = float(spec.control.get("v_max", 0.08))
        params = dataclasses.replace(self.params, v_max=v_max)
        # the same (person, trial, attempt) always gives the same stick noise
        attempt = int(getattr(spec, "attempt", 0) or 0)
        op_seed = int(np.random.default_rng([self.seed, self.index, spec.trial_index, attempt])
                      .integers(2**31))
        return SimulatedOperator(task, params, seed=op_seed)

    def trial_fn(self, spec, tick_sink) -> dict:
        from app.server import make_runner  # noqa: PLC0415 - the live server's own set-up

        p = self.profile
        t_start = time.perf_counter()
        base = {k: p.seconds[k] for k in Profile.PARTS}
        runner = make_runner(self.robot, spec, self.control_hz)
        if runner.assistant is not None:
            runner.assistant.step = _timed(runner.assistant.step, p, "inference")
        op = self.operator(spec)
        act = _timed(op.act, p, "operator")
        task = runner.task
        limit = int(np.ceil(runner.time_limit_s * runner.control_hz)) + 2
        for _ in range(limit):
            if runner.finished:
                break
            s = task.from_world(self.robot.ee_world())
            rec = runner.tick(act(runner.elapsed_s, s))
            tick_sink(rec)
        summary = runner.summary()
        self._felt[spec.trial_index] = felt_assistance(runner.records, task.dim)
        spent = time.perf_counter() - t_start
        inner = sum(p.seconds[k] - base[k] for k in Profile.PARTS)
        p.seconds["other"] += max(0.0, spent - inner)
        p.ticks += len(runner.records)
        p.trials += 1
        return summary

    def answer_fn(self, spec, summary: dict, rng: np.random.Generator) -> dict:
        return self.rater.answers(spec, summary, self._felt.get(spec.trial_index, 0.0), rng)


def point_mass_trial(task, assistant, params: OperatorParams, seed: int = 0, control_hz: float = 30.0,
                     v_max: float = 0.08, time_limit_s: float | None = None) -> dict:
    """A fast stand-in for the arm (it reaches every target exactly) for tuning variants.

    Same operator, same assistant.step and f(s, u) as the live tick, no MuJoCo or IK; the
    closed-loop comparisons in docs/piloting.md were first made with it, then on the arm.
    Returns mean/max deviation (m), duration (s), mean confidence, goal reached.
    """
    dt = 1.0 / control_hz
    limit = task.time_limit_s if time_limit_s is None else time_limit_s
    op = SimulatedOperator(task, dataclasses.replace(params, v_max=v_max), seed=seed)
    if assistant is not None:
        assistant.reset()
    s = task.start.copy()
    devs, cs, t, done = [], [], 0.0, False
    while t < limit - 1e-9:
        if task.done(s):
            done = True
            break
        s_user = s + v_max * op.act(t, s) * dt
        if assistant is None:
            target, c = s_user, 0.0
        else:
            r = assistant.step(s, s_user)
            target, c = r.target, r.confidence
        s = np.asarray(target, float)
        t += dt
        devs.append(task.deviation(s))
        cs.append(c)
    return {"mean_deviation_m": float(np.mean(devs)) if devs else 0.0,
            "max_deviation_m": float(np.max(devs)) if devs else 0.0,
            "duration_s": t, "mean_confidence": float(np.mean(cs)) if cs else 0.0,
            "goal_reached": done or task.done(s)}


# The point-mass comparison reported in docs/piloting.md: label -> assistance table
# (keys of a protocol's [assistance]; confidence "oracle" blends toward the true path).
COMPARISON = {
    "oracle c=0.6 normal-only": dict(confidence="oracle", fixed_confidence=0.6, normal_only=True),
    "oracle c=0.1 normal-only": dict(confidence="oracle", fixed_confidence=0.1, normal_only=True),
    "paper M=150": dict(variant="paper", window=150, gamma1=2.0),
    "capped M=150": dict(variant="capped", window=150, gamma1=2.0),
    "normal M=150": dict(variant="normal", window=150, gamma1=2.0),
    "auto_d M=150": dict(variant="auto_d", window=150, gamma1=2.0),
    "spaced M=150": dict(variant="spaced", window=150, gamma1=2.0),
    "remedies M=60 4 mm": dict(variant="remedies", window=60, spacing_m=0.004, gamma1=2.0),
    "remedies M=40 2 mm": dict(variant="remedies", window=40, spacing_m=0.002, gamma1=2.0),
    "cap 0.5 normal auto-D M=40": dict(variant="paper", window=40, gamma1=2.0, max_confidence=0.5,
                                       normal_only=True, components="auto"),
    "cap 0.5 normal auto-D M=80": dict(variant="paper", window=80, gamma1=2.0, max_confidence=0.5,
                                       normal_only=True, components="auto"),
    "cap 0.2 normal auto-D M=40": dict(variant="paper", window=40, gamma1=2.0, max_confidence=0.2,
                                       normal_only=True, components="auto"),
}


def make_assistant(assistance: dict | None, task):
    """An assistant from an [assistance] table (None or confidence "none": unassisted;
    a table without confidence means c1 here, as in COMPARISON)."""
    from app.loop import assistant_from_table  # noqa: PLC0415
    return assistant_from_table(assistance, task, default_confidence="c1") if assistance else None


def compare_point_mass(configs: dict, tasks=("line", "arc", "semicircle"), people: int = 12, seed: int = 0,
                       control_hz: float = CONTROL_HZ) -> list[dict]:
    """Mean deviation/time of each config against none, the same people on the same tasks."""
    persons = [SimulatedParticipant(i, seed).params for i in range(people)]

    def run(assistance):
        out = {}
        for name in tasks:
            task = get_task(name)
            rs = [point_mass_trial(task, make_assistant(assistance, task), p, seed=1000 + i, control_hz=control_hz)
                  for i, p in enumerate(persons)]
            out[name] = {k: float(np.mean([r[k] for r in rs])) for k in
                         ("mean_deviation_m", "duration_s", "mean_confidence")}
        return out

    base = run(None)
    rows = [{"label": "none", "assistance": {}, **{t: {**base[t], "ratio": 1.0} for t in tasks}}]
    for label, assistance in configs.items():
        r = run(assistance)
        rows.append({"label": label, "assistance": assistance,
                     **{t: {**r[t], "ratio": r[t]["mean_deviation_m"] / base[t]["mean_deviation_m"]}
                        for t in tasks}})
    return rows


def projection_quality(assistance: dict, tasks=("line", "arc", "semicircle"), people: int = 12, seed: int = 0,
                       control_hz: float = CONTROL_HZ) -> dict:
    """Open loop: how close to the true path is the inferred projection of the operator's point?

    The unassisted trajectory is fed to the assistant, whose output is not applied; per
    task, mean distance to the path of Gamma(P s_user) over mean distance of s_user, over
    the ticks where the window is full. Below 1 the projection is nearer the path than the
    operator; at or above 1 no blend toward it can reduce the deviation by much.
    """
    persons = [SimulatedParticipant(i, seed).params for i in range(people)]
    dt, out = 1.0 / control_hz, {}
    for name in tasks:
        task = get_task(name)
        raw, proj = [], []
        for i, p in enumerate(persons):
            a = make_assistant(assistance, task)
            op = SimulatedOperator(task, dataclasses.replace(p, v_max=0.08), seed=1000 + i)
            s, t = task.start.copy(), 0.0
            while t < task.time_limit_s and not task.done(s):
                su = s + 0.08 * op.act(t, s) * dt
                r = a.step(s, su)
                if r.diagnostics.get("n_components", 0) > 0:
                    raw.append(task.deviation(su))
                    proj.append(task.deviation(np.asarray(r.projection)))
                s, t = su, t + dt
        out[name] = float(np.mean(proj) / np.mean(raw)) if raw else float("nan")
    return out


def main(argv: list[str] | None = None) -> int:
    import argparse
    import json

    p = argparse.ArgumentParser(prog="python -m app.pilot",
                                description="Point-mass closed-loop comparison of assistance variants")
    p.add_argument("--only", nargs="+", metavar="LABEL", help=f"subset of: {', '.join(COMPARISON)}")
    p.add_argument("--people", type=int, default=12)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--hz", type=float, default=CONTROL_HZ)
    p.add_argument("--json", help="write the rows as JSON")
    p.add_argument("--open-loop", action="store_true",
                   help="projection quality on unassisted trajectories instead (see projection_quality)")
    a = p.parse_args(argv)
    unknown = sorted(set(a.only or []) - set(COMPARISON))
    if unknown:
        p.error(f"--only: unknown label(s) {unknown}")
    configs = {k: v for k, v in COMPARISON.items() if not a.only or k in a.only}
    if a.open_loop:
        configs = {k: v for k, v in configs.items() if v.get("confidence") != "oracle"}
        res = {k: projection_quality(v, people=a.people, seed=a.seed, control_hz=a.hz) for k, v in configs.items()}
        print(f"{'variant':30s} " + " ".join(f"{t:>11s}" for t in next(iter(res.values()))) +
              "   (|Gamma(P s_user) - path| / |s_user - path|)")
        for k, r in res.items():
            print(f"{k:30s} " + " ".join(f"{v:11.3f}" for v in r.values()))
        if a.json:
            with open(a.json, "w") as f:
                json.dump(res, f, indent=2)
        return 0
    rows = compare_point_mass(configs, people=a.people, seed=a.seed, control_hz=a.hz)
    tasks = [k for k in rows[0] if k not in ("label", "assistance")]
    print(f"{'variant':30s} " + " ".join(f"{t:>18s}" for t in tasks) + "   (deviation / none, mean c)")
    for r in rows:
        print(f"{r['label']:30s} " + " ".join(f"{r[t]['ratio']:9.3f} c={r[t]['mean_confidence']:.2f}" for t in tasks))
    if a.json:
        with open(a.json, "w") as f:
            json.dump(rows, f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
