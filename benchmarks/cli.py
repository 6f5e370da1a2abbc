"""`constraint-study bench NAME`: dispatch to benchmarks/bench_NAME.py.

Each benchmark module has `add_arguments(parser)` and `run(args) -> int`, prints
a readable table and, with --json, writes the same numbers as JSON.
"""
from __future__ import annotations

import argparse
import importlib
import pkgutil

import benchmarks


def _names() -> list[str]:
    return sorted(m.name[len("bench_"):] for m in pkgutil.iter_modules(benchmarks.__path__)
                  if m.name.startswith("bench_"))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("name", choices=_names() or None, help="which benchmark")
    parser.add_argument("rest", nargs=argparse.REMAINDER, help="options of that benchmark")


def run(args: argparse.Namespace) -> int:
    module = importlib.import_module(f"benchmarks.bench_{args.name}")
    p = argparse.ArgumentParser(prog=f"constraint-study bench {args.name}")
    module.add_arguments(p)
    return int(module.run(p.parse_args(args.rest)) or 0)
