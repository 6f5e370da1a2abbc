"""`constraint-study simulate`: simulated participants through the real session pipeline."""
import json
import tomllib

import numpy as np
import pytest

from app.cli import main
from app.simulate_study import apply_sets
from study.storage import read_study

PROTOCOL = """
version = 1
[study]
name = "pilot_tiny"
[design]
factors = { assistance = ["none", "c1"] }
task = "line"
repetitions = 1
counterbalance = "williams"
[assistance]
variant = "paper"
window = 40
components = 3
gamma1 = 2.0
[levels.assistance.none]
assistance = { confidence = "none" }
[levels.assistance.c1]
assistance = { confidence = "c1" }
[control]
v_max = 0.08
[timing]
time_limit_s = 3
[questionnaire]
nasa_tlx = true
[[questionnaire.likert]]
id = "intelligence"
prompt = "How intelligent was the robot?"
points = 7
[training]
trials = 1
task = "practice"
time_limit_s = 2
"""


@pytest.fixture(scope="module")
def tiny_study(tmp_path_factory):
    root = tmp_path_factory.mktemp("sim")
    proto = root / "tiny.toml"
    proto.write_text(PROTOCOL)
    out = root / "out"
    rc = main(["simulate", "--protocol", str(proto), "--participants", "2", "--seed", "3",
               "--out", str(out), "--jobs", "2", "--no-progress"])
    assert rc == 0
    return proto, out


def test_dataset_is_complete_readable_and_marked_simulated(tiny_study):
    _, out = tiny_study
    data = read_study(out)
    assert data.problems == []
    assert sorted(m["participant"] for m in data.sessions) == ["P01", "P02"]
    assert all(m["simulated"] is True and m["status"] == "completed" for m in data.sessions)
    t = data.trials
    assert len(t) == 2 * 3                                  # practice + 2 conditions, each
    assert t["simulated"].all()
    assert set(t["status"]) <= {"completed", "timeout"}
    main_trials = t[t["block"] == "main"]
    assert main_trials["rating_intelligence"].between(1, 7).all()
    assert main_trials["tlx_frustration"].between(0, 100).all()
    assert sorted(main_trials["assistance"].unique()) == ["c1", "none"]


def test_trial_metrics_come_from_the_live_tick_records(tiny_study):
    _, out = tiny_study
    data = read_study(out)
    for row in data.trials.itertuples():
        ticks = data.ticks(row.participant, row.session, row.trial_index)
        moving = ticks[ticks["paused"] == 0]
        assert row.mean_deviation_m == pytest.approx(moving["deviation_m"].mean(), rel=1e-9, abs=1e-12)
        assert len(ticks) <= 3 * 60 + 2                       # 3 s limit at the live 60 Hz
        if row.assistance == "c1":
            # the real assistant ran: its diagnostics are in the record and it assisted
            assert "d_t" in ticks.columns and (ticks["c"] > 0).any()
        if row.assistance == "none":
            assert (ticks["c"] == 0).all()


def test_each_participant_is_a_different_person_and_settings_are_recorded(tiny_study):
    _, out = tiny_study
    settings = json.loads((out / "simulation.json").read_text())
    people = settings["participants_run"]
    assert [p["participant"] for p in people] == ["P01", "P02"]
    assert people[0]["operator"] != people[1]["operator"]
    for p in people:
        secs = p["profile"]["seconds"]
        assert secs["physics"] > 0 and secs["ik"] > 0 and secs["inference"] > 0
        assert p["profile"]["trials"] == 3
    devs = read_study(out).trials.groupby("participant")["mean_deviation_m"].mean()
    assert devs["P01"] != devs["P02"]
    assert tomllib.loads((out / "protocol.toml").read_text())["study"]["name"] == "pilot_tiny"


