"""Confidence over time around the constraint switch (study 2), from the data files.

    python -m analysis.switch_plot data/sim-study2 --participant P01 --out switch.png

For one participant, one column per switching task (line_to_line, line_to_sine):
the confidence c used for the blend (top) and the deviation (bottom) against time
relative to the switch, the first tick at which the arm's progress passes the end of
the first piece of the path. One line per level of the compared factor (c1, c3).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from study.storage import read_study
from study.tasks import get_task

SWITCH_TASKS = ("line_to_line", "line_to_sine")


def switch_time(ticks, task_name: str) -> float:
    """Time (s) at which progress first passes the end of the first piece; NaN if never."""
    task = get_task(task_name)
    frac = float(task.breaks[1] / task.length)
    hit = np.flatnonzero(ticks["progress"].to_numpy() >= frac)
    return float(ticks["t_s"].to_numpy()[hit[0]]) if len(hit) else float("nan")


def switch_traces(study_dir, participant: str | None = None, factor: str = "confidence",
                  tasks=SWITCH_TASKS, repetition: int = 1, levels=("c1", "c3")) -> dict:
    """{task: {level: (t - t_switch, c, deviation_m)}} for one participant (default: the first)."""
    data = read_study(study_dir)
    t = data.trials
    if factor not in t.columns:
        raise ValueError(f"{study_dir}: trials have no factor column {factor!r}; factors are {data.factors}")
    t = t[(t["status"] != "aborted") & (t["block"] == "main")]
    if participant is None:
        participant = sorted(t["participant"].unique())[0]
    mine = t[t["participant"] == participant]
    if mine.empty:
        raise ValueError(f"{study_dir}: no main trials of participant {participant!r}; "
                         f"participants are {sorted(t['participant'].unique())}")
    out: dict = {}
    for task in tasks:
        rows = mine[(mine["task"] == task) & (mine["repetition"] == repetition)]
        if levels:
            rows = rows[rows[factor].isin(levels)]
        for row in rows.itertuples():
            ticks = data.ticks(row.participant, row.session, row.trial_index)
            ts = switch_time(ticks, task)
            out.setdefault(task, {})[getattr(row, factor)] = (
                ticks["t_s"].to_numpy() - ts, ticks["c"].to_numpy(), ticks["deviation_m"].to_numpy())
    if not out:
        raise ValueError(f"{study_dir}: participant {participant!r} has none of the tasks {list(tasks)}")
    return {"participant": participant, "traces": out}


def switch_summary(study_dir, factor: str = "confidence", tasks=SWITCH_TASKS, levels=("c1", "c3"),
                   before_s: float = 2.0, after_s: float = 2.0) -> list[dict]:
    """Mean c in the before_s before and the after_s after the switch, per task and level,
    over all participants and repetitions (main trials that reached the switch)."""
    data = read_study(study_dir)
    t = data.trials
    t = t[(t["status"] != "aborted") & (t["block"] == "main") & t["task"].isin(tasks)]
    if levels:
        t = t[t[factor].isin(levels)]
    acc: dict = {}
    for row in t.itertuples():
        ticks = data.ticks(row.participant, row.session, row.trial_index)
        rel = ticks["t_s"].to_numpy() - switch_time(ticks, row.task)
        c = ticks["c"].to_numpy()
        pre, post = c[(rel >= -before_s) & (rel < 0)], c[(rel >= 0) & (rel < after_s)]
        if len(pre) and len(post):
            a = acc.setdefault((row.task, getattr(row, factor)), [[], []])
            a[0].append(pre.mean())
            a[1].append(post.mean())
    return [{"task": k[0], factor: k[1], "trials": len(v[0]), "c_before": float(np.mean(v[0])),
             "c_after": float(np.mean(v[1]))} for k, v in sorted(acc.items())]


def plot(result: dict, path: Path, window_s: tuple[float, float] = (-6.0, 8.0)) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    traces = result["traces"]
    fig, axes = plt.subplots(2, len(traces), figsize=(5 * len(traces), 5.5), sharex=True, squeeze=False)
    for j, (task, levels) in enumerate(traces.items()):
        for level, (t, c, dev) in sorted(levels.items()):
            axes[0, j].plot(t, c, label=level)
            axes[1, j].plot(t, 1000 * dev, label=level)
        for ax in axes[:, j]:
            ax.axvline(0.0, color="k", lw=0.8, ls="--")
            ax.set_xlim(*window_s)
        axes[0, j].set_title(f"{task} ({result['participant']})")
        axes[0, j].set_ylim(-0.02, 1.02)
        axes[0, j].set_ylabel("confidence c")
        axes[1, j].set_ylabel("deviation (mm)")
        axes[1, j].set_xlabel("time from the switch (s)")
        axes[0, j].legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m analysis.switch_plot", description=__doc__.splitlines()[0])
    p.add_argument("study", type=Path, help="study folder (data/<study> or a simulate --out folder)")
    p.add_argument("--participant", help="participant ID (default: the first)")
    p.add_argument("--factor", default="confidence", help="factor whose levels are compared (default confidence)")
    p.add_argument("--repetition", type=int, default=1, help="which repetition (default 1)")
    p.add_argument("--levels", default="c1,c3", help="levels to draw, comma-separated ('' for all; default c1,c3)")
    p.add_argument("--out", type=Path, default=Path("switch.png"), help="PNG to write (default switch.png)")
    a = p.parse_args(argv)
    try:
        levels = tuple(x for x in a.levels.split(",") if x)
        res = switch_traces(a.study, a.participant, a.factor, repetition=a.repetition, levels=levels)
    except (ValueError, OSError) as exc:
        print(f"switch_plot: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {plot(res, a.out)}")
    print(f"mean c over all participants, 2 s before / after the switch:")
    for r in switch_summary(a.study, a.factor, levels=levels):
        print(f"  {r['task']:14s} {r[a.factor]:8s} {r['c_before']:.2f} -> {r['c_after']:.2f}  ({r['trials']} trials)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
