"""`constraint-study analyze data/<study> --out reports/<study>`.

Reads every session of a study through the storage reader and writes
anova.csv, posthoc.csv, descriptives.csv, exclusions.csv, figures/ (PNG + SVG)
and report.md / report.html (self-contained) into --out.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from analysis.posthoc import ERRORS
from analysis.rm_anova import CORRECTIONS, AnalysisError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("study", help="study folder, data/<study>")
    parser.add_argument("--out", help="output folder (default: reports/<study>)")
    parser.add_argument("--posthoc-error", choices=ERRORS, default="pooled",
                        help="Tukey error term: 'pooled' = the matching RM-ANOVA error (textbook, "
                             "default); 'paired' = per-pair paired differences, df = n-1 (emmeans)")
    parser.add_argument("--correction", choices=CORRECTIONS, default="auto",
                        help="sphericity correction reported in the sentences: 'auto' = "
                             "Greenhouse-Geisser when Mauchly's test is significant (default)")
    parser.add_argument("--alpha", type=float, default=0.05, help="significance level (0.05)")
    parser.add_argument("--simple-effects", metavar="FACTOR",
                        help="factor compared within each level of the others "
                             "(default: the first factor that is not 'task')")
    parser.add_argument("--measures", nargs="+", metavar="COLUMN",
                        help="trials.csv columns to analyse (default: time, deviation, rating, "
                             "NASA-TLX scales, whichever are present)")
    parser.add_argument("--factors", nargs="+", metavar="FACTOR",
                        help="within-subject factors (default: session.json 'factors')")
    parser.add_argument("--levels", nargs="+", metavar="FACTOR=L1,L2",
                        help="level order for tables and figures (default: the protocol's)")
    parser.add_argument("--min-participants", type=int, default=2,
                        help="fewest complete participants a measure needs (default 2)")
    parser.add_argument("--exclude", nargs="+", metavar="PID", default=[],
                        help="participants to leave out (named in the report)")
    parser.add_argument("--exclude-simulated", action="store_true",
                        help="leave out sessions marked simulated (a mixed pilot + real folder)")
    parser.add_argument("--error-bars", choices=("se", "within"), default="se",
                        help="figure error bars: 'se' = +-1 SE between participants (default, as "
                             "the paper); 'within' = Cousineau-Morey within-subject SE")
    parser.add_argument("--no-figures", action="store_true", help="skip the figures")


def run(args: argparse.Namespace) -> int:
    from analysis.run import analyze, parse_levels, write_outputs
    from analysis.stats import Options

    if not 0 < args.alpha < 1:
        print(f"analyze: --alpha must be between 0 and 1, got {args.alpha}", file=sys.stderr)
        return 2
    out = Path(args.out) if args.out else Path("reports") / Path(args.study).resolve().name
    opt = Options(correction=args.correction, posthoc_error=args.posthoc_error, alpha=args.alpha,
                  simple_factor=args.simple_effects, min_participants=args.min_participants,
                  error_bars=args.error_bars)
    try:
        summary = analyze(args.study, opt, measures=args.measures,
                          levels=parse_levels(args.levels), factors=args.factors,
                          exclude=args.exclude, drop_simulated=args.exclude_simulated)
        write_outputs(summary, out, figures=not args.no_figures)
    except AnalysisError as exc:
        print(f"analyze: {exc}", file=sys.stderr)
        return 2
    for line in _console_summary(summary):
        print(line)
    print(f"wrote {out}/report.html, report.md, anova.csv, posthoc.csv, descriptives.csv, "
          f"exclusions.csv" + ("" if args.no_figures else ", figures/"))
    return 0


def _console_summary(summary):
    from analysis import apa
    yield (f"{summary.study}: {len(summary.participants)} participants, "
           f"{summary.aggregation.counts['included']} trials analysed")
    for res in summary.results:
        for _, r in res.anova[res.anova["kind"] != "simple"].iterrows():
            yield f"  {res.data.measure.column:22s} {r['effect']:28s} {apa.effect_sentence(r)}"
    for m, why in summary.failures.items():
        yield f"  {m}: not analysed - {why}"
    for p in summary.problems:
        yield f"  reader: {p}"
