"""The `constraint-study` command line.

Each subcommand lives in the package that owns it, as a module with
`add_arguments(parser)` and `run(args) -> int`. Modules are imported only when
their subcommand runs, so a slow import (MuJoCo, viser) never slows the others
and `--help` works even before every package is installed.
"""
from __future__ import annotations

import argparse
import importlib
import sys

# name -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "serve": ("app.server_cli", "run a live session server (participant + experimenter pages)"),
    "simulate": ("app.simulate_study", "run a whole study headless with simulated participants"),
    "simulate-trial": ("app.simulate_trial", "run one headless trial and print its metrics"),
    "schedule": ("study.schedule_cli", "print the counterbalanced schedule of a protocol"),
    "check-protocol": ("study.check_cli", "validate a protocol file and summarise its design"),
    "analyze": ("analysis.cli", "RM-ANOVA, post-hoc tests, figures and report for a study"),
    "sweep": ("analysis.sweep", "offline algorithm sweeps (the paper's Fig. 3)"),
    "bench": ("benchmarks.cli", "benchmarks: kpca, tick, loop, analysis"),
}


def _load(name: str):
    module_name, _ = COMMANDS[name]
    try:
        return importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if exc.name and module_name.startswith(exc.name):
            raise SystemExit(f"constraint-study {name}: not available in this build ({module_name} missing)")
        raise


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="constraint-study", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (_, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if name == only:
            _load(name).add_arguments(p)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    command = next((a for a in argv if not a.startswith("-")), None)
    if command not in COMMANDS:
        build_parser().parse_args(argv or ["--help"])
        return 2
    args = build_parser(only=command).parse_args(argv)
    return int(_load(command).run(args) or 0)


if __name__ == "__main__":
    raise SystemExit(main())
