"""The participant's screens over a real study.session.Session."""
import csv

import pytest

from app.ui_flow import Flow, FlowError
from study.session import Session, State


class Clock:
    def __init__(self):
        self.t = 1000.0

    def __call__(self):
        return self.t


def make(tmp_path, writer, **kw):
    clock = Clock()
    started = []
    s = Session.create(writer(**kw), "P01", tmp_path / "data", clock=clock)
    f = Flow(s, clock, started.append)
    return s, f, clock, started


def press(f, name="next", **payload):
    f.action(name, f.screen_id, payload)


def run_trial(s, f, clock, status="completed"):
    press(f)                      # 'ready'
    assert f.kind == "countdown"
    clock.t += 0.31
    f.update()
    assert f.kind == "trial" and s.state == State.RUNNING
    s.tick({"tick": 0, "t_s": 0.0, "u": [0, 0], "s": [0, 0], "s_user": [0, 0], "proj": [0, 0],
            "target": [0, 0], "c1": 0, "c2": 0, "c3": 0, "c": 0, "deviation_m": 0.0,
            "input_age_ms": 5.0, "paused": 0})
    f.trial_finished({"status": status, "duration_s": 1.0, "mean_deviation_m": 0.01,
                      "max_deviation_m": 0.02, "goal_reached": status == "completed"})


def test_whole_session_with_rating_and_tlx(tmp_path, protocol_writer):
    s, f, clock, started = make(tmp_path, protocol_writer, tlx=True)
    kinds = [f.kind]
    press(f)                                   # consent
    kinds.append(f.kind)
    press(f)                                   # instructions
    kinds.append(f.kind)
    press(f)                                   # practice instructions
    kinds.append(f.kind)
    run_trial(s, f, clock)                     # practice: no questions
    kinds.append(f.kind)
    press(f)                                   # main trial instructions
    run_trial(s, f, clock)
    assert f.kind == "rating"
    with pytest.raises(FlowError, match="1..7"):
        press(f, "rate", value=9)
    press(f, "rate", value=6)
    assert f.kind == "tlx"
    with pytest.raises(FlowError, match="mental"):
        press(f, "tlx", values={"mental": 500})
    press(f, "tlx", values={k: 40 for k in ("mental", "physical", "temporal", "performance",
                                               "effort", "frustration")})
    assert f.kind == "thanks" and s.state == State.DONE
    assert kinds == ["consent", "instructions", "instructions_trial", "ready", "instructions_trial"]
    assert [sp.block for sp in started] == ["practice", "main"]
    rows = list(csv.DictReader(open(s.path / "trials.csv")))
    assert [r["status"] for r in rows] == ["completed", "completed"]
    assert rows[1]["rating_intelligence"] == "6" and float(rows[1]["tlx_raw"]) == 40.0


def test_stale_screen_ids_and_wrong_actions_are_refused(tmp_path, protocol_writer):
    s, f, clock, _ = make(tmp_path, protocol_writer)
    old = f.screen_id
    press(f)
    with pytest.raises(FlowError, match="screen"):
        f.action("next", old)                  # a double press from the consent screen
    assert f.kind == "instructions"
    with pytest.raises(FlowError, match="does not fit"):
        press(f, "rate", value=3)


def test_pause_freezes_actions_and_countdown_restarts(tmp_path, protocol_writer):
    s, f, clock, started = make(tmp_path, protocol_writer)
    for _ in range(3):
        press(f)
    press(f)                                   # ready -> countdown
    f.pause("experimenter")
    assert f.paused and f.kind == "ready"      # countdown cancelled
    with pytest.raises(FlowError, match="paused"):
        press(f)
    clock.t += 5
    f.update()
    assert not started
    f.resume()
    press(f)
    clock.t += 0.31
    f.update()
    assert f.kind == "trial" and len(started) == 1


def test_abort_with_redo_runs_the_same_trial_again(tmp_path, protocol_writer):
    s, f, clock, started = make(tmp_path, protocol_writer)
    for _ in range(3):
        press(f)
    press(f)
    clock.t += 0.31
    f.update()
    f.abort("experimenter", redo=True)
    assert f.kind == "instructions_trial" and s.current.trial_index == 0 and s.attempt == 2
    rows = list(csv.DictReader(open(s.path / "trials.csv")))
    assert [r["status"] for r in rows] == ["aborted"]
