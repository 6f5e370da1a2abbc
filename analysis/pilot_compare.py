"""Per-task comparison of assistance levels against no assistance and the oracle.

    python -m analysis.pilot_compare data/sim-study1 --factor assistance \\
        --baseline none --oracle oracle [--json out.json]

For each task and level: mean over participants of each participant's mean deviation
and time, the % change against the baseline level, and the share of the
baseline-to-oracle gap the level closes, (base - level) / (base - oracle): 1 = as
good as the oracle, 0 = no better than no assistance, < 0 = worse. Reads only the
data files (study.storage.read_study); aborted attempts are left out.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from study.storage import read_study


def compare(study_dir, factor: str = "assistance", baseline: str = "none",
            oracle: str | None = "oracle", measures=("mean_deviation_m", "duration_s")) -> list[dict]:
    data = read_study(study_dir)
    t = data.trials
    t = t[(t["status"] != "aborted") & (t["block"] == "main")]
    if factor not in t.columns:
        raise ValueError(f"{study_dir}: no factor column {factor!r}; factors are {data.factors}")
    levels = list(dict.fromkeys(t[factor]))
    if baseline not in levels:
        raise ValueError(f"{study_dir}: {factor} has no level {baseline!r}; levels are {levels}")
    # participant means first, so every participant weighs the same
    cell = t.groupby(["task", factor, "participant"])[list(measures)].mean().groupby(["task", factor]).mean()
    rows = []
    for task in dict.fromkeys(t["task"]):
        base = cell.loc[(task, baseline)]
        orc = cell.loc[(task, oracle)] if oracle in levels and (task, oracle) in cell.index else None
        for level in levels:
            if (task, level) not in cell.index:
                continue
            v = cell.loc[(task, level)]
            row = {"task": task, factor: level}
            for m in measures:
                row[m] = float(v[m])
                row[f"{m}_change_pct"] = float(100 * (v[m] - base[m]) / base[m]) if base[m] else float("nan")
            if orc is not None and level not in (baseline,):
                gap = base["mean_deviation_m"] - orc["mean_deviation_m"]
                row["gap_closed"] = float((base["mean_deviation_m"] - v["mean_deviation_m"]) / gap) if gap else float("nan")
            rows.append(row)
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m analysis.pilot_compare", description=__doc__.splitlines()[0])
    p.add_argument("study", type=Path)
    p.add_argument("--factor", default="assistance")
    p.add_argument("--baseline", default="none")
    p.add_argument("--oracle", default="oracle", help="level that blends toward the true path ('' for none)")
    p.add_argument("--json", type=Path, help="also write the rows as JSON")
    a = p.parse_args(argv)
    try:
        rows = compare(a.study, a.factor, a.baseline, a.oracle or None)
    except (ValueError, OSError) as exc:
        print(f"pilot_compare: {exc}", file=sys.stderr)
        return 2
    print(f"{'task':14s} {a.factor:12s} {'deviation mm':>12s} {'change':>8s} {'time s':>8s} {'change':>8s} {'gap closed':>10s}")
    for r in rows:
        gap = r.get("gap_closed")
        print(f"{r['task']:14s} {r[a.factor]:12s} {1000 * r['mean_deviation_m']:12.2f} "
              f"{r['mean_deviation_m_change_pct']:+7.1f}% {r['duration_s']:8.2f} {r['duration_s_change_pct']:+7.1f}% "
              f"{'' if gap is None else f'{gap:10.2f}'}")
    if a.json:
        a.json.write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
