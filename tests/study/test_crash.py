"""Crash safety: a headless session (study.runner with its deterministic stand-in
trial) runs in a child process and is SIGKILLed at 20 random moments. After each
kill, resume completes the session; every trial completed before the kill is still
there byte for byte, and no trial is recorded twice.

The killed children are forked from the test process (already imported, so a round
takes a fraction of a second); one end-to-end run of `python -m study.runner` and
its --resume checks the command line the same way."""
from __future__ import annotations

import csv
import io
import json
import multiprocessing
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from study.runner import StandInTrial, run_session
from study.storage import read_study

ROOT = Path(__file__).resolve().parents[2]
TOML = """
version = 1
[study]
name = "crash"
[design]
factors = { assistance = ["none", "c1"], task = ["line", "arc"] }
[levels.assistance.c1]
assistance = { confidence = "c1" }
[breaks]
every = 2
[questionnaire]
nasa_tlx = true
[training]
trials = 1
"""
TICKS, SLEEP = 12, 0.003          # ~40 ms per stand-in trial
IGNORE = {"started_at", "ended_at", "attempt"}   # wall-clock times and attempt numbers differ by design


def runner(proto: Path, data: Path, pid: str, resume: Path | None = None) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "study.runner", "--participant", pid, "--data", str(data), "--index", "0",
           "--ticks", str(TICKS), "--tick-sleep", str(SLEEP)]
    cmd += ["--resume", str(resume)] if resume else [str(proto)]
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    return subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def _child(proto, data, pid, resume):
    run_session(None if resume else proto, pid, data, StandInTrial(ticks=TICKS, sleep_s=SLEEP),
                resume=resume, participant_index=0)


class Forked:
    """A forked headless session with the Popen methods the test uses."""

    def __init__(self, proto: Path, data: Path, pid: str, resume: Path | None = None):
        self.p = multiprocessing.get_context("fork").Process(target=_child, args=(proto, data, pid, resume))
        self.p.start()

    def poll(self):
        return self.p.exitcode

    def send_signal(self, sig):
        os.kill(self.p.pid, sig)

    def wait(self, timeout=None):
        self.p.join(timeout)
        return self.p.exitcode

    @property
    def returncode(self):
        return self.p.exitcode


def wait_for(path: Path, proc, timeout: float = 30.0) -> None:
    end = time.monotonic() + timeout
    while not path.exists():
        if proc.poll() is not None:
            raise AssertionError("runner exited before creating its session")
        assert time.monotonic() < end, "runner did not create its session"
        time.sleep(0.002)


def kept_rows(sdir: Path) -> dict[int, bytes]:
    """Whole lines of trials.csv for trials that finished (not aborted), by trial index."""
    data = (sdir / "trials.csv").read_bytes()
    data = data[: data.rfind(b"\n") + 1]
    lines = data.splitlines(keepends=True)
    header = lines[0].decode().strip().split(",")
    out: dict[int, bytes] = {}
    for line in lines[1:]:
        row = dict(zip(header, next(csv.reader(io.StringIO(line.decode())))))
        if row["status"] != "aborted":
            assert int(row["trial_index"]) not in out, f"trial {row['trial_index']} recorded twice"
            out[int(row["trial_index"])] = line
    return out


def fields(line: bytes, header: list[str]) -> dict[str, str]:
    row = dict(zip(header, next(csv.reader(io.StringIO(line.decode())))))
    return {k: v for k, v in row.items() if k not in IGNORE}


