"""Session storage (writer) and the study reader.

Layout, per session: data/<study>/<participant>/<session>/
    session.json              replaced atomically (temp file, fsync, rename)
    events.jsonl              append-only, one os.write per event, fsync at trial boundaries
    trials.csv                one row per finished or aborted trial, appended, never rewritten
    timeseries/trial_NNN.csv  one row per tick, one os.write per row
An aborted attempt's timeseries is renamed to trial_NNN_abortedK.csv (K = attempt), so
trial_NNN.csv is always the latest attempt. Rows go out in single os.write calls, so a
SIGKILL leaves at most one torn last line; `repair()` cuts it off on resume and the
reader skips it and says so.
"""
from __future__ import annotations

import csv
import fcntl
import io
import json
import math
import os
import re
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

import numpy as np

ID_RE = re.compile(r"^[A-Za-z0-9_-]{1,32}$")
TLX_COLUMNS = ["tlx_mental", "tlx_physical", "tlx_temporal", "tlx_performance", "tlx_effort", "tlx_frustration"]
TICK_REQUIRED = ["tick", "t_s", "c1", "c2", "c3", "c", "deviation_m", "input_age_ms", "paused"]
TICK_VECTORS = ["u", "s", "s_user", "proj", "target"]
STATUSES = ("completed", "timeout", "aborted")


class StorageError(ValueError):
    pass


class SessionExists(StorageError):
    pass


def validate_id(value: str, what: str = "participant ID") -> str:
    """IDs become directory names: letters, digits, '-' and '_', 1-32 characters."""
    if not isinstance(value, str) or not ID_RE.fullmatch(value) or value in (".", ".."):
        raise StorageError(f"{what} {value!r}: expected 1-32 letters, digits, '-' or '_' "
                           "(no spaces, dots or slashes)")
    return value


def trial_columns(factors: Iterable[str], likert_ids: Iterable[str] = ("intelligence",)) -> list[str]:
    """trials.csv columns (docs/CONTRACTS.md). A factor named 'task' shares the task column."""
    ratings = ["rating_intelligence"] + [f"rating_{i}" for i in likert_ids if i != "intelligence"]
    return (["participant", "session", "trial_index", "block", "condition"]
            + [f for f in factors if f != "task"]
            + ["task", "repetition", "position", "attempt", "status", "duration_s", "mean_deviation_m",
               "max_deviation_m", "goal_reached"] + ratings + TLX_COLUMNS
            + ["tlx_raw", "simulated", "started_at", "ended_at"])


def timeseries_name(trial_index: int, aborted_attempt: int | None = None) -> str:
    if aborted_attempt is None:
        return f"trial_{trial_index:03d}.csv"
    return f"trial_{trial_index:03d}_aborted{aborted_attempt}.csv"


def _cell(v: Any, bool_int: bool = False) -> str:
    if v is None:
        return ""
    if isinstance(v, (bool, np.bool_)):
        return ("1" if v else "0") if bool_int else ("true" if v else "false")
    if isinstance(v, (float, np.floating)):
        v = float(v)
        return "" if math.isnan(v) else repr(v)
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    return str(v)


def _csv_line(values: list[str]) -> bytes:
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow(values)
    return buf.getvalue().encode("utf-8")


def _append(path: Path, data: bytes, sync: bool = False) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    try:
        os.write(fd, data)
        if sync:
            os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_json_atomic(path: Path, obj: Any) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    data = json.dumps(obj, indent=2, allow_nan=False, default=_json_default).encode("utf-8") + b"\n"
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    _fsync_dir(path.parent)


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"{type(o).__name__} is not JSON serialisable")


def _json_safe(o: Any) -> Any:
    """NaN/inf become None so events.jsonl stays strict JSON."""
    if isinstance(o, dict):
        return {str(k): _json_safe(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_json_safe(v) for v in o]
    if isinstance(o, (float, np.floating)):
        return float(o) if math.isfinite(o) else None
    if isinstance(o, np.generic):
        return o.item()
    return o


# ---------------------------------------------------------------- writer
class TickWriter:
    """Writes one trial's tick records; columns are the first record's keys, in order."""

    def __init__(self, path: Path):
        self.path = path
        try:
            self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)   # never overwrite
        except FileExistsError:
            raise StorageError(f"{path}: already exists; a recorded trial is never rewritten") from None
        self.columns: list[str] | None = None   # from the first row; later rows fill/ignore by name

    @staticmethod
    def flatten(record: dict[str, Any]) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for k, v in record.items():
            if isinstance(v, (np.ndarray, list, tuple)):
                for i, x in enumerate(np.ravel(np.asarray(v, dtype=float))):
                    out[f"{k}_{i}"] = x
            else:
                out[k] = v
        return out

    def write(self, record: dict[str, Any]) -> None:
        flat = self.flatten(record)
        data = b""
        if self.columns is None:
            self.columns = list(flat)
            data = _csv_line(self.columns)
        data += _csv_line([_cell(flat.get(c), bool_int=True) for c in self.columns])
        os.write(self._fd, data)

    def close(self, sync: bool = True) -> None:
        if self._fd >= 0:
            if sync:
                os.fsync(self._fd)
            os.close(self._fd)
            self._fd = -1


