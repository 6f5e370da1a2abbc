"""The session state machine: the participant's path through a session, pauses,
aborts and redos, the errors for wrong actions and bad data, IDs, and resume."""
from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from study.protocol import parse_protocol
from study.runner import StandInTrial, run_session
from study.session import Session, SessionError, State
from study.storage import SessionExists, StorageError

TOML = """
version = 1
[study]
name = "mini"
[design]
factors = { assistance = ["none", "c1"], task = ["line"] }
[levels.assistance.none]
assistance = { confidence = "none" }
[levels.assistance.c1]
assistance = { confidence = "c1" }
[breaks]
every = 1
min_s = 10
[questionnaire]
nasa_tlx = true
[training]
trials = 1
"""
SUMMARY = {"duration_s": 2.0, "mean_deviation_m": 0.01, "max_deviation_m": 0.03, "goal_reached": True,
           "status": "completed"}
ANSWERS = {"rating_intelligence": 5, "tlx_mental": 40, "tlx_physical": 20, "tlx_temporal": 30,
           "tlx_performance": 10, "tlx_effort": 50, "tlx_frustration": 0}
TICK = {"tick": 0, "t_s": 0.0, "u": [0.1, 0.2], "s": [0.0, 0.0], "s_user": [0.0, 0.0], "proj": [0.0, 0.0],
        "target": [0.0, 0.0], "c1": 0.0, "c2": 1.0, "c3": 0.0, "c": 0.0, "deviation_m": 0.0,
        "input_age_ms": 3.0, "paused": 0}


class Clock:
    def __init__(self):
        self.t = 1000.0

    def __call__(self):
        return self.t


@pytest.fixture
def protocol(tmp_path):
    path = tmp_path / "mini.toml"
    path.write_text(TOML)
    return parse_protocol(TOML, str(path))


def events(sess):
    return [json.loads(line) for line in sess.store.events.read_text().splitlines()]


def rows(sess):
    with open(sess.store.trials, newline="") as f:
        return list(csv.DictReader(f))


def run_trial(sess, n_ticks=3, summary=SUMMARY):
    sess.proceed()                    # trial instructions -> ready
    sess.start_trial()
    for k in range(n_ticks):
        sess.tick({**TICK, "tick": k})
    sess.finish_trial(summary)


def test_full_walk_through(protocol, tmp_path):
    clock = Clock()
    s = Session.create(protocol, "P01", tmp_path / "data", participant_index=0, clock=clock)
    assert s.state == State.CONSENT and s.allowed() == ("consent", "pause", "end_session")
    s.consent(True)
    assert s.state == State.INSTRUCTIONS
    s.proceed()
    assert s.state == State.TRIAL_INSTRUCTIONS and s.current.block == "practice"
    run_trial(s)                       # practice: no questionnaire
    assert s.state == State.TRIAL_INSTRUCTIONS and s.current.block == "main"
    run_trial(s)
    assert s.state == State.QUESTIONNAIRE
    s.submit_answers(ANSWERS)
    assert s.state == State.BREAK      # every = 1: a break after each main trial but the last
    with pytest.raises(SessionError, match="break lasts"):
        s.proceed()
    clock.t += 4
    assert s.break_left_s() == pytest.approx(6.0)
    clock.t += 7
    assert s.break_left_s() == 0.0
    s.proceed()
    run_trial(s)
    s.submit_answers(ANSWERS)
    assert s.state == State.DONE and s.meta["status"] == "completed"
    r = rows(s)
    assert [x["block"] for x in r] == ["practice", "main", "main"]
    assert r[1]["rating_intelligence"] == "5" and float(r[1]["tlx_raw"]) == pytest.approx(25.0)
    assert r[0]["rating_intelligence"] == ""          # not asked in practice
    assert {x["status"] for x in r} == {"completed"}
    ev = events(s)
    for a, b in zip(ev, ev[1:]):                       # transitions chain: each starts where the last ended
        assert b["from"] is None or b["from"] == a["to"]
    assert ev[-1]["to"] == "done"
    assert {"consent", "trial_started", "trial_finished", "answers", "break_started", "break_ended"} <= {
        e["type"] for e in ev}
    ticks = (s.path / "timeseries" / "trial_001.csv").read_text().splitlines()
    assert ticks[0].startswith("tick,t_s,u_0,u_1,s_0,s_1,")
    assert len(ticks) == 4
    meta = json.loads((s.path / "session.json").read_text())
    assert meta["status"] == "completed" and meta["protocol_sha256"] == protocol.sha256
    assert len(meta["schedule"]) == 3 and meta["factors"] == ["assistance", "task"]


