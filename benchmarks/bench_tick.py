"""`constraint-study bench tick`: time of one 60 Hz control tick against its 16.7 ms budget.

Stages, each timed per tick over the same operator-driven semicircle trials:
  physics only      1/60 s of MuJoCo substeps, no IK (the baseline, same run)
  IK only           one DiffIK step on Pinocchio, no physics
  robot step        robot.step_control: IK + 1/60 s of physics
  tick, none        TrialRunner.tick without assistance (state, f, IK, physics, record)
  tick, c1 / c3     TrialRunner.tick with assist.ConstraintAssistant at window M
The simulated operator's own time is not counted (live, the browser is the operator).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

BUDGET_MS = 1000.0 / 60.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--ticks", type=int, default=1200, help="ticks timed per stage (default 1200 = 20 s)")
    parser.add_argument("--window", type=int, default=300, help="assistant window M (default 300)")
    parser.add_argument("--task", default="semicircle")
    parser.add_argument("--variant", default="paper", help="assist variant for the c1/c3 stages")
    parser.add_argument("--no-assist", action="store_true", help="skip the assisted stages")
    parser.add_argument("--accuracy", action="store_true",
                        help="also measure FK/Jacobian parity, settled error, tracking lag, full-stick speed")
    parser.add_argument("--json", metavar="FILE", help="also write the numbers as JSON")


def _stats(ms: list[float]) -> dict:
    a = np.asarray(ms)
    return {"median_ms": float(np.median(a)), "p99_ms": float(np.percentile(a, 99)),
            "max_ms": float(a.max()), "mean_ms": float(a.mean()), "n": int(a.size),
            "budget_fraction_p99": float(np.percentile(a, 99) / BUDGET_MS)}


def _drive(task, runner, ticks: int, seed: int = 0, timed=None) -> list[float]:
    """Run operator-driven trials back to back; time `timed(u)` (default runner.tick)."""
    from study.operator import OperatorParams, SimulatedOperator

    rng = np.random.default_rng(seed)
    op = SimulatedOperator(task, OperatorParams.sample(rng, dim=task.dim), seed=seed)
    out: list[float] = []
    runner.reset()
    i = 0
    while len(out) < ticks:
        if runner.finished:
            runner.reset()
            op.reset()
            i = 0
        u = op.act(i * runner.dt, task.from_world(runner.robot.ee_world()))
        t0 = time.perf_counter()
        (timed or runner.tick)(u)
        out.append((time.perf_counter() - t0) * 1000.0)
        i += 1
    return out


def accuracy(robot, task) -> dict:
    """The numbers docs/robot.md quotes; the tests assert thresholds on the same procedures."""
    import math

    import mujoco

    from app.loop import TrialRunner
    from study.tasks import PLANAR_FRAME, get_task

    kin, m = robot.kin, robot.model
    d = mujoco.MjData(m)
    site = m.site(robot.ee_site).id
    rng = np.random.default_rng(0)
    lo = np.where(kin.limited, kin.lower, -math.pi)
    hi = np.where(kin.limited, kin.upper, math.pi)
    fk = jac = 0.0
    for q in rng.uniform(lo, hi, size=(200, kin.n)):
        d.qpos[robot._qadr] = q
        mujoco.mj_forward(m, d)
        p, R = kin.fk(q)
        fk = max(fk, np.abs(p - d.site_xpos[site]).max(), np.abs(R - d.site_xmat[site].reshape(3, 3)).max())
        jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        mujoco.mj_jacSite(m, d, jp, jr, site)
        jac = max(jac, np.abs(kin.jacobian(q) - np.vstack([jp, jr])[:, robot._dadr]).max())
    robot.reset_to(task)
    lag = 0.0
    for i in range(int(task.length / 0.08 * 60)):
        robot.set_target_world(task.to_world(task.point_at(0.08 * i / 60)))
        robot.step_control()
        lag = max(lag, float(np.linalg.norm(robot.ee_world() - robot.target)))
    robot.reset()
    settled = 0.0
    xs, ys = np.linspace(-0.27, 0.27, 7), np.linspace(-0.16, 0.15, 5)
    for i, y in enumerate(ys):
        for x in (xs if i % 2 == 0 else xs[::-1]):
            goal = PLANAR_FRAME.to_world([x, y])
            robot.set_target_world(goal)
            for _ in range(90):
                robot.step_control()
            settled = max(settled, float(np.linalg.norm(robot.ee_world() - goal)))
    run = TrialRunner(robot, get_task("line"), None)
    xs_run = [run.tick([1.0, 0.0])["s_0"] for _ in range(200)]
    return {"fk_parity_max": fk, "jacobian_vs_mujoco_max": jac,
            "tracking_lag_at_0.08_m_s_max_m": lag, "settled_error_35_plane_points_max_m": settled,
            "full_stick_speed_m_s": (xs_run[199] - xs_run[100]) / (99 / 60)}


def run(args: argparse.Namespace) -> int:
    import mujoco

    from app.loop import TrialRunner
    from app.robot import Robot
    from study.tasks import get_task

    if args.ticks < 10 or args.window < 2:
        print("bench tick: need --ticks >= 10 and --window >= 2")
        return 2
    task = get_task(args.task)
    robot = Robot.default()
    dt = 1 / 60
    stages: dict[str, dict] = {}

    # Baseline: the physics alone, holding the home pose.
    robot.reset_to(task)
    ts = robot.model.opt.timestep
    n_sub = dt / ts                   # 8.33: 8 or 9 substeps per tick, as the robot does
    ms = []
    for i in range(args.ticks):
        n = int(round((i + 1) * dt / ts)) - int(round(i * dt / ts))
        t0 = time.perf_counter()
        for _ in range(n):
            mujoco.mj_step(robot.model, robot.data)
        ms.append((time.perf_counter() - t0) * 1000.0)
    stages["physics only (baseline)"] = _stats(ms)

    # IK alone on the path's targets.
    robot.reset_to(task)
    q = robot.q_cmd.copy()
    ms = []
    for i in range(args.ticks):
        target = task.to_world(task.point_at((0.06 * i * dt) % task.length))
        t0 = time.perf_counter()
        q, _ = robot.ik.step(q, target, dt)
        ms.append((time.perf_counter() - t0) * 1000.0)
    stages["IK only (Pinocchio DLS)"] = _stats(ms)

    runner = TrialRunner(robot, task, None)

    def robot_step(u):
        s = task.from_world(robot.ee_world())
        robot.set_target_world(task.to_world(s + 0.08 * np.asarray(u) * dt))
        robot.step_control(dt)
    stages["robot step (IK + physics)"] = _stats(_drive(task, runner, args.ticks, timed=robot_step))
    stages["tick, no assistance"] = _stats(_drive(task, runner, args.ticks))

    if not args.no_assist:
        try:
            from assist import AssistConfig, ConstraintAssistant
        except ImportError as exc:
            print(f"bench tick: assisted stages skipped, assist not importable ({exc})")
        else:
            for conf in ("c1", "c3"):
                cfg = AssistConfig(confidence=conf, window=args.window, variant=args.variant)
                r = TrialRunner(robot, task, ConstraintAssistant(cfg, dim=task.dim))
                stages[f"tick, {conf}, M={args.window}"] = _stats(_drive(task, r, args.ticks))

    result = {"benchmark": "tick", "budget_ms": BUDGET_MS, "ticks_per_stage": args.ticks,
              "task": task.name, "window": args.window, "variant": args.variant,
              "physics_substeps_per_tick": round(n_sub, 3), "cpus": os.cpu_count(),
              "load_average_1min": round(os.getloadavg()[0], 2),
              "machine": platform.processor() or platform.machine(),
              "stages": stages}
    base = stages["physics only (baseline)"]["median_ms"]
    print(f"bench tick: {args.ticks} ticks per stage on {task.name}, budget {BUDGET_MS:.1f} ms "
          f"({n_sub:.2f} physics substeps per tick; load average {os.getloadavg()[0]:.1f} "
          f"on {os.cpu_count()} CPUs)")
    print(f"{'stage':28s} {'median ms':>10s} {'p99 ms':>8s} {'max ms':>8s} {'x physics':>10s} {'p99/budget':>11s}")
    for name, st in stages.items():
        print(f"{name:28s} {st['median_ms']:10.3f} {st['p99_ms']:8.3f} {st['max_ms']:8.3f} "
              f"{st['median_ms'] / base:10.1f} {st['budget_fraction_p99'] * 100:10.1f}%")
    if args.accuracy:
        acc = accuracy(robot, task)
        result["accuracy"] = acc
        print("accuracy (not timed):")
        for k, v in acc.items():
            print(f"  {k:38s} {v:.3g}")
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2))
    return 0
