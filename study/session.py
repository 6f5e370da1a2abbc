"""The session state machine, shared by the live server and the headless runner.

    consent -> instructions -> [trial_instructions -> ready -> running -> questionnaire]*
            -> (break ->) ... -> done
    any state but done -> paused -> back;  ready/running/questionnaire -> abort -> redo or skip

Drivers call methods (`consent`, `proceed`, `start_trial`, `tick`, `finish_trial`,
`submit_answers`, `pause`, `unpause`, `abort_trial`, `end_session`); each transition
is one event in events.jsonl. A method called in the wrong state, or with bad
data, raises `SessionError` and changes nothing. The machine knows nothing of
browsers or robots: the driver runs the trial and passes ticks and a summary.
"""
from __future__ import annotations

import enum
import math
import threading
import time
from importlib import metadata
from pathlib import Path
from typing import Any, Callable

import numpy as np

from study.protocol import Protocol, load_protocol, protocol_from_dict
from study.schedule import TrialSpec, build_schedule
from study.storage import (SessionExists, SessionStore, StorageError, TLX_COLUMNS, now_iso,
                           timeseries_name, trial_columns, validate_id)


class SessionError(ValueError):
    pass


class State(str, enum.Enum):
    CONSENT = "consent"
    INSTRUCTIONS = "instructions"
    TRIAL_INSTRUCTIONS = "trial_instructions"
    READY = "ready"
    RUNNING = "running"
    QUESTIONNAIRE = "questionnaire"
    BREAK = "break"
    PAUSED = "paused"
    DONE = "done"


ALLOWED: dict[State, tuple[str, ...]] = {
    State.CONSENT: ("consent", "pause", "end_session"),
    State.INSTRUCTIONS: ("proceed", "pause", "end_session"),
    State.TRIAL_INSTRUCTIONS: ("proceed", "pause", "abort_trial", "end_session"),
    State.READY: ("start_trial", "pause", "abort_trial", "end_session"),
    State.RUNNING: ("tick", "finish_trial", "pause", "abort_trial", "end_session"),
    State.QUESTIONNAIRE: ("submit_answers", "pause", "abort_trial", "end_session"),
    State.BREAK: ("proceed", "pause", "end_session"),
    State.PAUSED: ("unpause", "abort_trial", "end_session"),
    State.DONE: (),
}
FINAL = ("completed", "withdrawn", "ended")


def software_version() -> str:
    try:
        return metadata.version("constraint-study")
    except metadata.PackageNotFoundError:
        return "unknown"


def _finite(v: Any, what: str, lo: float = 0.0, allow_missing: bool = False) -> float | None:
    if v is None and allow_missing:
        return None
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.integer, np.floating)):
        raise SessionError(f"{what}: a number expected, got {v!r}")
    v = float(v)
    if math.isnan(v) and allow_missing:
        return None
    if not math.isfinite(v) or v < lo:
        raise SessionError(f"{what}: a finite number >= {lo} expected, got {v!r}")
    return v


def check_summary(summary: Any) -> dict[str, Any]:
    """The trial summary a driver reports: duration_s, mean/max_deviation_m, goal_reached, status."""
    if not isinstance(summary, dict):
        raise SessionError(f"trial summary: a dict expected, got {type(summary).__name__}")
    status = summary.get("status", "completed")
    if status not in ("completed", "timeout"):
        raise SessionError(f"trial summary.status: 'completed' or 'timeout' expected, got {status!r}"
                           " (use abort_trial to abort)")
    goal = summary.get("goal_reached", False)
    if not isinstance(goal, (bool, np.bool_)):
        raise SessionError(f"trial summary.goal_reached: true or false expected, got {goal!r}")
    return {"status": status, "goal_reached": bool(goal),
            "duration_s": _finite(summary.get("duration_s"), "trial summary.duration_s"),
            "mean_deviation_m": _finite(summary.get("mean_deviation_m"), "trial summary.mean_deviation_m",
                                        allow_missing=True),
            "max_deviation_m": _finite(summary.get("max_deviation_m"), "trial summary.max_deviation_m",
                                       allow_missing=True)}