def test_wrong_action_raises_and_changes_nothing(protocol, tmp_path):
    s = Session.create(protocol, "P01", tmp_path, participant_index=0)
    before_events = s.store.events.read_bytes()
    for bad in (lambda: s.start_trial(), lambda: s.tick(TICK), lambda: s.finish_trial(SUMMARY),
                lambda: s.submit_answers(ANSWERS), lambda: s.unpause(), lambda: s.proceed()):
        with pytest.raises(SessionError, match="not allowed in state 'consent'|no trial is running"):
            bad()
    assert s.state == State.CONSENT
    assert s.store.events.read_bytes() == before_events
    with pytest.raises(SessionError, match="consent: true or false"):
        s.consent("yes")


@pytest.mark.parametrize("summary,match", [
    ({**SUMMARY, "status": "aborted"}, "summary.status"),
    ({**SUMMARY, "duration_s": float("nan")}, "summary.duration_s"),
    ({**SUMMARY, "duration_s": -1}, "summary.duration_s"),
    ({**SUMMARY, "goal_reached": "yes"}, "summary.goal_reached"),
    ({**SUMMARY, "mean_deviation_m": "0.1"}, "summary.mean_deviation_m"),
    ("done", "a dict expected"),
])
def test_bad_summary_is_refused_and_trial_keeps_running(protocol, tmp_path, summary, match):
    s = Session.create(protocol, "P01", tmp_path, participant_index=0)
    s.consent(True); s.proceed(); s.proceed(); s.start_trial()
    with pytest.raises(SessionError, match=match):
        s.finish_trial(summary)
    assert s.state == State.RUNNING
    s.finish_trial(SUMMARY)            # still possible afterwards
    assert len(rows(s)) == 1


def test_missing_deviation_is_an_empty_cell(protocol, tmp_path):
    s = Session.create(protocol, "P01", tmp_path, participant_index=0)
    s.consent(True); s.proceed(); s.proceed(); s.start_trial()
    s.finish_trial({**SUMMARY, "mean_deviation_m": None, "max_deviation_m": float("nan")})
    r = rows(s)[0]
    assert r["mean_deviation_m"] == "" and r["max_deviation_m"] == ""


@pytest.mark.parametrize("answers,match", [
    ({**ANSWERS, "rating_intelligence": 8}, "rating_intelligence: a value from 1 to 7"),
    ({**ANSWERS, "rating_intelligence": 4.5}, "whole number"),
    ({**ANSWERS, "rating_intelligence": True}, "rating_intelligence"),
    ({**ANSWERS, "tlx_effort": 101}, "tlx_effort: a value from 0 to 100"),
    ({k: v for k, v in ANSWERS.items() if k != "tlx_mental"}, "tlx_mental: missing"),
    ({**ANSWERS, "rating_trust": 3}, "unknown item 'rating_trust'"),
    ([1, 2], "a dict"),
])
def test_bad_answers_are_refused(protocol, tmp_path, answers, match):
    s = Session.create(protocol, "P01", tmp_path, participant_index=0)
    s.consent(True); s.proceed()
    run_trial(s)
    run_trial(s)
    assert s.state == State.QUESTIONNAIRE
    with pytest.raises(SessionError, match=match):
        s.submit_answers(answers)
    assert s.state == State.QUESTIONNAIRE and len(rows(s)) == 1
    s.submit_answers({**ANSWERS, "rating_intelligence": 7.0})   # a float that is a whole number is fine
    assert rows(s)[-1]["rating_intelligence"] == "7"


