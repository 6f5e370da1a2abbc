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
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return out, times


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

    _, read_t = _time(lambda: load(study), args.repeat)
    summary, stats_t = _time(lambda: analyze(study), args.repeat)
    out = work / "report"
    # figures and report of the last summary, timed stage by stage by write_outputs
    fig_t, rep_t, tab_t = [], [], []
    for _ in range(args.repeat):
        write_outputs(summary, out)
        fig_t.append(summary.timings["figures_s"])
        rep_t.append(summary.timings["report_s"])
        tab_t.append(summary.timings["tables_s"])

    def whole():
        s = analyze(study)
        write_outputs(s, out)
    _, whole_t = _time(whole, args.repeat)

    # Baseline: pingouin's two-way rm_anova (GG-corrected, sphericity) on the same cell means.
    cells = [r.data.cell_means for r in summary.results]

    def baseline():
        for cm in cells:
            pg.rm_anova(cm, dv="value", within=["assistance", "task"], subject="participant",
                        correction=True, effsize="np2")
    _, base_t = _time(baseline, args.repeat)

    med = statistics.median
    n_trials = summary.aggregation.counts["included"]
    rows = [
        ("read_study (all sessions)", read_t),
        ("statistics: read + aggregate + ANOVA + post-hoc", stats_t),
        ("  baseline: pingouin rm_anova only", base_t),
        ("CSV tables", tab_t),
        ("figures (PNG + SVG)", fig_t),
        ("report.md + report.html", rep_t),
        ("whole analyze (figures included)", whole_t),
    ]
    result = {
        "benchmark": "analysis",
        "load_average_1min": round(os.getloadavg()[0], 2),
        "config": {"participants": args.participants, "cells": 6, "repetitions": args.repetitions,
                   "trials_analysed": n_trials, "measures": len(summary.results),
                   "repeat": args.repeat, "study_written_s": round(t_write, 3)},
        "median_s": {name.strip(): round(med(t), 4) for name, t in rows},
        "min_s": {name.strip(): round(min(t), 4) for name, t in rows},
        "ratio_statistics_to_pingouin": round(med(stats_t) / med(base_t), 2),
        "ratio_whole_to_statistics": round(med(whole_t) / med(stats_t), 2),
    }
    print(f"bench analysis: {args.participants} participants x 6 cells x {args.repetitions} "
          f"repetitions = {n_trials} trials, {len(summary.results)} measures, "
          f"median of {args.repeat} runs, load average {os.getloadavg()[0]:.1f}")
    print(f"{'stage':50s} {'median s':>9s} {'min s':>9s}")
    for name, t in rows:
        print(f"{name:50s} {med(t):9.3f} {min(t):9.3f}")
    print(f"statistics / pingouin baseline: {result['ratio_statistics_to_pingouin']}x "
          f"(ours adds HF, simple effects, Tukey and Holm families, descriptives); "
          f"whole / statistics: {result['ratio_whole_to_statistics']}x")
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2))
    if args.keep:
        print(f"study and report kept in {work}")
    return 0
