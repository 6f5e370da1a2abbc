"""`constraint-study simulate`: a whole study headless, simulated participants, live code path.

    constraint-study simulate --protocol protocols/study1_single_constraint.toml \\
        --participants 12 --seed 0 --out data/sim-study1 [--jobs 2]
    constraint-study simulate --resume data/sim-study1      # finish an interrupted run
    constraint-study analyze data/sim-study1

Each participant is a different simulated person (app.pilot.SimulatedParticipant,
drawn from --seed and the participant's index) run through study.runner.run_session:
the same session machine, storage and control tick as a live session, every file
marked simulated. One process per participant, --jobs at a time.

--set SECTION.KEY=VALUE edits the protocol before the run (e.g. --set
assistance.variant=remedies); the protocol actually used is written to
OUT/protocol.toml, and the run's settings and timings to OUT/simulation.json.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import sys
import time
import tomllib
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

SETTINGS = "simulation.json"
PROTOCOL_COPY = "protocol.toml"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--protocol", type=Path, help="protocol TOML (not needed with --resume)")
    p.add_argument("--participants", type=int, default=None,
                   help="number of simulated participants (default: the protocol's design.participants, else 12)")
    p.add_argument("--seed", type=int, default=0, help="draws the simulated people and their noise (default 0)")
    p.add_argument("--out", type=Path, help="output folder; sessions go to OUT/<study>/<participant>/s01")
    p.add_argument("--jobs", type=int, default=2, help="participants simulated in parallel (default 2)")
    p.add_argument("--resume", type=Path, metavar="OUT",
                   help="continue a run in OUT: finished sessions are kept, unfinished ones resumed")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override a protocol value, VALUE in TOML syntax (repeatable), "
                        "e.g. assistance.variant=remedies or assistance.window=60")
    p.add_argument("--complacent", action="store_true",
                   help="operators turn complacent once they feel assistance (the paper's observation)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


# ---------------------------------------------------------------- protocol edits
def _toml_value(text: str) -> str:
    try:
        tomllib.loads(f"v = {text}")
        return text
    except tomllib.TOMLDecodeError:
        return json.dumps(text)      # a bare word is a string


def apply_sets(text: str, sets: list[str]) -> str:
    """Set SECTION.KEY = VALUE in a protocol's TOML text (a key on one line; new keys and
    tables are added). Raises ValueError naming the malformed item."""
    lines = text.splitlines()
    for item in sets:
        m = re.fullmatch(r"\s*([A-Za-z0-9_.]+)\.([A-Za-z0-9_]+)\s*=(.*)", item, re.S)
        if not m:
            raise ValueError(f"--set {item!r}: expected SECTION.KEY=VALUE, e.g. assistance.variant=remedies")
        section, key, value = m.group(1), m.group(2), _toml_value(m.group(3).strip())
        header = re.compile(rf"^\s*\[\s*{re.escape(section)}\s*\]\s*(#.*)?$")
        start = next((i for i, ln in enumerate(lines) if header.match(ln)), None)
        if start is None:
            lines += ["", f"[{section}]", f"{key} = {value}"]
            continue
        end = next((i for i in range(start + 1, len(lines)) if lines[i].lstrip().startswith("[")), len(lines))
        keyre = re.compile(rf"^\s*{re.escape(key)}\s*=")
        hit = next((i for i in range(start + 1, end) if keyre.match(lines[i])), None)
        if hit is None:
            lines.insert(start + 1, f"{key} = {value}")
        else:
            lines[hit] = f"{key} = {value}"
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------- one participant
def participant_id(index: int) -> str:
    return f"P{index + 1:02d}"


class Stopped(Exception):
    """Raised in a worker when the user stopped the run (Ctrl-C): the session stays resumable."""


def _ignore_sigint() -> None:
    # Ctrl-C reaches every process of the group; only the main process acts on it
    import signal
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # one BLAS thread per worker: the workers already use the cores
    from threadpoolctl import threadpool_limits
    threadpool_limits(1)


def _run_participant(protocol_path: str, out: str, index: int, seed: int, complacent: bool,
                     resume: str | None, queue, stop=None) -> dict:
    """Worker: one whole session. Returns its path, profile and wall time."""
    from app.pilot import SimulatedParticipant
    from study.runner import run_session

    t0 = time.perf_counter()
    person = SimulatedParticipant(index, seed, complacent=complacent)

    def trial_fn(spec, tick_sink):
        if stop is not None and stop.is_set():
            raise Stopped("stopped by the user; continue with --resume")
        summary = person.trial_fn(spec, tick_sink)
        if queue is not None:
            queue.put(1)
        return summary

    def answer_fn(spec, summary, rng):
        import numpy as np
        return person.answer_fn(spec, summary, np.random.default_rng([seed, index, spec.trial_index, 2]))

    path = run_session(None if resume else protocol_path, participant_id(index), out, trial_fn,
                       resume=resume, simulated=True, seed=seed, answer_fn=answer_fn,
                       participant_index=index)
    return {"index": index, "participant": participant_id(index), "session": str(path),
            "wall_s": time.perf_counter() - t0, "profile": person.profile.to_dict(),
            "operator": person.params.to_dict(), "rater": vars(person.rater)}


def _session_status(study_dir: Path, pid: str) -> tuple[Path | None, str | None, int]:
    """(session dir, status, trials recorded) of a participant's s01 session, if any."""
    sdir = study_dir / pid / "s01"
    sj = sdir / "session.json"
    if not sj.exists():
        return None, None, 0
    try:
        meta = json.loads(sj.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{sj}: unreadable ({exc}); move the folder away to re-run this participant") from None
    done = 0
    trials = sdir / "trials.csv"
    if trials.exists():
        done = max(0, sum(1 for ln in trials.read_text(encoding="utf-8").splitlines() if ln.strip()) - 1)
    return sdir, meta.get("status"), done


# ---------------------------------------------------------------- the command
def run(args: argparse.Namespace) -> int:
    from study.protocol import ProtocolError, load_protocol, parse_protocol, participants_multiple
    from study.schedule import build_schedule

    def fail(msg: str) -> int:
        print(f"simulate: {msg}", file=sys.stderr)
        return 2

    if args.jobs < 1:
        return fail(f"--jobs: expected an integer >= 1, got {args.jobs}")
    if args.resume is not None:
        out = args.resume
        settings_path = out / SETTINGS
        if not settings_path.exists():
            return fail(f"--resume {out}: no {SETTINGS} there; expected the --out folder of an earlier run")
        try:
            settings = json.loads(settings_path.read_text(encoding="utf-8"))
            n, seed, complacent = int(settings["participants"]), int(settings["seed"]), bool(settings["complacent"])
        except (OSError, ValueError, KeyError, TypeError) as exc:
            return fail(f"{settings_path}: unreadable settings ({exc!r})")
        protocol_file = out / PROTOCOL_COPY
    else:
        if args.protocol is None or args.out is None:
            return fail("--protocol and --out are needed (or --resume OUT)")
        out, seed, complacent = args.out, args.seed, args.complacent
        if out.exists() and ((out / SETTINGS).exists() or any(out.rglob("session.json"))):
            return fail(f"{out} already holds a simulated study; use --resume {out} to finish it "
                        f"or choose another --out")
        try:
            text = args.protocol.read_text(encoding="utf-8")
        except OSError as exc:
            return fail(f"--protocol {args.protocol}: cannot read ({exc})")
        try:
            text = apply_sets(text, args.sets)
        except ValueError as exc:
            return fail(str(exc))
        if args.sets:
            text = f"# derived from {args.protocol} with --set {' --set '.join(args.sets)}\n" + text
        out.mkdir(parents=True, exist_ok=True)
        protocol_file = out / PROTOCOL_COPY
        protocol_file.write_text(text, encoding="utf-8")
        settings = {"protocol_source": str(args.protocol), "sets": args.sets, "seed": seed,
                    "complacent": complacent}
    try:
        protocol = load_protocol(protocol_file)
    except ProtocolError as exc:
        return fail(str(exc))
    if args.resume is None:
        n = args.participants if args.participants is not None else (protocol.model.design.participants or 12)
        if n < 1:
            return fail(f"--participants: expected an integer >= 1, got {n}")
        settings["participants"] = n
    need = participants_multiple(protocol.model)
    if need and n % need:
        print(f"simulate: note: {n} participants do not balance this design (needs a multiple of {need})",
              file=sys.stderr)

    study_dir = out / protocol.name
    todo, total, done = [], 0, 0
    for i in range(n):
        trials = len(build_schedule(protocol, i))
        total += trials
        try:
            sdir, status, recorded = _session_status(study_dir, participant_id(i))
        except ValueError as exc:
            return fail(str(exc))
        if status == "completed" or (status is not None and status != "in_progress"):
            done += trials
            continue
        done += recorded
        todo.append((i, str(sdir) if sdir is not None else None))
    settings.update(protocol=str(protocol_file), study=protocol.name, started_at=time.time())
    (out / SETTINGS).write_text(json.dumps(settings, indent=2), encoding="utf-8")

    results, errors = [], []
    t0 = time.perf_counter()
    jobs = min(args.jobs, max(1, len(todo)))
    print(f"simulate: {protocol.name}, {n} participants ({len(todo)} to run), {jobs} processes -> {study_dir}")
    interrupted = False
    with _progress(total, done, args.no_progress) as (bar, queue, stop):
        with ProcessPoolExecutor(max_workers=jobs, initializer=_ignore_sigint) as pool:
            futs = {pool.submit(_run_participant, str(protocol_file), str(out), i, seed, complacent, r, queue,
                                stop): i for i, r in todo}
            pending = set(futs)
            while pending:
                try:
                    for f in as_completed(pending):
                        pending.discard(f)
                        try:
                            results.append(f.result())
                        except Stopped:
                            pass
                        except Exception as exc:  # noqa: BLE001 - reported, the others go on
                            errors.append(f"{participant_id(futs[f])}: {exc!r}")
                except KeyboardInterrupt:
                    # let each running participant finish its trial, start no more
                    if not interrupted:
                        print("\nsimulate: stopping after the trials in progress ...", file=sys.stderr)
                    interrupted = True
                    stop.set()
                    for f in list(pending):
                        if f.cancel():
                            pending.discard(f)
    wall = time.perf_counter() - t0
    # a resumed run keeps what earlier runs recorded about the participants it did not re-run
    people = {r["index"]: r for r in settings.get("participants_run", [])}
    people.update({r["index"]: r for r in results})
    runs = settings.get("runs", []) + [{"wall_s": wall, "jobs": jobs, "participants": len(results),
                                        "finished_at": time.time(), "errors": errors}]
    settings.update(wall_s=wall, jobs=jobs, finished_at=time.time(), runs=runs,
                    participants_run=[people[i] for i in sorted(people)], errors=errors)
    (out / SETTINGS).write_text(json.dumps(settings, indent=2), encoding="utf-8")
    _report(results, wall, jobs)
    for e in errors:
        print(f"simulate: error: {e}", file=sys.stderr)
    if interrupted:
        print(f"simulate: interrupted; continue with: constraint-study simulate --resume {out}", file=sys.stderr)
        return 130
    print(f"next: constraint-study analyze {out}")
    return 1 if errors else 0


def _report(results: list[dict], wall: float, jobs: int) -> None:
    parts = ("physics", "ik", "inference", "operator", "other")
    tot = {k: sum(r["profile"]["seconds"].get(k, 0.0) for r in results) for k in parts}
    ticks = sum(r["profile"]["ticks"] for r in results)
    busy = sum(tot.values())
    print(f"wall time {wall:.1f} s for {len(results)} participants ({jobs} processes), {ticks} ticks")
    if busy > 0:
        print("time inside trials, all processes:")
        for k in parts:
            print(f"  {k:10s} {tot[k]:8.1f} s  {100 * tot[k] / busy:5.1f} %  "
                  f"{1000 * tot[k] / max(ticks, 1):6.3f} ms/tick")


class _Bar:
    def __init__(self, bar, queue):
        self.bar, self.queue = bar, queue

    def drain(self) -> None:
        """Count the finished trials reported so far (called from one thread only)."""
        import queue as q
        n = 0
        while True:
            try:
                self.queue.get_nowait()
            except q.Empty:
                break
            n += 1
        if n and self.bar is not None:
            self.bar.update(n)


class _progress:
    """tqdm bar over trials, fed by the workers through a manager queue."""

    def __init__(self, total: int, done: int, off: bool):
        self.total, self.done, self.off = total, done, off

    def __enter__(self):
        import threading
        from multiprocessing.managers import SyncManager

        from tqdm import tqdm
        self.manager = SyncManager()
        self.manager.start(_ignore_sigint)
        self.queue = self.manager.Queue()
        self.stop = self.manager.Event()
        self.tq = None if self.off else tqdm(total=self.total, initial=self.done, unit="trial",
                                             file=sys.stderr, dynamic_ncols=True)
        self.bar = _Bar(self.tq, self.queue)
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._pump, daemon=True)
        self._t.start()
        return self.bar, self.queue, self.stop

    def _pump(self) -> None:
        while not self._stop.wait(0.2):
            self.bar.drain()

    def __exit__(self, *exc):
        self._stop.set()
        self._t.join()
        self.bar.drain()          # the pump has stopped: this thread is the only reader
        if self.tq is not None:
            self.tq.close()
        self.manager.shutdown()
        return False
