"""The live server without a browser: sockets fuzzed with junk, token checks, resume."""
import json
import random
import time
import urllib.error
import urllib.request

import numpy as np
import pytest
from websockets.sync.client import connect as ws_connect

from app.server import SessionServer
from study.session import Session, State


@pytest.fixture
def server(protocol_writer, tmp_path):
    s = Session.create(protocol_writer(practice=0, limit=30.0), "P01", tmp_path / "data")
    srv = SessionServer(s, port=0, viewer_port=0, verbose=False).start()
    yield srv
    srv.stop()


def ws_url(srv, path):
    return f"ws://127.0.0.1:{srv.web.port}{path}"


def connect(url):
    return ws_connect(url, max_queue=None, close_timeout=2)


def recv_type(ws, kind, timeout=5.0):
    t0 = time.time()
    while time.time() - t0 < timeout:
        m = json.loads(ws.recv(timeout=timeout))
        if m.get("type") == kind:
            return m
    raise AssertionError(f"no {kind!r} message")


def act(ws, name, sid, **kw):
    ws.send(json.dumps({"type": "action", "name": name, "screen_id": sid, **kw}))


def state(ws):
    return recv_type(ws, "state")


def advance_to_trial(srv, ws):
    seq = 0
    for _ in range(4):
        st = state(ws)
        act(ws, "next", st["screen_id"])
        t0 = time.time()
        while state(ws)["screen_id"] == st["screen_id"] and time.time() - t0 < 5:
            pass
    t0 = time.time()
    while srv.session.state != State.RUNNING and time.time() - t0 < 5:
        seq += 1
        ws.send(json.dumps({"type": "input", "seq": seq, "t": 1.0, "axes": [0, 0]}))
        time.sleep(0.02)
    assert srv.session.state == State.RUNNING
    return seq


def junk(rng):
    choices = [
        lambda: "", lambda: "{", lambda: "[]", lambda: "null", lambda: "1e999",
        lambda: json.dumps({"type": "input", "seq": rng.randint(-5, 5), "axes": [float("nan")]}),
        lambda: '{"type": "input", "seq": 1, "t": 1, "axes": [NaN, Infinity]}',
        lambda: json.dumps({"type": "input", "seq": "x", "axes": "up"}),
        lambda: json.dumps({"type": "action", "name": "next", "screen_id": "1"}),
        lambda: json.dumps({"type": "action", "name": "rate", "screen_id": rng.randint(0, 50),
                            "value": rng.choice([0, 8, -1, 3.5, "7", None, True])}),
        lambda: json.dumps({"type": "action", "name": "tlx", "screen_id": 3, "values": [1, 2]}),
        lambda: json.dumps({"type": "command", "name": "end"}),     # a console command, wrong socket
        lambda: json.dumps({"type": rng.choice(["input", "action", "hello", None]),
                            "seq": rng.randint(0, 2**60), "axes": [rng.uniform(-1e9, 1e9)] * rng.randint(0, 9)}),
        lambda: "[" * 5000,
        lambda: bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 300))),
        lambda: "\u0000\uffff" * 50,
    ]
    return rng.choice(choices)()


def test_fuzzed_sockets_never_stop_the_loop(server):
    srv = server
    rng = random.Random(7)
    with connect(ws_url(srv, "/ws/participant")) as ws:
        assert recv_type(ws, "hello")["role"] == "controller"
        seq = advance_to_trial(srv, ws)
        ticks0 = srv.stats["ticks"]
        for i in range(600):
            ws.send(junk(rng))
            if i % 20 == 0:   # keep real input flowing so the trial is not fault-paused
                seq += 1
                ws.send(json.dumps({"type": "input", "seq": seq, "t": 1.0, "axes": [0.5, 0.0]}))
        time.sleep(0.5)
        assert srv.session.state in (State.RUNNING, State.PAUSED)
        assert srv.stats["ticks"] - ticks0 > 20            # the loop kept ticking
        assert srv.channel.stats.malformed > 50
        # the session still works: real input still moves the arm
        rec0 = dict(srv._last_rec)
        for _ in range(40):
            seq += 1
            ws.send(json.dumps({"type": "input", "seq": seq, "t": 1.0, "axes": [1.0, 0.0]}))
            time.sleep(0.02)
        assert srv.session.state == State.RUNNING
        right = srv.channel.mapping @ [1, 0]
        moved = np.array([srv._last_rec["s_0"] - rec0["s_0"], srv._last_rec["s_1"] - rec0["s_1"]])
        assert moved @ right > 0.01
    errors = [json.loads(l) for l in open(srv.session.path / "events.jsonl") if '"error"' in l]
    assert errors == []


