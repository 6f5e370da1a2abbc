"""`constraint-study simulate-trial`: one headless trial, operator -> assistant -> IK -> MuJoCo.

    constraint-study simulate-trial --task semicircle --assist c3 --seed 3 --out trial.csv

The seed draws the simulated participant (OperatorParams.sample) and seeds its
stick noise; the same seed gives the same trial, tick for tick.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ASSIST_CHOICES = ("none", "c1", "c3", "oracle")


def add_arguments(p: argparse.ArgumentParser) -> None:
    from study.tasks import TASKS

    p.add_argument("--task", default="semicircle", choices=list(TASKS), help="task name (default semicircle)")
    p.add_argument("--assist", default="none", choices=ASSIST_CHOICES,
                   help="none; c1 or c3: the inferred-constraint assistant with that confidence; "
                        "oracle: blend toward the true path (upper bound)")
    p.add_argument("--variant", default="paper", help="assist variant (assist.VARIANTS), default paper")
    p.add_argument("--assist-param", action="append", default=[], metavar="KEY=VALUE",
                   help="extra AssistConfig field, e.g. window=100 or components=auto (repeatable)")
    p.add_argument("--seed", type=int, default=0, help="simulated participant and noise seed")
    p.add_argument("--complacent", action="store_true", help="operator turns complacent once assistance is felt")
    p.add_argument("--v-max", type=float, default=0.08, help="m/s at full stick (default 0.08)")
    p.add_argument("--latency-ms", type=float, default=0.0, help="added input latency")
    p.add_argument("--rate-hz", type=float, default=0.0, help="input sample rate (0 = every tick)")
    p.add_argument("--quantize-levels", type=int, default=0, help="stick levels per axis (0 = off)")
    p.add_argument("--robot", type=Path, default=None, help="your own MJCF instead of the shipped Kinova Gen3")
    p.add_argument("--ee-site", default=None, help="end-effector site of --robot")
    p.add_argument("--out", type=Path, default=None, help="write the tick records (CSV)")
    p.add_argument("--force", action="store_true", help="overwrite --out if it exists")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")


def _parse_value(text: str):
    for conv in (int, float):
        try:
            return conv(text)
        except ValueError:
            pass
    return {"true": True, "false": False}.get(text.lower(), text)


def make_assistant(kind: str, task, variant: str = "paper", params: dict | None = None):
    """None, or an assist.ConstraintAssistant / OracleAssistant for this task."""
    if kind == "none":
        return None
    try:
        from assist import AssistConfig, ConstraintAssistant, OracleAssistant
    except ImportError as exc:
        raise SystemExit(f"simulate-trial: --assist {kind} needs the assist package ({exc}); "
                         "--assist none works without it")
    d = {"variant": variant, **(params or {})}
    if kind == "oracle":      # the true path, blended by a fixed c unless told otherwise
        d.setdefault("confidence", "fixed")
        d.setdefault("fixed_confidence", 0.6)
    else:
        d["confidence"] = kind
    cfg = AssistConfig.from_dict(d)
    if kind == "oracle":
        def project(s):
            p, t, _ = task.closest(s)
            return p, t
        return OracleAssistant(project, cfg, dim=task.dim)
    return ConstraintAssistant(cfg, dim=task.dim)


def run(args: argparse.Namespace) -> int:
    from app.loop import TrialRunner
    from app.robot import Robot
    from study.operator import OperatorParams, SimulatedOperator
    from study.storage import TickWriter
    from study.tasks import get_task

    task = get_task(args.task)
    params = {}
    for item in args.assist_param:
        if "=" not in item:
            print(f"simulate-trial: --assist-param {item!r}: expected KEY=VALUE", file=sys.stderr)
            return 2
        k, v = item.split("=", 1)
        params[k.strip()] = _parse_value(v.strip())
    try:
        assistant = make_assistant(args.assist, task, args.variant, params)
        if args.robot is not None:
            if not args.ee_site:
                print("simulate-trial: --robot needs --ee-site (the end-effector site's name)", file=sys.stderr)
                return 2
            robot = Robot(args.robot, args.ee_site)
        else:
            robot = Robot.default()
        degradation = {"latency_ms": args.latency_ms, "rate_hz": args.rate_hz,
                       "quantize_levels": args.quantize_levels}
        runner = TrialRunner(robot, task, assistant, v_max=args.v_max, degradation=degradation)
    except (ValueError, FileNotFoundError) as exc:
        print(f"simulate-trial: {exc}", file=sys.stderr)
        return 2
    if args.out is not None and args.out.exists() and not args.force:
        print(f"simulate-trial: {args.out} exists; pass --force to overwrite it", file=sys.stderr)
        return 2

    rng = np.random.default_rng(args.seed)
    op_params = OperatorParams.sample(rng, dim=task.dim, complacent=args.complacent, v_max=args.v_max)
    operator = SimulatedOperator(task, op_params, seed=args.seed)
    t0 = time.perf_counter()
    summary = runner.run(operator)
    wall = time.perf_counter() - t0

    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        if args.out.exists():
            args.out.unlink()
        writer = TickWriter(args.out)
        for rec in runner.records:
            writer.write(rec)
        writer.close()

    out = {"task": task.name, "assist": args.assist, "variant": args.variant if assistant else None,
           "seed": args.seed, **summary, "ticks": len(runner.records),
           "wall_s": round(wall, 3), "operator": op_params.to_dict(),
           "out": str(args.out) if args.out else None}
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        print(f"task {task.name}  assist {args.assist}  seed {args.seed}")
        print(f"  status          {summary['status']}  (goal reached: {summary['goal_reached']})")
        print(f"  time            {summary['duration_s']:.2f} s  (limit {runner.time_limit_s:.0f} s)")
        print(f"  mean deviation  {summary['mean_deviation_m'] * 1000:.2f} mm")
        print(f"  max deviation   {summary['max_deviation_m'] * 1000:.2f} mm")
        print(f"  ticks           {len(runner.records)}  ({wall:.2f} s wall, "
              f"{wall / max(len(runner.records), 1) * 1000:.2f} ms/tick)")
        if args.out:
            print(f"  wrote           {args.out}")
    return 0