def check_answers(items: list[dict[str, Any]], answers: Any) -> dict[str, float]:
    """Validate questionnaire answers keyed by column (rating_<id>, tlx_<scale>)."""
    if not isinstance(answers, dict):
        raise SessionError(f"answers: a dict of column -> value expected, got {type(answers).__name__}")
    out: dict[str, float] = {}
    expected: dict[str, tuple[str, float, float]] = {}
    for it in items:
        if it["kind"] == "likert":
            expected[it["column"]] = ("likert", 1, it["points"])
        else:
            for s in it["scales"]:
                expected[s["column"]] = ("tlx", s["min"], s["max"])
    unknown = sorted(set(answers) - set(expected))
    if unknown:
        raise SessionError(f"answers: unknown item {unknown[0]!r}; expected {', '.join(expected)}")
    for col, (kind, lo, hi) in expected.items():
        if col not in answers:
            raise SessionError(f"answers.{col}: missing; expected a value from {lo} to {hi}")
        v = answers[col]
        if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.integer, np.floating)) \
                or not math.isfinite(float(v)) or not lo <= float(v) <= hi:
            raise SessionError(f"answers.{col}: a value from {lo} to {hi} expected, got {v!r}")
        if kind == "likert" and float(v) != int(v):
            raise SessionError(f"answers.{col}: a whole number from {lo} to {hi} expected, got {v!r}")
        out[col] = int(v) if kind == "likert" else float(v)
    if all(c in out for c in TLX_COLUMNS):
        out["tlx_raw"] = float(np.mean([out[c] for c in TLX_COLUMNS]))
    return out