def test_console_socket_needs_the_token(server):
    srv = server
    with pytest.raises(Exception, match="403"):
        with connect(ws_url(srv, "/ws/console")):
            pass
    with pytest.raises(Exception, match="403"):
        with connect(ws_url(srv, "/ws/console?token=" + "x" * len(srv.web.token))):
            pass
    with pytest.raises(urllib.error.HTTPError, match="403"):
        urllib.request.urlopen(f"http://127.0.0.1:{srv.web.port}/console")
    with connect(ws_url(srv, f"/ws/console?token={srv.web.token}")) as con:
        assert recv_type(con, "hello")["role"] == "console"
        con.send(json.dumps({"type": "command", "name": "note", "text": "calibrated the pad"}))
        m = recv_type(con, "console", timeout=5)
        assert m["participant"] == "P01" and m["screen"] == "consent"
    time.sleep(0.3)
    notes = [json.loads(l) for l in open(srv.session.path / "events.jsonl") if '"note"' in l]
    assert notes and notes[-1]["text"] == "calibrated the pad"


def test_stale_input_pauses_and_fresh_input_resumes(server):
    srv = server
    with connect(ws_url(srv, "/ws/participant")) as ws:
        recv_type(ws, "hello")
        seq = advance_to_trial(srv, ws)
        time.sleep(0.6)                                  # no input for 600 ms > 250 ms
        assert srv.session.state == State.PAUSED and srv.pause_reason == "input_stale"
        t0 = time.time()
        while srv.session.state == State.PAUSED and time.time() - t0 < 5:
            seq += 1
            ws.send(json.dumps({"type": "input", "seq": seq, "t": 1.0, "axes": [0, 0]}))
            time.sleep(0.02)
        assert srv.session.state == State.RUNNING
    ev = [json.loads(l) for l in open(srv.session.path / "events.jsonl")]
    assert [e["reason"] for e in ev if e["type"] == "paused"][:1] == ["input_stale"]


def test_resume_after_a_killed_server_redoes_the_trial(protocol_writer, tmp_path):
    s = Session.create(protocol_writer(practice=0, limit=30.0), "P01", tmp_path / "data")
    srv = SessionServer(s, port=0, viewer_port=0, verbose=False).start()
    with connect(ws_url(srv, "/ws/participant")) as ws:
        recv_type(ws, "hello")
        advance_to_trial(srv, ws)
        time.sleep(0.3)
    srv.stop()                       # as if killed mid-trial: nothing recorded the trial's end
    s2 = Session.resume(s.path)
    srv2 = SessionServer(s2, port=0, viewer_port=0, verbose=False).start()
    try:
        assert srv2.flow.kind in ("instructions", "instructions_trial") and s2.current.trial_index == 0
        assert s2.attempt == 2
        rows = s2.store.trial_rows()
        assert [r["status"] for r in rows] == ["aborted"]
    finally:
        srv2.stop()


def test_a_stalled_tab_does_not_build_a_backlog(server):
    srv = server
    ws = ws_connect(ws_url(srv, "/ws/participant"), max_queue=1, close_timeout=0.5)
    try:
        time.sleep(2.0)                     # never reads: ~60 screen states are produced meanwhile
        (peer,) = [p for p in srv.web.peers.values() if p.role == "participant"]
        assert len(peer.meta.get("queue", [])) <= 2
        assert srv.stats["ticks"] > 60      # and the loop did not wait for it
    finally:
        ws.close()


def test_each_condition_gets_the_assistant_it_names():
    from assist import ConstraintAssistant, OracleAssistant
    from app.server import make_assistant
    from study.schedule import TrialSpec
    from study.tasks import get_task

    def spec(assistance):
        return TrialSpec(trial_index=0, block="main", condition="x", factors={}, task="arc", repetition=1,
                         position=1, assistance=assistance, degradation={}, time_limit_s=10,
                         questionnaire=[], break_after=False)
    task = get_task("arc")
    assert make_assistant(spec({"confidence": "none", "window": 50}), task) is None
    a = make_assistant(spec({"confidence": "c1", "window": 120}), task)
    assert isinstance(a, ConstraintAssistant) and a.cfg.window == 120 and a.cfg.confidence == "c1"
    o = make_assistant(spec({"confidence": "oracle"}), task)
    assert isinstance(o, OracleAssistant) and o.cfg.fixed_confidence == 0.6
    with pytest.raises(ValueError, match="wndow"):
        make_assistant(spec({"confidence": "c1", "wndow": 3}), task)
