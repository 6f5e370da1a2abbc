"""Headless session driver: runs a whole session through the session machine.

`run_session(protocol_path, participant, data_dir, trial_fn, ...)` creates (or, with
`resume=`, continues) a session and drives it as a participant would: consent,
instructions, each trial, questionnaire, breaks. `trial_fn(spec, tick_sink)` runs
one trial, calls tick_sink(record) every tick and returns the summary dict. The
robot's trial_fn lives in app/; `StandInTrial` below is a deterministic stand-in
that writes realistic tick records, used by the crash test and for dry runs.

    python -m study.runner protocols/demo.toml --participant P01 --data data
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from study.schedule import TrialSpec
from study.session import Session, State
from study.storage import SessionStore

TrialFn = Callable[[TrialSpec, Callable[[dict], None]], dict]
AnswerFn = Callable[[TrialSpec, dict, np.random.Generator], dict]


def simulated_answers(spec: TrialSpec, summary: dict, rng: np.random.Generator) -> dict:
    """Stand-in questionnaire answers: the rating falls with the trial's mean deviation."""
    out: dict[str, Any] = {}
    dev = summary.get("mean_deviation_m") or 0.0
    for item in spec.questionnaire:
        if item["kind"] == "likert":
            top = item["points"]
            out[item["column"]] = int(np.clip(round(top - 100.0 * dev + rng.normal(0, 0.7)), 1, top))
        else:
            for s in item["scales"]:
                out[s["column"]] = float(np.clip(5 * round(rng.normal(40, 15) / 5), 0, 100))
    return out


class StandInTrial:
    """A deterministic stand-in for a robot trial (no robot): a point driven along a
    straight path with a noisy stick, reaching the goal unless the noise holds it back. Ticks follow the tick record of CONTRACTS.md.
    The output depends only on (seed, trial_index), so a redone trial repeats exactly."""

    def __init__(self, ticks: int = 30, dt: float = 1 / 30, sleep_s: float = 0.0, seed: int = 0):
        self.ticks, self.dt, self.sleep_s, self.seed = ticks, dt, sleep_s, seed

    def __call__(self, spec: TrialSpec, tick_sink: Callable[[dict], None]) -> dict:
        rng = np.random.default_rng([self.seed, spec.trial_index])
        v_max = float(spec.control.get("v_max", 0.08))
        c_fixed = 0.0 if spec.assistance.get("confidence", "none") == "none" else 0.5
        s = np.zeros(2)
        goal_x = 0.8 * v_max * self.ticks * self.dt
        devs = []
        for k in range(self.ticks):
            u = np.clip(np.array([1.0, 0.0]) + rng.normal(0, 0.4, 2), -1, 1)
            s_user = s + v_max * u * self.dt
            proj = np.array([s_user[0], 0.0])
            target = (1 - c_fixed) * s_user + c_fixed * proj
            s = target
            devs.append(abs(s[1]))
            tick_sink({"tick": k, "t_s": round(k * self.dt, 6), "u": u, "s": s, "s_user": s_user,
                       "proj": proj, "target": target, "c1": c_fixed, "c2": 1.0, "c3": c_fixed, "c": c_fixed,
                       "deviation_m": abs(s[1]), "input_age_ms": 0.0, "paused": 0})
            if self.sleep_s:
                time.sleep(self.sleep_s)
        reached = bool(s[0] >= goal_x)
        return {"duration_s": self.ticks * self.dt, "mean_deviation_m": float(np.mean(devs)),
                "max_deviation_m": float(np.max(devs)), "goal_reached": reached,
                "status": "completed" if reached else "timeout"}


def run_session(protocol_path: str | Path | None, participant: str, data_dir: str | Path, trial_fn: TrialFn, *,
                resume: str | Path | None = None, simulated: bool = True, seed: int = 0,
                answer_fn: AnswerFn = simulated_answers, participant_index: int | None = None,
                session: str = "s01", on_session: Callable[[Session], None] | None = None) -> Path:
    """Run (or resume) one session to the end; returns the session directory."""
    if resume is not None:
        owner = SessionStore(Path(resume)).read_session().get("participant")
        if owner != participant:
            raise ValueError(f"--resume {resume}: the session belongs to participant {owner!r}, "
                             f"not {participant!r}")
        sess = Session.resume(resume, protocol_path=protocol_path)
    else:
        if protocol_path is None:
            raise ValueError("protocol_path: a protocol file expected when not resuming")
        sess = Session.create(protocol_path, participant, data_dir, participant_index=participant_index,
                              session=session, seed=seed, simulated=simulated)
    if on_session:
        on_session(sess)
    try:
        while sess.state != State.DONE:
            st = sess.state
            if st == State.CONSENT:
                sess.consent(True)
            elif st in (State.INSTRUCTIONS, State.TRIAL_INSTRUCTIONS):
                sess.proceed()
            elif st == State.BREAK:
                sess.proceed(force=simulated)
            elif st == State.READY:
                spec = sess.start_trial()
                try:
                    summary = trial_fn(spec, sess.tick)
                except Exception as exc:
                    sess.log("error", where="trial_fn", error=repr(exc)[:500])
                    sess.abort_trial(reason=f"trial_fn failed: {exc!r}"[:200], redo=True)
                    raise
                sess.finish_trial(summary)
            elif st == State.QUESTIONNAIRE:
                spec = sess.current
                rng = np.random.default_rng([seed, spec.trial_index, 1])
                sess.submit_answers(answer_fn(spec, sess.pending_summary or {}, rng))
            elif st == State.PAUSED:
                sess.unpause()
            else:  # pragma: no cover - every state is handled above
                raise RuntimeError(f"runner: unhandled state {st}")
    finally:
        sess.close()
    return sess.path


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m study.runner",
                                description="Run a headless session with the stand-in trial (no robot).")
    p.add_argument("protocol", nargs="?", help="protocol TOML (optional with --resume)")
    p.add_argument("--participant", required=True)
    p.add_argument("--data", default="data", help="data directory (default: data)")
    p.add_argument("--resume", help="session directory to continue")
    p.add_argument("--index", type=int, default=None, help="participant index in the counterbalancing")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--ticks", type=int, default=30, help="ticks per stand-in trial")
    p.add_argument("--tick-sleep", type=float, default=0.0, help="wall seconds per tick")
    a = p.parse_args(argv)
    trial = StandInTrial(ticks=a.ticks, sleep_s=a.tick_sleep, seed=a.seed)
    try:
        path = run_session(a.protocol, a.participant, a.data, trial, resume=a.resume, seed=a.seed,
                           participant_index=a.index)
    except (ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