def test_sigkill_at_20_random_moments_then_resume(tmp_path):
    proto = tmp_path / "crash.toml"
    proto.write_text(TOML)
    rng = random.Random(20240613)

    # reference: the same session, never interrupted
    ref_data = tmp_path / "ref"
    p = Forked(proto, ref_data, "REF")
    wait_for(ref_data / "crash/REF/s01/session.json", p)
    t_created = time.monotonic()
    assert p.wait(60) == 0
    span = time.monotonic() - t_created
    ref = ref_data / "crash/REF/s01"
    schedule = [t["trial_index"] for t in json.loads((ref / "session.json").read_text())["schedule"]]
    ref_rows = kept_rows(ref)
    header = (ref / "trials.csv").read_text().splitlines()[0].split(",")
    assert sorted(ref_rows) == schedule

    kills = mid_trial = late = 0
    k = -1
    while kills < 20:
        k += 1
        data = tmp_path / f"run{k}"
        pid = f"P{k:02d}"
        sdir = data / "crash" / pid / "s01"
        p = Forked(proto, data, pid)
        wait_for(sdir / "session.json", p)
        time.sleep(rng.uniform(0, span * 0.9))
        p.send_signal(signal.SIGKILL)
        p.wait(30)
        if p.returncode == 0:          # the machine sped up and the session beat the kill:
            late += 1                  # draw kill moments from a shorter window from now on
            span *= 0.8
            assert late <= 30, "the kill came after the session had ended in 30 rounds"
            continue
        assert p.returncode == -signal.SIGKILL
        kills += 1
        before = kept_rows(sdir)
        before_ticks = {i: (sdir / f"timeseries/trial_{i:03d}.csv").read_bytes() for i in before}
        running = [i for i in schedule if i not in before and (sdir / f"timeseries/trial_{i:03d}.csv").exists()]
        mid_trial += bool(running)

        # every few rounds the resume is killed too, then resumed again
        def status() -> str:
            return json.loads((sdir / "session.json").read_text())["status"]
        if k % 5 == 4 and status() != "completed":
            p = Forked(proto, data, pid, resume=sdir)
            time.sleep(rng.uniform(0, span * 0.5))
            p.send_signal(signal.SIGKILL)
            p.wait(30)
        # a kill after the final status was written leaves nothing to resume (and resume says so)
        if status() != "completed":
            p = Forked(proto, data, pid, resume=sdir)
            assert p.wait(60) == 0, "resume failed"

        after = kept_rows(sdir)                 # raises if any trial was recorded twice
        assert sorted(after) == schedule, f"round {k}: trials {sorted(after)} != schedule {schedule}"
        text = (sdir / "trials.csv").read_bytes()
        for i, line in before.items():
            assert after[i] == line and text.count(line) == 1, f"round {k}: row of trial {i} changed"
            assert (sdir / f"timeseries/trial_{i:03d}.csv").read_bytes() == before_ticks[i]
        for i in schedule:                      # redone trials repeat the reference exactly
            assert (sdir / f"timeseries/trial_{i:03d}.csv").read_bytes() == \
                (ref / f"timeseries/trial_{i:03d}.csv").read_bytes(), f"round {k}: ticks of trial {i}"
            assert fields(after[i], header) == {**fields(ref_rows[i], header), "participant": pid}
        if running:                             # the interrupted trial is recorded as aborted, ticks kept
            i = running[0]
            assert (sdir / f"timeseries/trial_{i:03d}_aborted1.csv").exists()
        meta = json.loads((sdir / "session.json").read_text())
        assert meta["status"] == "completed"
        for line in (sdir / "events.jsonl").read_text().splitlines():
            json.loads(line)                    # every event line is whole
        d = read_study(data)
        assert d.problems == [], d.problems
        assert (d.trials.status != "aborted").sum() == len(schedule)
    assert kills == 20
    assert mid_trial >= 5, f"only {mid_trial} kills landed inside a trial; the kill window is off"


def test_command_line_runner_and_resume(tmp_path):
    """The same through `python -m study.runner`: kill mid-session, resume, compare."""
    proto = tmp_path / "crash.toml"
    proto.write_text(TOML)
    data = tmp_path / "data"
    sdir = data / "crash/P01/s01"
    p = runner(proto, data, "P01")
    wait_for(sdir / "timeseries/trial_002.csv", p)          # inside the third trial
    p.send_signal(signal.SIGKILL)
    p.wait(30)
    assert p.returncode == -signal.SIGKILL
    before = kept_rows(sdir)
    assert 0 in before and 1 in before
    p = runner(proto, data, "P01", resume=sdir)
    out, err = p.communicate(timeout=60)
    assert p.returncode == 0, err.decode()
    assert out.decode().strip() == str(sdir)
    after = kept_rows(sdir)
    assert all(after[i] == line for i, line in before.items())
    assert json.loads((sdir / "session.json").read_text())["status"] == "completed"
    p = runner(proto, data, "P01")                           # a second session is refused
    out, err = p.communicate(timeout=60)
    assert p.returncode == 2 and b"already has a session" in err