class SessionStore:
    """The files of one session directory."""

    def __init__(self, root: Path):
        self.root = Path(root)
        self.session_json = self.root / "session.json"
        self.events = self.root / "events.jsonl"
        self.trials = self.root / "trials.csv"
        self.timeseries = self.root / "timeseries"

    @classmethod
    def create(cls, data_dir: str | Path, study: str, participant: str, session: str,
               columns: list[str]) -> "SessionStore":
        validate_id(participant)
        validate_id(session, "session ID")
        pdir = Path(data_dir) / study / participant
        if pdir.is_dir() and any((p / "session.json").exists() for p in pdir.iterdir() if p.is_dir()):
            existing = sorted(p.name for p in pdir.iterdir() if (p / "session.json").exists())
            raise SessionExists(f"participant {participant!r} already has a session in {pdir} "
                                f"({', '.join(existing)}); resume it with --resume {pdir / existing[-1]} "
                                "or choose another participant ID")
        root = pdir / session
        root.mkdir(parents=True, exist_ok=True)
        (root / "timeseries").mkdir(exist_ok=True)
        store = cls(root)
        if not store.trials.exists():
            _append(store.trials, _csv_line(columns), sync=True)
        return store

    def lock(self) -> None:
        """Hold an exclusive lock on the session for this process (released on close or
        death), so two servers or runners can never write one session at once."""
        if getattr(self, "_lock_fd", -1) >= 0:
            return
        fd = os.open(self.root / ".lock", os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise StorageError(f"{self.root}: the session is open in another process or session object; "
                               "close it first") from None
        self._lock_fd = fd

    def unlock(self) -> None:
        fd = getattr(self, "_lock_fd", -1)
        if fd >= 0:
            os.close(fd)        # closing the descriptor releases the flock
            self._lock_fd = -1

    def write_session(self, meta: dict[str, Any]) -> None:
        write_json_atomic(self.session_json, meta)

    def read_session(self) -> dict[str, Any]:
        try:
            return json.loads(self.session_json.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise StorageError(f"{self.session_json}: not found; expected a session directory "
                               "data/<study>/<participant>/<session>") from None
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise StorageError(f"{self.session_json}: not valid JSON ({exc})") from None

    def append_event(self, event: dict[str, Any], sync: bool = False) -> None:
        line = json.dumps(_json_safe(event), allow_nan=False, separators=(",", ":"), default=_json_default)
        _append(self.events, line.encode("utf-8") + b"\n", sync=sync)

    def append_trial(self, columns: list[str], row: dict[str, Any]) -> bytes:
        unknown = set(row) - set(columns)
        if unknown:
            raise StorageError(f"{self.trials}: unknown columns {sorted(unknown)}")
        line = _csv_line([_cell(row.get(c)) for c in columns])
        _append(self.trials, line, sync=True)
        return line

    def open_ticks(self, trial_index: int) -> TickWriter:
        self.timeseries.mkdir(exist_ok=True)
        return TickWriter(self.timeseries / timeseries_name(trial_index))

    def retire_ticks(self, trial_index: int, attempt: int) -> Path | None:
        """Rename an aborted attempt's timeseries out of the way of the redo."""
        src = self.timeseries / timeseries_name(trial_index)
        if not src.exists():
            return None
        dst = self.timeseries / timeseries_name(trial_index, attempt)
        os.replace(src, dst)
        _fsync_dir(self.timeseries)
        return dst

    def trial_rows(self) -> list[dict[str, str]]:
        text = self.trials.read_text(encoding="utf-8") if self.trials.exists() else ""
        if text and not text.endswith("\n"):
            text = text[: text.rfind("\n") + 1]
        return list(csv.DictReader(io.StringIO(text)))

    def repair(self) -> list[str]:
        """Cut a torn last line off trials.csv and events.jsonl (only an unfinished write)."""
        done = []
        for path in (self.trials, self.events):
            if not path.exists():
                continue
            data = path.read_bytes()
            if data and not data.endswith(b"\n"):
                keep = data.rfind(b"\n") + 1
                with open(path, "r+b") as f:
                    f.truncate(keep)
                    os.fsync(f.fileno())
                done.append(f"{path.name}: removed a torn last line of {len(data) - keep} bytes")
        return done


# ---------------------------------------------------------------- reader
@dataclass
class StudyData:
    trials: Any                               # pandas DataFrame
    sessions: list[dict[str, Any]]
    factors: list[str]
    problems: list[str]
    dirs: dict[tuple[str, str], Path] = field(default_factory=dict)

    def ticks(self, participant: str, session: str, trial_index: int, attempt: int | None = None):
        """One trial's tick table (the latest attempt, or an aborted attempt by number)."""
        key = (participant, session)
        if key not in self.dirs:
            raise KeyError(f"no session {session!r} of participant {participant!r} in this study")
        ts = self.dirs[key] / "timeseries"
        name = timeseries_name(int(trial_index))
        if attempt and (ts / timeseries_name(int(trial_index), attempt)).exists():
            name = timeseries_name(int(trial_index), attempt)   # an aborted attempt
        df, problems = read_ticks(ts / name)
        self.problems.extend(p for p in problems if p not in self.problems)
        return df


def read_ticks(path: str | Path):
    """Load a timeseries CSV; returns (DataFrame, problems). Missing required columns raise."""
    import pandas as pd

    path = Path(path)
    if not path.exists():
        raise StorageError(f"{path}: timeseries file not found")
    data = path.read_bytes()
    problems = []
    if data and not data.endswith(b"\n"):
        cut = data.rfind(b"\n") + 1
        problems.append(f"{path}: last line truncated ({len(data) - cut} bytes), ignored")
        data = data[:cut]
    if not data:
        raise StorageError(f"{path}: empty; expected a header line and one row per tick")
    df = pd.read_csv(io.BytesIO(data))
    missing = [c for c in TICK_REQUIRED if c not in df.columns]
    missing += [f"{v}_0" for v in TICK_VECTORS if f"{v}_0" not in df.columns]
    if missing:
        raise StorageError(f"{path}: missing tick columns {missing}; expected the tick record of "
                           "docs/CONTRACTS.md")
    bad = [c for c in df.columns if df[c].dtype == object]
    if bad:
        problems.append(f"{path}: non-numeric values in columns {bad}")
    df.attrs["problems"] = problems
    return df, problems


_INT = ("trial_index", "repetition", "position", "attempt")
_FLOAT = ("duration_s", "mean_deviation_m", "max_deviation_m", "tlx_raw", *TLX_COLUMNS)
_BOOL = {"true": True, "false": False, "True": True, "False": False, "1": True, "0": False}


def _session_dirs(path: Path) -> list[Path]:
    if (path / "session.json").exists():
        return [path]
    return sorted(p.parent for p in path.rglob("session.json"))


def read_study(path: str | Path) -> StudyData:
    """Load every session under `path` (a study, participant or session directory)."""
    import pandas as pd

    path = Path(path)
    if not path.is_dir():
        raise StorageError(f"{path}: not a directory; expected data/<study> or a session directory")
    problems: list[str] = []
    sessions, frames, dirs = [], [], {}
    factors: list[str] | None = None
    for sdir in _session_dirs(path):
        store = SessionStore(sdir)
        try:
            meta = store.read_session()
        except StorageError as exc:
            problems.append(str(exc))
            continue
        sessions.append(meta)
        f = list(meta.get("factors", []))
        if factors is None:
            factors = f
        elif f != factors:
            problems.append(f"{store.session_json}: factors {f} differ from {factors} of the first session")
        likert = [q.get("id") for q in (meta.get("protocol", {}).get("questionnaire", {}).get("likert") or [])]
        expected = trial_columns(f, likert or ("intelligence",))
        rows = _read_trials(store.trials, expected, problems)
        key = (meta.get("participant"), meta.get("session"))
        if key in dirs:
            problems.append(f"{sdir}: participant {key[0]!r} session {key[1]!r} also in {dirs[key]}; "
                            "read one study directory at a time")
        dirs[key] = sdir
        for r in rows:
            if r.get("participant") != meta.get("participant") or r.get("session") != meta.get("session"):
                problems.append(f"{store.trials}: row of trial {r.get('trial_index')} names participant "
                                f"{r.get('participant')!r} session {r.get('session')!r}, but the folder holds "
                                f"{meta.get('participant')!r} {meta.get('session')!r}")
        _check_session(store, meta, rows, problems)
        frames.extend(rows)
    columns = trial_columns(factors or [])
    df = pd.DataFrame(frames)
    if df.empty:
        df = pd.DataFrame(columns=columns)
    for c in _INT:
        if c in df:
            df[c] = pd.array(df[c], dtype="Int64")
    for c in _FLOAT:
        if c in df:
            df[c] = df[c].astype(float)
    for c in [c for c in df.columns if c.startswith("rating_")]:
        df[c] = df[c].astype(float)
    for c in ("goal_reached", "simulated"):
        if c in df:
            df[c] = pd.array(df[c], dtype="boolean")
    for c in ("started_at", "ended_at"):
        if c in df:
            df[c] = pd.to_datetime(df[c], utc=True, errors="coerce", format="ISO8601")
    return StudyData(df, sessions, factors or [], problems, dirs)


def _read_trials(path: Path, expected: list[str], problems: list[str]) -> list[dict[str, Any]]:
    if not path.exists():
        problems.append(f"{path}: missing")
        return []
    data = path.read_bytes()
    if data and not data.endswith(b"\n"):
        cut = data.rfind(b"\n") + 1
        problems.append(f"{path}: last line truncated ({len(data) - cut} bytes), ignored")
        data = data[:cut]
    reader = csv.reader(io.StringIO(data.decode("utf-8", errors="replace")))
    header = next(reader, None)
    if header is None:
        problems.append(f"{path}: empty; expected a header line")
        return []
    missing = [c for c in expected if c not in header]
    if missing:
        problems.append(f"{path}: missing columns {missing}; expected {expected}")
        return []
    out = []
    for lineno, values in enumerate(reader, start=2):
        if len(values) != len(header):
            problems.append(f"{path}: line {lineno}: {len(values)} fields, expected {len(header)}; row ignored")
            continue
        row: dict[str, Any] = dict(zip(header, values))
        err = _convert(row)
        if err:
            problems.append(f"{path}: line {lineno}: {err}; row ignored")
            continue
        out.append(row)
    return out


def _convert(row: dict[str, Any]) -> str | None:
    for c, v in row.items():
        try:
            if c in _INT:
                row[c] = int(v)
            elif c in _FLOAT or c.startswith("rating_"):
                row[c] = float(v) if v != "" else math.nan
            elif c in ("goal_reached", "simulated"):
                row[c] = _BOOL[v] if v != "" else None
            elif c == "status" and v not in STATUSES:
                return f"status {v!r}, expected one of {', '.join(STATUSES)}"
            elif c in ("block",) and v not in ("practice", "main"):
                return f"block {v!r}, expected practice or main"
            elif v == "" and c not in ("participant", "session", "condition", "task"):
                row[c] = None
        except (ValueError, KeyError):
            kind = "an integer" if c in _INT else "a number" if c in _FLOAT or c.startswith("rating_") else \
                "true or false"
            return f"column {c}: {v!r} is not {kind}"
    return None


def _check_session(store: SessionStore, meta: dict, rows: list[dict], problems: list[str]) -> None:
    seen: dict[int, int] = {}
    for r in rows:
        if r["status"] != "aborted":
            seen[r["trial_index"]] = seen.get(r["trial_index"], 0) + 1
            if not (store.timeseries / timeseries_name(r["trial_index"])).exists():
                problems.append(f"{store.root}: trial {r['trial_index']} has no "
                                f"timeseries/{timeseries_name(r['trial_index'])}")
    for i, n in seen.items():
        if n > 1:
            problems.append(f"{store.trials}: trial {i} recorded {n} times")
    scheduled = {t["trial_index"] for t in meta.get("schedule", [])}
    skipped = set(meta.get("skipped", []))
    if meta.get("status") == "completed" and scheduled - set(seen) - skipped:
        problems.append(f"{store.root}: session marked completed but trials "
                        f"{sorted(scheduled - set(seen) - skipped)} have no row")
    extra = set(seen) - scheduled
    if scheduled and extra:
        problems.append(f"{store.trials}: trials {sorted(extra)} are not in the session's schedule")


def now_iso() -> str:
    t = time.time()
    return time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(t)) + f".{int(t % 1 * 1000):03d}Z"
