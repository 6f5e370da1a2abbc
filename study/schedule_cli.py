"""`constraint-study schedule PROTOCOL --participants N`: the counterbalanced orders
and their balance check (position counts, first-order carry-over counts)."""
from __future__ import annotations

import argparse
import json
import string
import sys
from pathlib import Path

import numpy as np

from rich.console import Console
from rich.table import Table

from study.protocol import ProtocolError, load_protocol, participants_multiple
from study.schedule import Balance, block_orders, build_schedule, design_balance


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("protocol", help="protocol TOML file")
    parser.add_argument("--participants", "-n", type=int, default=None,
                        help="number of participants (default: design.participants, else one cycle)")
    parser.add_argument("--first", type=int, default=0, help="index of the first participant (default 0)")
    parser.add_argument("--trials", type=int, metavar="INDEX", default=None,
                        help="also list every trial of the participant with this index")
    parser.add_argument("--json", metavar="FILE", help="write orders and balance counts as JSON")
    parser.add_argument("--csv", metavar="FILE", help="write every trial of every listed participant as CSV "
                        "(a run sheet)")


def _console() -> Console:
    return Console(width=None if sys.stdout.isatty() else 200, highlight=False)


def _codes(conditions: list[str]) -> dict[str, str]:
    letters = string.ascii_uppercase + string.ascii_lowercase
    return {c: (letters[i] if i < len(letters) else str(i)) for i, c in enumerate(conditions)}


def balance_tables(name: str, b: Balance) -> list[tuple[str, Table]]:
    code = _codes(b.conditions)
    pos = Table()
    pos.add_column("condition")
    for p in range(b.position_counts.shape[1]):
        pos.add_column(str(p + 1), justify="right")
    for c, row in zip(b.conditions, b.position_counts):
        pos.add_row(f"{code[c]} {c}", *map(str, row))
    carry = Table()
    carry.add_column("")
    for c in b.conditions:
        carry.add_column(code[c], justify="right")
    for c, row in zip(b.conditions, b.carryover_counts):
        carry.add_row(f"{code[c]} {c}", *[("-" if c == d else str(v)) for d, v in zip(b.conditions, row)])
    return [(f"{name}: position counts (rows: condition, columns: position)", pos),
            (f"{name}: first-order carry-over counts (rows: preceding, columns: following)", carry)]


def verdict(name: str, b: Balance) -> str:
    pc = b.position_counts
    n = len(b.conditions)
    off = b.carryover_counts[~np.eye(n, dtype=bool)] if n > 1 else pc.ravel()[:0]
    p_txt = (f"each condition {pc.min()}x in every position" if b.positions_balanced
             else f"NOT balanced (counts {pc.min()}-{pc.max()})")
    c_txt = ("no carry-over pairs (1 condition)" if n < 2 else
             f"each ordered pair {off.min()}x" if b.carryover_balanced
             else f"NOT balanced (pair counts {off.min()}-{off.max()})")
    return f"{name}: positions {p_txt}; carry-over {c_txt}"


def write_run_sheet(protocol, people: list[int], path: Path) -> None:
    import csv
    cols = ["participant_index", "trial_index", "block", "block_index", "condition", *protocol.factors,
            "task", "repetition", "position", "time_limit_s", "questionnaire", "break_after"]
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(dict.fromkeys(cols))          # dict: a factor named task appears once
        for p in people:
            for s in build_schedule(protocol, p):
                row = {"participant_index": p, "trial_index": s.trial_index, "block": s.block,
                       "block_index": s.block_index, "condition": s.condition,
                       **{k: v or "" for k, v in s.factors.items()}, "task": s.task,
                       "repetition": s.repetition, "position": s.position, "time_limit_s": s.time_limit_s,
                       "questionnaire": " ".join(q["id"] for q in s.questionnaire),
                       "break_after": "true" if s.break_after else "false"}
                w.writerow([row[c] for c in dict.fromkeys(cols)])


def run(args: argparse.Namespace) -> int:
    out = _console()
    try:
        protocol = load_protocol(args.protocol)
    except ProtocolError as exc:
        print(exc, file=sys.stderr)
        return 2
    need = participants_multiple(protocol.model)
    n = args.participants or protocol.model.design.participants or need or 12
    if n < 1 or args.first < 0:
        print("schedule: --participants must be >= 1 and --first >= 0", file=sys.stderr)
        return 2
    d = protocol.model.design
    people = list(range(args.first, args.first + n))
    out.print(f"[bold]{protocol.name}[/bold]  {len(protocol.conditions)} conditions, "
              f"{d.repetitions} repetition(s) ({d.repetition_order}), counterbalance: {d.counterbalance}"
              + (f", blocked by {', '.join(d.block_by)} (block order: {d.block_order})" if d.block_by else ""))
    table = Table(title=f"condition order for participants {people[0]}-{people[-1]}", title_justify="left")
    table.add_column("participant", justify="right")
    orders = {p: block_orders(protocol, p) for p in people}
    width = sum(len(b) for b in orders[people[0]])
    for i in range(width):
        table.add_column(str(i + 1))
    for p in people:
        cells = []
        for k, block in enumerate(orders[p]):
            cells += [f"[bold]{c}[/bold]" if (k % 2 and d.block_by) else c for c in block]
        table.add_row(str(p), *cells)
    out.print(table)
    if args.first == 0:
        bal = design_balance(protocol, n)
    else:  # balance of the listed participants only
        from study.schedule import balance
        bal = {"conditions": balance([sum(orders[p], []) for p in people], [c.id for c in protocol.conditions])}
    for name, b in bal.items():
        for title, t in balance_tables(name, b):
            out.print(title)
            out.print(t)
    for name, b in bal.items():
        out.print(verdict(name, b))
    ok = all(b.balanced for b in bal.values())
    if need and n % need:
        out.print(f"[yellow]note:[/yellow] this design balances for multiples of {need} participants; "
                  f"{n} is not one")
    elif need:
        out.print(("balanced" if ok else "[red]not balanced[/red]")
                  + f" for {n} participants (complete cycles of {need})")
    else:
        out.print(f"random orders: balance holds only on average; counts shown for these {n} participants")
    if args.trials is not None:
        tt = Table(title=f"trials of participant {args.trials}", title_justify="left")
        for col in ("trial", "block", "condition", "task", "rep", "pos", "limit s", "questions", "break"):
            tt.add_column(col)
        for s in build_schedule(protocol, args.trials):
            tt.add_row(str(s.trial_index), s.block, s.condition, s.task, str(s.repetition), str(s.position),
                       f"{s.time_limit_s:g}", ",".join(q["id"] for q in s.questionnaire) or "-",
                       "yes" if s.break_after else "")
        out.print(tt)
    if args.csv:
        write_run_sheet(protocol, people, Path(args.csv))
    if args.json:
        doc = {"study": protocol.name, "protocol": str(args.protocol), "participants": people,
               "orders": {str(p): orders[p] for p in people},
               "balance": {k: {"conditions": b.conditions, "position_counts": b.position_counts.tolist(),
                               "carryover_counts": b.carryover_counts.tolist(),
                               "positions_balanced": b.positions_balanced,
                               "carryover_balanced": b.carryover_balanced} for k, b in bal.items()},
               "participants_multiple": need}
        Path(args.json).write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    return 0