class Session:
    """One participant's session. Build with `Session.create` or `Session.resume`."""

    def __init__(self, store: SessionStore, meta: dict[str, Any], protocol: Protocol,
                 clock: Callable[[], float] = time.time):
        self.store = store
        self.meta = meta
        self.protocol = protocol
        self.schedule = [TrialSpec.from_dict(d) for d in meta["schedule"]]
        likert = [q.id for q in protocol.model.questionnaire.likert]
        self.columns = trial_columns(protocol.factors, likert)
        self.clock = clock
        self.state = State.CONSENT
        self.cursor = 0                 # index into schedule of the current trial
        self.attempt = 1
        self.paused_from: State | None = None
        self._ticks = None
        self._started_at: str | None = None
        self._summary: dict[str, Any] | None = None
        self._break_since = 0.0
        self._listeners: list[Callable[[dict], None]] = []
        self._lock = threading.RLock()

    # ------------------------------------------------------------ construction
    @classmethod
    def create(cls, protocol: Protocol | str | Path, participant: str, data_dir: str | Path, *,
               participant_index: int | None = None, session: str = "s01", seed: int = 0,
               simulated: bool = False, clock: Callable[[], float] = time.time) -> "Session":
        if not isinstance(protocol, Protocol):
            protocol = load_protocol(protocol)
        validate_id(participant)
        validate_id(session, "session ID")
        study_dir = Path(data_dir) / protocol.name
        if participant_index is None:   # next in rotation: participants already in this study
            participant_index = sum(1 for p in study_dir.glob("*/*/session.json")) if study_dir.is_dir() else 0
        if not isinstance(participant_index, int) or participant_index < 0:
            raise SessionError(f"participant index: a non-negative integer expected, got {participant_index!r}")
        schedule = build_schedule(protocol, participant_index)
        likert = [q.id for q in protocol.model.questionnaire.likert]
        store = SessionStore.create(data_dir, protocol.name, participant, session,
                                    trial_columns(protocol.factors, likert))
        store.lock()
        if store.session_json.exists():    # another process created it since the check above
            store.unlock()
            raise SessionExists(f"participant {participant!r} already has a session in {store.root}; "
                                f"resume it with --resume {store.root}")
        t = now_iso()
        meta = {"study": protocol.name, "participant": participant, "session": session,
                "participant_index": participant_index, "protocol": protocol.raw,
                "protocol_toml": protocol.text, "protocol_sha256": protocol.sha256,
                "protocol_path": str(protocol.path), "factors": protocol.factors,
                "conditions": [c.id for c in protocol.conditions],
                "schedule": [s.to_dict() for s in schedule], "seed": seed,
                "software_version": software_version(), "simulated": bool(simulated),
                "created_at": t, "updated_at": t, "consented_at": None, "status": "in_progress",
                "skipped": [], "resumes": 0}
        store.write_session(meta)
        s = cls(store, meta, protocol, clock)
        s._event("session_created", None, State.CONSENT, participant_index=participant_index,
                 trials=len(schedule), sync=True)
        return s

    @classmethod
    def resume(cls, session_dir: str | Path, *, protocol_path: str | Path | None = None,
               clock: Callable[[], float] = time.time) -> "Session":
        store = SessionStore(Path(session_dir))
        meta = store.read_session()
        if meta.get("status") in FINAL:
            raise SessionError(f"{store.session_json}: session is already {meta['status']}; nothing to resume")
        store.lock()                       # before any repair: nobody else may be writing
        try:
            return cls._resume(store, protocol_path, clock)
        except BaseException:
            store.unlock()
            raise

    @classmethod
    def _resume(cls, store: SessionStore, protocol_path, clock) -> "Session":
        meta = store.read_session()        # re-read under the lock
        if meta.get("status") in FINAL:
            raise SessionError(f"{store.session_json}: session is already {meta['status']}; nothing to resume")
        repairs = store.repair()
        protocol = protocol_from_dict(meta["protocol"], f"{store.session_json} (protocol copy)",
                                      meta.get("protocol_toml", ""))
        s = cls(store, meta, protocol, clock)
        notes: dict[str, Any] = {"repairs": repairs}
        if protocol_path is not None:
            current = load_protocol(protocol_path)
            if current.sha256 != meta.get("protocol_sha256"):
                notes["protocol_changed"] = (f"{protocol_path} differs from the copy in session.json; "
                                             "the session continues with its stored copy")
        rows = store.trial_rows()
        done = {int(r["trial_index"]) for r in rows if r["status"] != "aborted"} | set(meta.get("skipped", []))
        s.cursor = next((i for i, t in enumerate(s.schedule) if t.trial_index not in done), len(s.schedule))
        meta["resumes"] = int(meta.get("resumes", 0)) + 1
        if s.cursor < len(s.schedule):
            spec = s.schedule[s.cursor]
            aborted = sum(1 for r in rows if int(r["trial_index"]) == spec.trial_index)
            interrupted = aborted + 1
            ts = store.timeseries
            if (ts / timeseries_name(spec.trial_index)).exists() or \
                    (ts / timeseries_name(spec.trial_index, interrupted)).exists():
                # the crash hit this attempt while it ran: keep its ticks, record it aborted
                store.retire_ticks(spec.trial_index, interrupted)
                s.attempt = interrupted
                s._write_row(spec, "aborted", None, {})
                notes["interrupted_trial"] = spec.trial_index
                aborted += 1
            s.attempt = aborted + 1
        state = (State.CONSENT if not meta.get("consented_at")
                 else State.INSTRUCTIONS if not rows and s.cursor == 0 else State.TRIAL_INSTRUCTIONS)
        if s.cursor >= len(s.schedule):
            state = State.DONE
            meta["status"] = "completed"
        s.state = state
        meta["updated_at"] = now_iso()
        store.write_session(meta)
        s._event("session_resumed", None, state, sync=True, **notes)
        if state == State.DONE:
            store.unlock()
        return s

    # ------------------------------------------------------------ queries
    @property
    def current(self) -> TrialSpec | None:
        return self.schedule[self.cursor] if self.cursor < len(self.schedule) else None

    @property
    def progress(self) -> dict[str, int]:
        """Trials done so far (by position in the schedule), overall and in the main block."""
        main = [t for t in self.schedule if t.block == "main"]
        return {"trial": self.cursor, "total": len(self.schedule),
                "main_done": sum(1 for t in self.schedule[: self.cursor] if t.block == "main"),
                "main_total": len(main)}

    def break_left_s(self) -> float:
        """Seconds until a break may be left (breaks.min_s); 0 outside breaks."""
        if self.state != State.BREAK and self.paused_from != State.BREAK:
            return 0.0
        return max(0.0, self.protocol.model.breaks.min_s - (self.clock() - self._break_since))

    @property
    def pending_summary(self) -> dict[str, Any] | None:
        """The summary of the trial whose questionnaire is open (None otherwise)."""
        return dict(self._summary) if self._summary else None

    @property
    def path(self) -> Path:
        return self.store.root

    def allowed(self) -> tuple[str, ...]:
        return ALLOWED[self.state]

    def subscribe(self, fn: Callable[[dict], None]) -> None:
        """fn(event) after every event, e.g. to push state to a browser."""
        self._listeners.append(fn)

    # ------------------------------------------------------------ transitions
    def consent(self, agreed: bool) -> None:
        with self._lock:
            self._require("consent")
            if not isinstance(agreed, bool):
                raise SessionError(f"consent: true or false expected, got {agreed!r}")
            if not agreed:
                self._finish("withdrawn", "consent", agreed=False)
                return
            self.meta["consented_at"] = now_iso()
            self._save()
            self._event("consent", self.state, State.INSTRUCTIONS, agreed=True)

    def proceed(self, force: bool = False) -> None:
        """Continue from an instructions screen or a break."""
        with self._lock:
            self._require("proceed")
            if self.state == State.INSTRUCTIONS:
                nxt = State.TRIAL_INSTRUCTIONS if self.current else State.DONE
                if nxt == State.DONE:
                    self._finish("completed", "proceed")
                    return
                self._event("proceed", self.state, nxt)
            elif self.state == State.TRIAL_INSTRUCTIONS:
                self._event("proceed", self.state, State.READY)
            else:  # break
                left = self.break_left_s()
                if left > 0 and not force:
                    raise SessionError(f"proceed: the break lasts {left:.0f} s more (breaks.min_s)")
                self._event("break_ended", self.state, State.TRIAL_INSTRUCTIONS)

    def start_trial(self) -> TrialSpec:
        with self._lock:
            self._require("start_trial")
            spec = self.current
            self._ticks = self.store.open_ticks(spec.trial_index)
            self._started_at = now_iso()
            self._summary = None
            self._event("trial_started", self.state, State.RUNNING, sync=True)
            return spec

    def tick(self, record: dict[str, Any]) -> None:
        """Log one tick record (allowed while running, also while paused during a trial)."""
        with self._lock:
            if not (self.state == State.RUNNING or
                    (self.state == State.PAUSED and self.paused_from == State.RUNNING)):
                raise SessionError(f"tick: no trial is running (state {self.state.value!r})")
            if not isinstance(record, dict) or not record:
                raise SessionError(f"tick: a non-empty dict expected, got {type(record).__name__}")
            self._ticks.write(record)

    def finish_trial(self, summary: dict[str, Any]) -> None:
        with self._lock:
            self._require("finish_trial")
            clean = check_summary(summary)
            extra = {k: v for k, v in summary.items() if k not in clean and isinstance(v, (int, float, str, bool))}
            self._close_ticks()
            self._summary = clean
            spec = self.current
            # no fsync here: the ticks were just fsynced and the trial row (fsynced) follows
            nxt = State.QUESTIONNAIRE if spec.questionnaire else self.state
            self._event("trial_finished", self.state, nxt, **clean, **({"extra": extra} if extra else {}))
            if not spec.questionnaire:
                self._record_and_advance({})

    def submit_answers(self, answers: dict[str, Any]) -> None:
        with self._lock:
            self._require("submit_answers")
            clean = check_answers(self.current.questionnaire, answers)
            self._event("answers", self.state, self.state, answers=clean)
            self._record_and_advance(clean)

    def pause(self, reason: str = "experimenter") -> None:
        with self._lock:
            self._require("pause")
            self.paused_from = self.state
            self._event("paused", self.state, State.PAUSED, reason=str(reason)[:200])

    def unpause(self) -> None:
        with self._lock:
            self._require("unpause")
            back, self.paused_from = self.paused_from, None
            self._event("unpaused", self.state, back)

    def abort_trial(self, reason: str = "experimenter", redo: bool = True) -> None:
        """Abort the current trial: recorded as aborted, then run again (redo) or skipped."""
        with self._lock:
            self._require("abort_trial")
            spec = self.current
            self._abort_current(reason)
            self.paused_from = None
            if redo:
                self._event("trial_aborted", self.state, State.TRIAL_INSTRUCTIONS, reason=str(reason)[:200],
                            redo=True, aborted_attempt=self.attempt - 1, sync=True)
            else:
                self.meta.setdefault("skipped", []).append(spec.trial_index)
                self._save()
                self._event("trial_aborted", self.state, self.state, reason=str(reason)[:200], redo=False,
                            aborted_attempt=self.attempt - 1, sync=True)
                self._advance(spec)

    def end_session(self, reason: str = "experimenter") -> None:
        """Stop early; a trial in progress is recorded as aborted."""
        with self._lock:
            self._require("end_session")
            if self._ticks is not None or self._summary is not None:
                self._abort_current(reason)
            self._finish("ended", "end_session", reason=str(reason)[:200])

    def log(self, type: str, **fields: Any) -> None:
        """A free event (disconnect, error, note...); does not change state."""
        with self._lock:
            self._event(str(type)[:64], self.state, self.state, **fields)

    def close(self) -> None:
        """Close files and release the session lock (resume can then reopen it)."""
        with self._lock:
            if self._ticks is not None:
                self._ticks.close()
                self._ticks = None
            self.store.unlock()

    # ------------------------------------------------------------ internals
    def _require(self, action: str) -> None:
        if action not in ALLOWED[self.state]:
            raise SessionError(f"{action}: not allowed in state {self.state.value!r} "
                               f"(allowed: {', '.join(ALLOWED[self.state]) or 'nothing, the session is done'})")
        if action == "abort_trial" and self.state == State.PAUSED and self.paused_from not in (
                State.TRIAL_INSTRUCTIONS, State.READY, State.RUNNING, State.QUESTIONNAIRE):
            raise SessionError("abort_trial: no trial in progress")

    def _event(self, type: str, frm: State | None, to: State, sync: bool = False, **fields: Any) -> None:
        spec = self.current
        ev = {"t": self.clock(), "type": type, "from": frm.value if frm else None, "to": to.value,
              "trial_index": spec.trial_index if spec else None, "attempt": self.attempt if spec else None,
              **fields}
        self.state = to
        self.store.append_event(ev, sync=sync)
        for fn in list(self._listeners):
            try:
                fn(ev)
            except Exception as exc:  # a broken listener must not stop the session
                self.store.append_event({"t": self.clock(), "type": "listener_error", "error": repr(exc)[:300]})

    def _close_ticks(self) -> None:
        if self._ticks is not None:
            self._ticks.close(sync=True)
            self._ticks = None

    def _abort_current(self, reason: str) -> None:
        spec = self.current
        started = self._ticks is not None or self._summary is not None
        self._close_ticks()
        if started:
            self.store.retire_ticks(spec.trial_index, self.attempt)
            self._write_row(spec, "aborted", self._summary, {})
            self.attempt += 1
        self._summary = None

    def _write_row(self, spec: TrialSpec, status: str, summary: dict | None, answers: dict) -> None:
        row = {"participant": self.meta["participant"], "session": self.meta["session"],
               "trial_index": spec.trial_index, "block": spec.block, "condition": spec.condition,
               **{f: spec.factors.get(f) for f in self.protocol.factors if f != "task"},
               "task": spec.task, "repetition": spec.repetition, "position": spec.position,
               "attempt": self.attempt, "status": status, "simulated": bool(self.meta["simulated"]),
               "started_at": self._started_at, "ended_at": now_iso()}
        if summary:
            row.update({k: summary[k] for k in ("duration_s", "mean_deviation_m", "max_deviation_m",
                                                "goal_reached")})
            if status != "aborted":
                row["status"] = summary["status"]
        row.update(answers)
        self.store.append_trial(self.columns, row)

    def _record_and_advance(self, answers: dict) -> None:
        spec = self.current
        self._write_row(spec, self._summary["status"], self._summary, answers)
        self._summary = None
        self._event("trial_recorded", self.state, self.state, sync=True)
        self._advance(spec)   # session.json is not rewritten per trial: resume reads trials.csv

    def _advance(self, spec: TrialSpec) -> None:
        self.cursor += 1
        self.attempt = 1
        self._started_at = None
        if self.current is None:
            self._finish("completed", "session_done")
        elif spec.break_after:
            self._break_since = self.clock()
            self._event("break_started", self.state, State.BREAK, min_s=self.protocol.model.breaks.min_s)
        else:
            self._event("next_trial", self.state, State.TRIAL_INSTRUCTIONS)

    def _finish(self, status: str, type: str, **fields: Any) -> None:
        self._close_ticks()
        self.meta["status"] = status
        self.meta["ended_at"] = self.meta["updated_at"] = now_iso()
        self._save()
        self._event(type, self.state, State.DONE, status=status, sync=True, **fields)
        self.store.unlock()

    def _save(self) -> None:
        try:
            self.store.write_session(self.meta)
        except (OSError, TypeError, ValueError) as exc:
            raise StorageError(f"{self.store.session_json}: cannot write ({exc})") from exc
