"""`constraint-study bench analysis`: the whole analysis of a 60 x 6 x 5 study.

Writes a synthetic study (assistance 3 x task 2, every measure present) in the
storage layout, then times each stage of `analyze` (read, statistics, figures,
report) and, as the baseline measured in the same run, pingouin's rm_anova on
the same participant x cell means for the same measures.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--participants", type=int, default=60)
    parser.add_argument("--repetitions", type=int, default=5, help="trials per cell")
    parser.add_argument("--repeat", type=int, default=3, help="timed runs; the median is reported")
    parser.add_argument("--json", metavar="FILE", help="also write the numbers as JSON")
    parser.add_argument("--keep", metavar="DIR", help="keep the study and report in DIR")


def _time(fn, repeat):
    """(last result, wall seconds, CPU seconds of this process) over `repeat` calls.

    CPU time is the steadier number on a shared machine; wall time is what a user waits."""
    wall, cpu, out = [], [], None
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return out, wall, cpu


def run(args: argparse.Namespace) -> int:
    if args.participants < 2 or args.repetitions < 1 or args.repeat < 1:
        print("bench analysis: need --participants >= 2, --repetitions >= 1, --repeat >= 1")
        return 2
    if args.keep:
        return _run(args, Path(args.keep))
    with tempfile.TemporaryDirectory(prefix="bench_analysis_") as tmp:
        return _run(args, Path(tmp))


def _run(args: argparse.Namespace, work: Path) -> int:
    import pingouin as pg

    from analysis.run import analyze, load, write_outputs
    from analysis.synthetic import SyntheticStudy, write_study

    spec = SyntheticStudy(study="bench", participants=args.participants,
                          repetitions=args.repetitions, practice_trials=1, seed=1)
    t0 = time.perf_counter()
    study = write_study(work / "data", spec) if not (work / "data" / "bench").exists() \
        else work / "data" / "bench"
    t_write = time.perf_counter() - t0

    _, read_t, read_c = _time(lambda: load(study), args.repeat)
    summary, stats_t, stats_c = _time(lambda: analyze(study), args.repeat)
    out = work / "report"
    # figures and report of the last summary, timed stage by stage by write_outputs
    fig_t, rep_t, tab_t, out_c = [], [], [], []
    for _ in range(args.repeat):
        c0 = time.process_time()
        write_outputs(summary, out)
        out_c.append(time.process_time() - c0)
        fig_t.append(summary.timings["figures_s"])
        rep_t.append(summary.timings["report_s"])
        tab_t.append(summary.timings["tables_s"])

    def whole():
        s = analyze(study)
        write_outputs(s, out)
    _, whole_t, whole_c = _time(whole, args.repeat)

    # Baseline: pingouin's two-way rm_anova (GG-corrected, sphericity) on the same cell means.
    cells = [r.data.cell_means for r in summary.results]

    def baseline():
        for cm in cells:
            pg.rm_anova(cm, dv="value", within=["assistance", "task"], subject="participant",
                        correction=True, effsize="np2")
    _, base_t, base_c = _time(baseline, args.repeat)

    med = statistics.median
    n_trials = summary.aggregation.counts["included"]
    rows = [  # name, wall times, CPU times (None: only the wall time of the stage is known)
        ("read_study (all sessions)", read_t, read_c),
        ("statistics: read + aggregate + ANOVA + post-hoc", stats_t, stats_c),
        ("  baseline: pingouin rm_anova only", base_t, base_c),
        ("CSV tables", tab_t, None),
        ("figures (PNG + SVG)", fig_t, None),
        ("report.md + report.html", rep_t, None),
        ("  outputs together (tables + figures + report)", [a + b + c for a, b, c in
                                                           zip(tab_t, fig_t, rep_t)], out_c),
        ("whole analyze (figures included)", whole_t, whole_c),
    ]
    result = {
        "benchmark": "analysis",
        "load_average_1min": round(os.getloadavg()[0], 2),
        "config": {"participants": args.participants, "cells": 6, "repetitions": args.repetitions,
                   "trials_analysed": n_trials, "measures": len(summary.results),
                   "repeat": args.repeat, "study_written_s": round(t_write, 3)},
        "median_wall_s": {name.strip(): round(med(t), 4) for name, t, _ in rows},
        "min_wall_s": {name.strip(): round(min(t), 4) for name, t, _ in rows},
        "median_cpu_s": {name.strip(): round(med(c), 4) for name, _, c in rows if c},
        "ratio_statistics_to_pingouin_cpu": round(med(stats_c) / med(base_c), 2),
        "ratio_whole_to_statistics_cpu": round(med(whole_c) / med(stats_c), 2),
    }
    print(f"bench analysis: {args.participants} participants x 6 cells x {args.repetitions} "
          f"repetitions = {n_trials} trials, {len(summary.results)} measures, "
          f"median of {args.repeat} runs, load average {os.getloadavg()[0]:.1f}")
    print(f"{'stage':50s} {'wall med':>9s} {'wall min':>9s} {'CPU med':>9s}")
    for name, t, c in rows:
        cpu = f"{med(c):9.3f}" if c else f"{'-':>9s}"
        print(f"{name:50s} {med(t):9.3f} {min(t):9.3f} {cpu}")
    print(f"CPU time, statistics / pingouin baseline: {result['ratio_statistics_to_pingouin_cpu']}x "
          f"(ours adds AnovaRM + contrasts, HF, simple effects, Tukey and Holm families, "
          f"descriptives); whole / statistics: {result['ratio_whole_to_statistics_cpu']}x")
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2))
    if args.keep:
        print(f"study and report kept in {work}")
    return 0