def test_pause_and_resume_mid_trial_keeps_logging(protocol, tmp_path):
    s = Session.create(protocol, "P01", tmp_path, participant_index=0)
    s.consent(True); s.proceed(); s.proceed(); s.start_trial()
    s.tick(TICK)
    s.pause("participant disconnected")
    assert s.state == State.PAUSED and s.paused_from == State.RUNNING
    s.tick({**TICK, "tick": 1, "paused": 1})      # the loop may log paused ticks
    with pytest.raises(SessionError):
        s.finish_trial(SUMMARY)
    s.unpause()
    assert s.state == State.RUNNING
    s.finish_trial(SUMMARY)
    ev = [e for e in events(s) if e["type"] in ("paused", "unpaused")]
    assert ev[0]["reason"] == "participant disconnected" and ev[1]["to"] == "running"
    assert len((s.path / "timeseries/trial_000.csv").read_text().splitlines()) == 3


def test_abort_and_redo(protocol, tmp_path):
    s = Session.create(protocol, "P01", tmp_path, participant_index=0)
    s.consent(True); s.proceed(); s.proceed(); s.start_trial()
    s.tick(TICK)
    s.abort_trial("arm collided", redo=True)
    assert s.state == State.TRIAL_INSTRUCTIONS and s.current.trial_index == 0 and s.attempt == 2
    run_trial(s)
    r = rows(s)
    assert [(x["trial_index"], x["attempt"], x["status"]) for x in r] == [("0", "1", "aborted"),
                                                                         ("0", "2", "completed")]
    ts = s.path / "timeseries"
    assert (ts / "trial_000_aborted1.csv").exists() and (ts / "trial_000.csv").exists()
    assert len((ts / "trial_000_aborted1.csv").read_text().splitlines()) == 2


def test_abort_during_questionnaire_keeps_summary_in_aborted_row(protocol, tmp_path):
    s = Session.create(protocol, "P01", tmp_path, participant_index=0)
    s.consent(True); s.proceed(); run_trial(s); run_trial(s)
    s.abort_trial("participant asked to redo", redo=True)
    r = rows(s)[-1]
    assert r["status"] == "aborted" and r["duration_s"] == "2.0"


def test_skip_and_end_session(protocol, tmp_path):
    s = Session.create(protocol, "P01", tmp_path, participant_index=0)
    s.consent(True); s.proceed()
    s.abort_trial("no practice needed", redo=False)          # skipped before it started
    assert s.current.block == "main"
    assert rows(s) == []                                      # nothing ran, nothing to record
    s.proceed(); s.start_trial(); s.tick(TICK)
    s.end_session("participant withdrew")
    assert s.state == State.DONE and s.meta["status"] == "ended"
    assert rows(s)[-1]["status"] == "aborted"
    with pytest.raises(SessionError, match="already ended"):
        Session.resume(s.path)


def test_declined_consent_withdraws(protocol, tmp_path):
    s = Session.create(protocol, "P01", tmp_path, participant_index=0)
    s.consent(False)
    assert s.state == State.DONE and s.meta["status"] == "withdrawn"


@pytest.mark.parametrize("pid", ["../evil", "a/b", "", ".", "..", "x" * 33, "name with space", "P01\n",
                                 "ä01", "P.01"])
def test_participant_ids_cannot_escape_data(protocol, tmp_path, pid):
    with pytest.raises(StorageError, match="participant ID"):
        Session.create(protocol, pid, tmp_path / "data", participant_index=0)
    assert not (tmp_path / "data").exists() or not any((tmp_path / "data").rglob("session.json"))


def test_ids_at_the_limits_are_accepted(protocol, tmp_path):
    Session.create(protocol, "a" * 32, tmp_path, participant_index=0)
    Session.create(protocol, "P-01_b", tmp_path, participant_index=1)


def test_existing_participant_is_refused(protocol, tmp_path):
    Session.create(protocol, "P01", tmp_path, participant_index=0)
    with pytest.raises(SessionExists, match="already has a session.*--resume"):
        Session.create(protocol, "P01", tmp_path, participant_index=0)
    with pytest.raises(SessionExists):
        Session.create(protocol, "P01", tmp_path, participant_index=0, session="s02")


def test_participant_index_defaults_to_next_in_rotation(protocol, tmp_path):
    a = Session.create(protocol, "P01", tmp_path)
    b = Session.create(protocol, "P02", tmp_path)
    assert (a.meta["participant_index"], b.meta["participant_index"]) == (0, 1)


