"""`constraint-study check-protocol FILE...`: validate protocol files.

Errors name the file, the key path and what was expected (exit 2); a valid file
gets a summary of its design (exit 0)."""
from __future__ import annotations

import argparse
import math
import sys

from rich.console import Console
from rich.table import Table

from study.protocol import Protocol, ProtocolError, load_protocol, participants_multiple
from study.schedule import build_schedule


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("files", nargs="+", metavar="FILE", help="protocol TOML file(s)")
    parser.add_argument("--quiet", "-q", action="store_true", help="print only errors")


def summary(p: Protocol, out: Console) -> None:
    m, d = p.model, p.model.design
    out.print(f"[bold]{p.path}[/bold]: valid  (study [bold]{p.name}[/bold]"
              + (f", {m.study.title}" if m.study.title else "") + ")")
    factors = " x ".join(f"{f} ({', '.join(lv)})" for f, lv in d.factors.items())
    out.print(f"  design: {factors} = {len(p.conditions)} conditions, within subjects"
              + (f"; blocked by {', '.join(d.block_by)}" if d.block_by else ""))
    need = participants_multiple(m)
    cb = f"{d.counterbalance}" + (f" within blocks, blocks ordered by {d.block_order}" if d.block_by else "")
    balance = f"balanced for multiples of {need} participants" if need else "seeded random orders"
    planned = f"; planned {d.participants}" if d.participants else ""
    out.print(f"  counterbalancing: {cb}; {balance}{planned}")
    spec = build_schedule(p, 0)
    main = [s for s in spec if s.block == "main"]
    practice = len(spec) - len(main)
    out.print(f"  session: {practice} practice + {len(main)} main trials ({d.repetitions} per condition, "
              f"{d.repetition_order}), {sum(s.break_after for s in spec)} break(s)"
              + (f" of at least {m.breaks.min_s:g} s" if m.breaks.min_s else ""))
    upper = sum(s.time_limit_s for s in spec) / 60
    out.print(f"  time limits: {sorted({s.time_limit_s for s in main})} s per trial; at most "
              f"{math.ceil(upper)} min of driving")
    q = m.questionnaire
    items = [f"{it.id} ({it.points}-point)" for it in q.likert] + (["raw NASA-TLX"] if q.nasa_tlx else [])
    out.print(f"  questionnaire: {', '.join(items) or 'none'}, "
              f"{'after every trial' if q.ask == 'every_trial' else 'after the last repetition of a condition'}")
    out.print(f"  control: v_max {m.control.v_max:g} m/s, deadzone {m.control.deadzone:g}, "
              f"sensitivity {m.control.sensitivity:g}; overlays: {', '.join(m.display.overlays) or 'none'}")
    shared = m.assistance.model_dump(exclude_none=True)
    t = Table(show_edge=False, pad_edge=False)
    for col in ("condition", "task", "assistance (beyond the shared table)", "degradation"):
        t.add_column(col)
    for c in p.conditions:
        extra = {k: v for k, v in c.assistance.items() if shared.get(k) != v}
        deg = ", ".join(f"{k}={v:g}" for k, v in c.degradation.items() if v) or "-"
        t.add_row(c.id, c.task, ", ".join(f"{k}={v}" for k, v in extra.items()) or "-", deg)
    out.print("  shared assistance: " + (", ".join(f"{k}={v}" for k, v in shared.items()) or "defaults"))
    out.print(t)
    for w in p.warnings:
        out.print(f"  [yellow]warning:[/yellow] {w}")


def run(args: argparse.Namespace) -> int:
    out = Console(width=None if sys.stdout.isatty() else 160, highlight=False)
    failed = False
    for f in args.files:
        try:
            p = load_protocol(f)
        except ProtocolError as exc:
            failed = True
            print(f"{f}: {len(exc.errors)} error(s)", file=sys.stderr)
            print(exc, file=sys.stderr)
            continue
        if not args.quiet:
            summary(p, out)
    return 2 if failed else 0
