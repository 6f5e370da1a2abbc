"""Storage: the writer's file formats and guarantees, and the reader's tolerance
and reports on damaged or inconsistent study directories."""
from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from study.runner import StandInTrial, run_session
from study.storage import (SessionStore, StorageError, TickWriter, read_study, read_ticks, trial_columns,
                           validate_id, write_json_atomic)

TOML = """
version = 1
[study]
name = "mini"
[design]
factors = { assistance = ["none", "c1"], task = ["line", "arc"] }
[questionnaire]
nasa_tlx = true
[[questionnaire.likert]]
id = "intelligence"
prompt = "How intelligent was the robot?"
[[questionnaire.likert]]
id = "trust"
prompt = "How much did you trust the robot?"
[training]
trials = 1
"""


@pytest.fixture
def study(tmp_path):
    proto = tmp_path / "mini.toml"
    proto.write_text(TOML)
    data = tmp_path / "data"
    for i, pid in enumerate(["P01", "P02"]):
        run_session(proto, pid, data, StandInTrial(ticks=6, seed=i), participant_index=i, seed=i)
    return data / "mini"


def test_atomic_json_never_leaves_a_partial_file(tmp_path):
    path = tmp_path / "session.json"
    write_json_atomic(path, {"a": 1})
    with pytest.raises(ValueError):
        write_json_atomic(path, {"a": float("nan")})      # refused before anything is written
    assert json.loads(path.read_text()) == {"a": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["session.json"]


def test_tick_writer_flattens_vectors_and_formats_cells(tmp_path):
    w = TickWriter(tmp_path / "t.csv")
    w.write({"tick": 0, "s": np.array([0.1, 0.2]), "c": float("nan"), "paused": True, "note": None})
    w.write({"tick": 1, "s": [0.3, 1 / 3], "c": 0.5, "paused": False, "note": "x"})
    w.close()
    lines = (tmp_path / "t.csv").read_text().splitlines()
    assert lines == ["tick,s_0,s_1,c,paused,note", "0,0.1,0.2,,1,", f"1,0.3,{1/3!r},0.5,0,x"]
    assert float(lines[2].split(",")[2]) == 1 / 3                # floats round-trip exactly


def test_tick_writer_never_overwrites(tmp_path):
    (tmp_path / "t.csv").write_text("keep")
    with pytest.raises(StorageError, match="already exists"):
        TickWriter(tmp_path / "t.csv")
    assert (tmp_path / "t.csv").read_text() == "keep"


def test_events_are_strict_json_lines(tmp_path):
    store = SessionStore(tmp_path)
    store.append_event({"t": 1.0, "type": "x", "v": float("inf"), "a": np.float32(2.5), "arr": np.arange(2)})
    ev = json.loads(store.events.read_text())
    assert ev == {"t": 1.0, "type": "x", "v": None, "a": 2.5, "arr": [0, 1]}


def test_repair_cuts_only_a_torn_last_line(tmp_path):
    store = SessionStore(tmp_path)
    store.trials.write_bytes(b"a,b\n1,2\n3,")
    store.events.write_bytes(b'{"t":1}\n')
    assert store.repair() == ["trials.csv: removed a torn last line of 2 bytes"]
    assert store.trials.read_bytes() == b"a,b\n1,2\n" and store.events.read_bytes() == b'{"t":1}\n'
    assert store.repair() == []


def test_columns_follow_the_contract():
    cols = trial_columns(["assistance", "task"], ["intelligence", "trust"])
    assert cols[:6] == ["participant", "session", "trial_index", "block", "condition", "assistance"]
    assert cols.count("task") == 1
    assert cols.index("rating_trust") == cols.index("rating_intelligence") + 1
    assert cols[-2:] == ["started_at", "ended_at"] and "attempt" in cols


def test_validate_id():
    assert validate_id("P_01-a") == "P_01-a"
    for bad in ("../x", "/abs", "a b", "", "x" * 33, "P1\n"):
        with pytest.raises(StorageError):
            validate_id(bad)


def test_reader_loads_a_study_into_tidy_tables(study):
    d = read_study(study)
    assert d.problems == []
    assert d.factors == ["assistance", "task"]
    assert len(d.sessions) == 2
    t = d.trials
    assert len(t) == 2 * (1 + 4)
    assert set(t.participant) == {"P01", "P02"}
    assert t.trial_index.dtype == "Int64" and t.duration_s.dtype == float
    assert t.goal_reached.dtype == "boolean" and t.simulated.all()
    assert str(t.started_at.dtype).startswith("datetime64")
    main = t[t.block == "main"]
    assert main.rating_trust.between(1, 7).all() and main.tlx_raw.between(0, 100).all()
    assert t[t.block == "practice"].rating_intelligence.isna().all()
    ticks = d.ticks("P01", "s01", 2)
    assert len(ticks) == 6 and {"u_0", "s_1", "deviation_m", "paused"} <= set(ticks.columns)
    with pytest.raises(KeyError):
        d.ticks("P99", "s01", 0)


def test_reader_accepts_a_single_session_dir(study):
    d = read_study(study / "P02" / "s01")
    assert set(d.trials.participant) == {"P02"}


def test_reader_reports_truncated_trials_and_keeps_the_rest(study):
    path = study / "P01/s01/trials.csv"
    with open(path, "ab") as f:
        f.write(b"P01,s01,9,main,c1-li")
    d = read_study(study)
    assert any("P01/s01/trials.csv: last line truncated" in p for p in d.problems)
    assert len(d.trials) == 10


def test_reader_reports_truncated_ticks(study):
    path = study / "P01/s01/timeseries/trial_001.csv"
    with open(path, "ab") as f:
        f.write(b"6,0.2,0.9")
    d = read_study(study)
    ticks = d.ticks("P01", "s01", 1)
    assert len(ticks) == 6
    assert any("trial_001.csv: last line truncated" in p for p in d.problems)


def test_reader_reports_bad_values_by_line_and_column(study):
    path = study / "P01/s01/trials.csv"
    lines = path.read_text().splitlines(keepends=True)
    cols = lines[0].strip().split(",")
    cells = lines[2].rstrip("\n").split(",")
    cells[cols.index("duration_s")] = "fast"
    lines[2] = ",".join(cells) + "\n"
    cells = lines[3].rstrip("\n").split(",")
    cells[cols.index("status")] = "finished"
    lines[3] = ",".join(cells) + "\n"
    path.write_text("".join(lines))
    d = read_study(study)
    assert any("line 3: column duration_s: 'fast' is not a number" in p for p in d.problems)
    assert any("line 4: status 'finished'" in p for p in d.problems)
    assert len(d.trials) == 8


def test_reader_reports_missing_columns_and_files(study):
    path = study / "P02/s01/trials.csv"
    text = path.read_text().replace("mean_deviation_m", "mean_dev", 1)
    path.write_text(text)
    os.remove(study / "P01/s01/timeseries/trial_003.csv")
    d = read_study(study)
    assert any("P02/s01/trials.csv: missing columns ['mean_deviation_m']" in p for p in d.problems)
    assert any("trial 3 has no timeseries/trial_003.csv" in p for p in d.problems)
    assert set(d.trials.participant) == {"P01"}


def test_reader_reports_duplicates_and_foreign_rows(study):
    path = study / "P01/s01/trials.csv"
    lines = path.read_text().splitlines(keepends=True)
    path.write_text("".join(lines + [lines[2]] + [lines[3].replace("P01", "P02", 1)]))
    d = read_study(study)
    assert any("trial 1 recorded 2 times" in p for p in d.problems)
    assert any("names participant 'P02'" in p for p in d.problems)


def test_reader_ticks_requires_the_contract_columns(tmp_path):
    (tmp_path / "t.csv").write_text("tick,t_s\n0,0.0\n")
    with pytest.raises(StorageError, match="missing tick columns"):
        read_ticks(tmp_path / "t.csv")


def test_reader_on_empty_or_missing_dir(tmp_path):
    with pytest.raises(StorageError, match="not a directory"):
        read_study(tmp_path / "none")
    d = read_study(tmp_path)
    assert d.trials.empty and list(d.trials.columns)[:3] == ["participant", "session", "trial_index"]


def test_reader_at_every_cut_of_trials_csv(study, tmp_path):
    """Cut trials.csv anywhere: the reader keeps exactly the whole rows and reports a
    torn last line exactly when the cut is inside a line."""
    import shutil
    src = study / "P01/s01"
    data = (src / "trials.csv").read_bytes()
    header_end = data.index(b"\n") + 1
    ends = [i + 1 for i, b in enumerate(data) if b == ord("\n")]
    for cut in list(range(header_end, len(data) + 1, 7)) + ends:
        dst = tmp_path / f"cut{cut}"
        shutil.copytree(src, dst)
        (dst / "trials.csv").write_bytes(data[:cut])
        d = read_study(dst)
        whole = sum(1 for e in ends if e <= cut) - 1
        assert len(d.trials) == whole, cut
        torn = cut not in ends
        assert any("last line truncated" in p for p in d.problems) == torn, (cut, d.problems)
        shutil.rmtree(dst)


def test_resume_repairs_a_torn_row_and_keeps_whole_ones(tmp_path):
    proto = tmp_path / "mini.toml"
    proto.write_text(TOML)
    from study.session import Session
    s = Session.create(proto, "P01", tmp_path / "data", participant_index=0)
    s.consent(True); s.proceed(); s.proceed(); s.start_trial()
    s.tick({"tick": 0, "t_s": 0.0})
    s.finish_trial({"duration_s": 1.0, "mean_deviation_m": 0.0, "max_deviation_m": 0.0, "goal_reached": True})
    s.close()
    whole = s.store.trials.read_bytes()
    with open(s.store.trials, "ab") as f:
        f.write(b"P01,s01,1,main,no")              # what a kill during a write could leave
    r = Session.resume(s.path)
    assert r.store.trials.read_bytes().startswith(whole)
    assert b"P01,s01,1,main,no\n" not in r.store.trials.read_bytes()
    ev = [json.loads(x) for x in r.store.events.read_text().splitlines()]
    assert any("torn last line of 17 bytes" in " ".join(e.get("repairs", [])) for e in ev)