def test_resume_continues_at_first_unfinished_trial(protocol, tmp_path):
    s = Session.create(protocol, "P01", tmp_path, participant_index=0)
    s.consent(True); s.proceed(); run_trial(s)               # practice done
    s.proceed(); s.start_trial(); s.tick(TICK)                # main trial 1 interrupted
    s.close()
    done_rows = s.store.trials.read_bytes()
    r = Session.resume(s.path)
    assert r.current.trial_index == 1 and r.attempt == 2 and r.state == State.TRIAL_INSTRUCTIONS
    assert r.store.trials.read_bytes().startswith(done_rows)
    assert rows(r)[-1]["status"] == "aborted" and rows(r)[-1]["attempt"] == "1"
    assert (r.path / "timeseries/trial_001_aborted1.csv").exists()
    run_trial(r); r.submit_answers(ANSWERS); r.proceed(force=True); run_trial(r); r.submit_answers(ANSWERS)
    assert r.meta["status"] == "completed"
    ok = [x for x in rows(r) if x["status"] != "aborted"]
    assert [x["trial_index"] for x in ok] == ["0", "1", "2"]
    assert events(r)[-1]["type"] == "session_done"
    assert any(e["type"] == "session_resumed" and e["interrupted_trial"] == 1 for e in events(r))


def test_resume_before_consent_asks_again(protocol, tmp_path):
    s = Session.create(protocol, "P01", tmp_path, participant_index=0)
    s.close()
    assert Session.resume(s.path).state == State.CONSENT


def test_an_open_session_cannot_be_opened_twice(protocol, tmp_path):
    s = Session.create(protocol, "P01", tmp_path, participant_index=0)
    s.consent(True)
    before = s.store.events.read_bytes()
    with pytest.raises(StorageError, match="open in another process"):
        Session.resume(s.path)              # e.g. a second server on the same session
    assert s.store.events.read_bytes() == before
    s.close()
    r = Session.resume(s.path)
    assert r.state == State.INSTRUCTIONS


def test_resume_uses_stored_protocol_and_notes_a_changed_file(protocol, tmp_path):
    s = Session.create(protocol, "P01", tmp_path, participant_index=0)
    s.consent(True)
    s.close()
    changed = tmp_path / "changed.toml"
    changed.write_text(TOML.replace("every = 1", "every = 0"))
    r = Session.resume(s.path, protocol_path=changed)
    assert [t.break_after for t in r.schedule] == [t.break_after for t in s.schedule]
    assert "differs" in events(r)[-1]["protocol_changed"]


def test_resume_errors_name_the_path(tmp_path):
    with pytest.raises(StorageError, match="session.json: not found"):
        Session.resume(tmp_path / "nothing")
    (tmp_path / "x").mkdir()
    (tmp_path / "x/session.json").write_text("{broken")
    with pytest.raises(StorageError, match="session.json: not valid JSON"):
        Session.resume(tmp_path / "x")


def test_listener_failure_does_not_stop_the_session(protocol, tmp_path):
    s = Session.create(protocol, "P01", tmp_path, participant_index=0)
    seen = []
    s.subscribe(lambda ev: seen.append(ev["type"]))
    s.subscribe(lambda ev: 1 / 0)
    s.consent(True)
    assert seen == ["consent"] and s.state == State.INSTRUCTIONS
    assert any(e["type"] == "listener_error" for e in events(s))


def test_runner_completes_a_session_and_refuses_a_second(tmp_path):
    proto = tmp_path / "mini.toml"
    proto.write_text(TOML)
    path = run_session(proto, "P07", tmp_path / "data", StandInTrial(ticks=5), participant_index=3)
    meta = json.loads((path / "session.json").read_text())
    assert meta["status"] == "completed" and meta["participant_index"] == 3 and meta["simulated"] is True
    with open(path / "trials.csv", newline="") as f:
        r = list(csv.DictReader(f))
    assert len(r) == 3 and all(x["simulated"] == "true" for x in r)
    assert all(1 <= int(x["rating_intelligence"]) <= 7 for x in r if x["block"] == "main")
    with pytest.raises(SessionExists):
        run_session(proto, "P07", tmp_path / "data", StandInTrial(ticks=5))
    with pytest.raises(ValueError, match="belongs to participant 'P07'"):
        run_session(proto, "P08", tmp_path / "data", StandInTrial(ticks=5), resume=path)
    assert json.loads((path / "session.json").read_text())["resumes"] == 0   # refused before touching it