def test_resume_keeps_finished_sessions_and_finishes_interrupted_ones(tiny_study, tmp_path, monkeypatch):
    from app import pilot

    proto, _ = tiny_study
    out = tmp_path / "out"
    real = pilot.SimulatedParticipant.trial_fn

    def power_cut(self, spec, sink):           # P01 crashes in its third trial
        if self.index == 0 and spec.trial_index == 2:
            raise RuntimeError("power cut")
        return real(self, spec, sink)

    monkeypatch.setattr(pilot.SimulatedParticipant, "trial_fn", power_cut)   # workers fork
    rc = main(["simulate", "--protocol", str(proto), "--participants", "2", "--seed", "3",
               "--out", str(out), "--jobs", "2", "--no-progress"])
    assert rc == 1
    p2 = out / "pilot_tiny" / "P02" / "s01" / "trials.csv"
    before = p2.read_bytes()
    assert json.loads((out / "pilot_tiny" / "P01" / "s01" / "session.json").read_text())["status"] == "in_progress"

    monkeypatch.setattr(pilot.SimulatedParticipant, "trial_fn", real)
    assert main(["simulate", "--resume", str(out), "--no-progress"]) == 0
    data = read_study(out)
    assert all(m["status"] == "completed" for m in data.sessions)
    assert p2.read_bytes() == before                           # the finished session is untouched
    p1 = data.trials[data.trials["participant"] == "P01"]
    assert list(p1[p1["status"] == "aborted"]["trial_index"]) == [2]
    assert set(p1[p1["status"] != "aborted"]["trial_index"]) == {0, 1, 2}
    # the same seed gives the same person: P01's first trial matches the undisturbed run
    ref = read_study(tiny_study[1]).trials
    a = p1[p1["trial_index"] == 0]["mean_deviation_m"].iloc[0]
    b = ref[(ref["participant"] == "P01") & (ref["trial_index"] == 0)]["mean_deviation_m"].iloc[0]
    assert a == pytest.approx(b, rel=1e-12)


def test_bad_arguments_get_clear_errors(tiny_study, tmp_path, capsys):
    proto, out = tiny_study
    assert main(["simulate", "--protocol", str(proto), "--out", str(out)]) == 2
    assert "--resume" in capsys.readouterr().err                   # refuses to mix runs
    assert main(["simulate", "--protocol", str(tmp_path / "nope.toml"), "--out", str(tmp_path / "o")]) == 2
    assert "nope.toml" in capsys.readouterr().err
    assert main(["simulate", "--protocol", str(proto), "--out", str(tmp_path / "o2"), "--set", "variant"]) == 2
    assert "SECTION.KEY=VALUE" in capsys.readouterr().err
    assert main(["simulate", "--protocol", str(proto), "--out", str(tmp_path / "o3"),
                 "--set", "assistance.window=-4"]) == 2
    assert "assistance.window" in capsys.readouterr().err          # the protocol checker names the key
    assert main(["simulate", "--resume", str(tmp_path)]) == 2
    assert "simulation.json" in capsys.readouterr().err
    assert main(["simulate", "--protocol", str(proto), "--out", str(tmp_path / "o4"), "--jobs", "0"]) == 2


def test_apply_sets_edits_replaces_and_adds():
    text = '[study]\nname = "a"\n[assistance]\nwindow = 150  # M\n'
    new = apply_sets(text, ["assistance.window=40", "assistance.variant=remedies", "timing.time_limit_s=5",
                            'levels.assistance.oracle.assistance={ confidence = "oracle" }'])
    d = tomllib.loads(new)
    assert d["assistance"] == {"window": 40, "variant": "remedies"}
    assert d["timing"]["time_limit_s"] == 5
    assert d["levels"]["assistance"]["oracle"]["assistance"]["confidence"] == "oracle"
    assert d["study"]["name"] == "a"
    with pytest.raises(ValueError, match="SECTION.KEY=VALUE"):
        apply_sets(text, ["window=3"])


def test_ctrl_c_stops_cleanly_and_the_run_resumes(tiny_study, tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time

    proto, _ = tiny_study
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "app", "simulate", "--protocol", str(proto), "--participants", "4",
           "--out", str(out), "--no-progress", "--set", "timing.time_limit_s=20", "--set", "design.repetitions=3"]
    p = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.time() + 120
    while not list(out.rglob("trial_001.csv")) and time.time() < deadline:
        time.sleep(0.1)
    os.killpg(p.pid, signal.SIGINT)                  # what Ctrl-C in a terminal does
    _, err = p.communicate(timeout=120)
    assert p.returncode == 130, err
    assert f"--resume {out}" in err
    states = [json.loads(f.read_text())["status"] for f in out.rglob("session.json")]
    assert "in_progress" in states
    assert main(["simulate", "--resume", str(out), "--no-progress"]) == 0
    data = read_study(out)
    assert len(data.sessions) == 4 and all(m["status"] == "completed" for m in data.sessions)
    done = data.trials[data.trials["status"] != "aborted"]
    assert len(done) == 4 * (1 + 2 * 3)                  # every trial of every participant, once