def test_runner_failure_in_trial_is_recorded_and_resumable(tmp_path):
    proto = tmp_path / "mini.toml"
    proto.write_text(TOML)
    calls = []

    def flaky(spec, sink):
        calls.append(spec.trial_index)
        sink(TICK)
        if len(calls) == 2:
            raise RuntimeError("robot fell over")
        return SUMMARY
    with pytest.raises(RuntimeError):
        run_session(proto, "P01", tmp_path / "data", flaky)
    sdir = tmp_path / "data/mini/P01/s01"
    path = run_session(proto, "P01", tmp_path / "data", flaky, resume=sdir)
    with open(path / "trials.csv", newline="") as f:
        r = list(csv.DictReader(f))
    assert [(x["trial_index"], x["status"]) for x in r] == [("0", "completed"), ("1", "aborted"),
                                                           ("1", "completed"), ("2", "completed")]
    assert any(json.loads(line)["type"] == "error" for line in (path / "events.jsonl").read_text().splitlines())


# ---------------------------------------------------------------- fuzz
from hypothesis import HealthCheck, given, settings, strategies as st  # noqa: E402

ACTIONS = st.sampled_from(["consent", "decline", "proceed", "force", "start", "tick", "bad_tick", "finish",
                           "timeout", "bad_finish", "answers", "bad_answers", "pause", "unpause", "abort",
                           "skip", "end", "log"])


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(actions=st.lists(ACTIONS, min_size=1, max_size=30))
def test_any_sequence_of_actions_keeps_the_data_consistent(protocol, tmp_path_factory, actions):
    """Drivers (and browsers behind them) may send anything in any order: the machine
    refuses what does not fit with SessionError and the files stay consistent."""
    from study.storage import read_study
    data = tmp_path_factory.mktemp("fuzz")
    s = Session.create(protocol, "P01", data, participant_index=0)
    do = {
        "consent": lambda: s.consent(True), "decline": lambda: s.consent(False),
        "proceed": lambda: s.proceed(), "force": lambda: s.proceed(force=True),
        "start": lambda: s.start_trial(), "tick": lambda: s.tick(TICK), "bad_tick": lambda: s.tick("x"),
        "finish": lambda: s.finish_trial(SUMMARY), "timeout": lambda: s.finish_trial({**SUMMARY, "status": "timeout"}),
        "bad_finish": lambda: s.finish_trial({"duration_s": "long"}),
        "answers": lambda: s.submit_answers(ANSWERS), "bad_answers": lambda: s.submit_answers({"rating_x": 1}),
        "pause": lambda: s.pause("fuzz"), "unpause": lambda: s.unpause(),
        "abort": lambda: s.abort_trial("fuzz"), "skip": lambda: s.abort_trial("fuzz", redo=False),
        "end": lambda: s.end_session("fuzz"), "log": lambda: s.log("note", text="x"),
    }
    for a in actions:
        state = s.state
        try:
            do[a]()
        except SessionError:
            assert s.state == state            # a refused action changes nothing
    ev = events(s)
    for x, y in zip(ev, ev[1:]):
        assert y["from"] is None or y["from"] == x["to"]
    assert ev[-1]["to"] == s.state.value
    r = rows(s)
    finished = [x["trial_index"] for x in r if x["status"] != "aborted"]
    assert len(finished) == len(set(finished))
    assert all(x["attempt"] == str(1 + sum(1 for y in r[:i] if y["trial_index"] == x["trial_index"]))
               for i, x in enumerate(r))
    s.close()
    assert read_study(data).problems == []
    if s.meta["status"] == "in_progress":      # whatever happened, the session can be resumed
        again = Session.resume(s.path)
        assert again.cursor >= s.cursor - (1 if s.state != State.DONE else 0)
        assert {t.trial_index for t in again.schedule[: again.cursor]} <= set(int(i) for i in finished) | set(
            again.meta["skipped"])
        again.close()
