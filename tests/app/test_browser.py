"""The participant's browser, end to end, in real headless Chromium.

Each test starts a live SessionServer on free ports with a short protocol in
tmp_path, drives the page like a participant (a gamepad supplied by overriding
navigator.getGamepads(), or the keyboard and mouse), and then checks what was
written to the session's data files.
"""
import csv
import json
import time
from pathlib import Path

import numpy as np
import pytest
from playwright.sync_api import sync_playwright

from app.server import SessionServer
from study.session import Session, State
from study.storage import read_ticks

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"]
ARTIFACTS = Path(__file__).resolve().parents[2] / "test-artifacts"

# A standard-mapping pad the test moves by calling window.__setPad(axes, a).
# The timestamp changes only when the test changes the pad, as a real pad's does.
FAKE_PAD = """
(() => {
  const pad = { axes: [0, 0, 0, 0], a: false, ts: 1, connected: true };
  window.__setPad = (axes, a) => { pad.axes = axes.concat([0, 0, 0, 0]).slice(0, 4);
                                   pad.a = !!a; pad.ts = performance.now(); };
  window.__unplugPad = () => { pad.connected = false; };
  navigator.getGamepads = () => pad.connected ? [{
    id: "Test pad (STANDARD GAMEPAD)", index: 0, connected: true, mapping: "standard",
    timestamp: pad.ts, axes: pad.axes.slice(),
    buttons: Array.from({ length: 17 }, (_, i) => ({ pressed: i === 0 && pad.a, touched: false,
                                                      value: i === 0 && pad.a ? 1 : 0 })) }] : [null];
})();
"""


@pytest.fixture(scope="module")
def playwright():
    assert Path(CHROMIUM).exists(), f"{CHROMIUM} is missing: install Debian's chromium (.ci/run does)"
    with sync_playwright() as p:
        yield p


@pytest.fixture(scope="module")
def browser(playwright):
    b = playwright.chromium.launch(executable_path=CHROMIUM, args=ARGS)
    yield b
    b.close()


@pytest.fixture(scope="module")
def console_browser(playwright):
    """The experimenter's own browser: its windows do not take focus from the participant's."""
    b = playwright.chromium.launch(executable_path=CHROMIUM, args=ARGS)
    yield b
    b.close()


@pytest.fixture(autouse=True)
def close_pages(browser, console_browser, live):
    """Pages left open keep their viewers rendering and slow the next test down;
    closed before the servers stop (this fixture depends on `live`, so it ends first)."""
    yield
    for b in (browser, console_browser):
        for ctx in b.contexts:
            ctx.close()


@pytest.fixture
def live(protocol_writer, tmp_path):
    servers = []

    def start(**proto):
        session = Session.create(protocol_writer(**proto), "P01", tmp_path / "data")
        srv = SessionServer(session, port=0, viewer_port=0, verbose=False).start()
        servers.append(srv)
        return srv

    yield start
    for s in servers:
        s.stop()


def wait_for(fn, timeout=15.0, what="condition", detail=None):
    t0 = time.time()
    while time.time() - t0 < timeout:
        v = fn()
        if v:
            return v
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}" + (f": {detail()}" if detail else ""))


def screen(page) -> str:
    return page.evaluate("window.__study && window.__study.state.screen") or ""


def wait_screen(page, srv, kind, timeout=15.0):
    wait_for(lambda: srv.flow.kind == kind and screen(page) == kind, timeout, f"screen {kind!r} "
             f"(server: {srv.flow.kind}, page: {screen(page)})")


def pad_press(page):
    page.evaluate("window.__setPad([0, 0], true)")
    time.sleep(0.12)
    page.evaluate("window.__setPad([0, 0], false)")
    time.sleep(0.12)


def selected(page):
    loc = page.locator(".choice.selected")
    return int(loc.inner_text()) if loc.count() else None


def pad_choose(page, target):
    """Nudge the stick left/right, one step at a time, until `target` is selected."""
    for _ in range(12):
        now = selected(page)
        if now == target:
            return
        x = 0.9 if now is None or now < target else -0.9
        page.evaluate(f"window.__setPad([{x}, 0], false)")
        wait_for(lambda: selected(page) != now, what="the selection to move")
        page.evaluate("window.__setPad([0, 0], false)")
        time.sleep(0.2)
    raise AssertionError(f"could not select {target}")


def open_participant(browser, srv, gamepad: bool):
    page = browser.new_page(viewport={"width": 1100, "height": 700})
    if gamepad:
        page.add_init_script(FAKE_PAD)
    page.goto(srv.participant_url)
    wait_screen(page, srv, "consent")
    return page


def ticks(srv, trial_index, name=None):
    path = srv.session.path / "timeseries" / (name or f"trial_{trial_index:03d}.csv")
    df, problems = read_ticks(path)
    assert not problems
    return {k: df[k].to_numpy(dtype=float) for k in df.columns}


def trials(srv):
    with open(srv.session.path / "trials.csv") as f:
        return list(csv.DictReader(f))


def events(srv):
    return [json.loads(line) for line in open(srv.session.path / "events.jsonl")]


def moved(ts):
    active = ts["paused"] == 0
    return np.array([ts["s_0"][active][-1] - ts["s_0"][active][0],
                     ts["s_1"][active][-1] - ts["s_1"][active][0]])


def assert_along(d, expected, min_m=0.05):
    """The arm moved at least min_m, within 10 degrees of the expected direction."""
    e = np.asarray(expected, float) / np.linalg.norm(expected)
    assert np.linalg.norm(d) > min_m, f"moved only {d} m"
    cos = d @ e / np.linalg.norm(d)
    assert cos > np.cos(np.radians(10)), f"moved {d}, expected along {e}"


def save_shot(page, name):
    ARTIFACTS.mkdir(exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / name))


def test_gamepad_completes_practice_and_a_rated_trial(browser, live):
    srv = live()
    page = open_participant(browser, srv, gamepad=True)
    for kind in ("consent", "instructions", "instructions_trial", "ready"):
        wait_screen(page, srv, kind)
        pad_press(page)
    wait_screen(page, srv, "trial")
    page.evaluate("window.__setPad([0, -1], false)")    # stick up (standard mapping: -y) = away
    wait_screen(page, srv, "instructions_trial", timeout=20)   # practice timed out (2 s)
    page.evaluate("window.__setPad([0, 0], false)")
    pad_press(page)
    wait_screen(page, srv, "ready")
    pad_press(page)
    wait_screen(page, srv, "trial")
    page.evaluate("window.__setPad([1, 0], false)")     # stick right
    time.sleep(1.5)
    save_shot(page, "participant_trial_gamepad.png")
    wait_screen(page, srv, "rating", timeout=20)
    page.evaluate("window.__setPad([0, 0], false)")
    time.sleep(0.15)
    pad_choose(page, 5)                                 # stick right: 4 first, then 5
    assert page.locator(".choice.selected").inner_text() == "5"
    save_shot(page, "participant_rating.png")
    pad_press(page)
    wait_screen(page, srv, "thanks")

    rows = trials(srv)
    assert [(r["block"], r["status"]) for r in rows] == [("practice", "timeout"), ("main", "timeout")]
    assert rows[1]["rating_intelligence"] == "5" and rows[0]["rating_intelligence"] == ""
    # the camera-relative mapping: stick up = away on screen, right = right on screen
    up, right = srv.channel.mapping @ [0, 1], srv.channel.mapping @ [1, 0]
    pos, look, _ = srv.camera                 # 'away' = the view direction, in task coordinates
    away = srv.task.frame.axes.T @ (np.asarray(look) - pos)
    assert up @ away / np.linalg.norm(away) > 0.99 and abs(right @ away) < 1e-6
    assert_along(moved(ticks(srv, 0)), up)
    ts = ticks(srv, 1)
    assert_along(moved(ts), right, min_m=0.1)
    speed = np.hypot(ts["u_0"], ts["u_1"])[ts["paused"] == 0]
    assert np.median(speed) == pytest.approx(1.0, abs=0.05)      # full tilt = full speed
    assert srv.session.state == State.DONE


def test_keyboard_completes_practice_and_a_clicked_rating(browser, live):
    srv = live(tlx=True)
    page = open_participant(browser, srv, gamepad=False)
    for kind in ("consent", "instructions", "instructions_trial", "ready"):
        wait_screen(page, srv, kind)
        page.keyboard.press("Enter")
    wait_screen(page, srv, "trial")
    page.keyboard.down("ArrowLeft")
    wait_screen(page, srv, "instructions_trial", timeout=20)
    page.keyboard.up("ArrowLeft")
    page.keyboard.press("Enter")
    wait_screen(page, srv, "ready")
    page.keyboard.press("Enter")
    wait_screen(page, srv, "trial")
    page.keyboard.down("KeyD")                          # WASD works too: D = right
    wait_screen(page, srv, "rating", timeout=20)
    page.keyboard.up("KeyD")
    page.locator(".choice", has_text="3").click()
    wait_screen(page, srv, "tlx")                       # NASA-TLX, one scale per screen
    page.keyboard.press("ArrowRight")
    page.keyboard.press("ArrowRight")                   # mental demand 50 -> 60
    for _ in range(6):
        page.keyboard.press("Enter")
        time.sleep(0.1)
    wait_screen(page, srv, "thanks")

    rows = trials(srv)
    assert rows[1]["rating_intelligence"] == "3"
    assert float(rows[1]["tlx_mental"]) == 60 and float(rows[1]["tlx_frustration"]) == 50
    assert float(rows[1]["tlx_raw"]) == pytest.approx((60 + 5 * 50) / 6)
    right = srv.channel.mapping @ [1, 0]
    assert_along(moved(ticks(srv, 0)), -right)           # left arrow
    assert_along(moved(ticks(srv, 1)), right, min_m=0.1)
    assert page.locator("#source").inner_text() == "no input"   # keys released


def start_main_trial(page, srv):
    for kind in ("consent", "instructions", "instructions_trial", "ready"):
        wait_screen(page, srv, kind)
        page.keyboard.press("Enter")
    wait_screen(page, srv, "trial")


def test_experimenter_pause_stops_the_arm_and_resume_continues(browser, console_browser, live):
    srv = live(practice=0, limit=30.0)
    page = open_participant(browser, srv, gamepad=True)
    start_main_trial(page, srv)
    page.evaluate("window.__setPad([1, 0], false)")
    console = console_browser.new_page(viewport={"width": 1100, "height": 800})
    console.goto(srv.console_url)
    wait_for(lambda: "trial" in console.locator("#scr").inner_text(), what="console shows the trial")
    time.sleep(0.5)
    save_shot(console, "console.png")
    console.locator("#pause").click()
    wait_for(lambda: srv.session.state == State.PAUSED, what="paused", detail=lambda: list(srv._events)[-6:])
    wait_for(lambda: "experimenter" in (page.locator("#banner").inner_text() or ""),
             what=f"pause banner (shown: {page.locator('#banner').inner_text()!r})")
    time.sleep(1.0)
    console.locator("#resume").click()
    wait_for(lambda: srv.session.state == State.RUNNING, what="resumed")
    time.sleep(0.8)
    console.locator("#note").fill("participant sneezed")
    console.locator("#addnote").click()
    console.once("dialog", lambda d: d.accept())       # abort asks for confirmation
    console.locator("#abort").click()
    wait_for(lambda: srv.flow.kind == "thanks", what="trial aborted -> session done")

    ts = ticks_aborted(srv)
    p = ts["paused"] == 1
    first, last = longest_run(p)        # the experimenter's pause (a loaded machine may add short
    assert last - first > 30            # input-stale pauses); ~1 s at 60 Hz
    # once the hold settles (servo lag, a few ticks), the arm stays still while paused
    s = np.column_stack([ts["s_0"], ts["s_1"]])
    still = s[first + 10:last + 1]
    assert np.max(np.linalg.norm(still - still[0], axis=1)) < 0.002
    assert np.all(ts["u_0"][p] == 0) and np.all(ts["u_1"][p] == 0)
    right = srv.channel.mapping @ [1, 0]                # where 'stick right' drives, task coords
    before = (s[first] - s[0]) @ right
    after = (s[-1] - s[last]) @ right
    assert before > 0.02 and after > 0.02               # moved right before and after the pause
    ev = events(srv)
    kinds = [e["type"] for e in ev]
    assert "paused" in kinds and "unpaused" in kinds and "trial_aborted" in kinds
    assert any(e["type"] == "note" and e.get("text") == "participant sneezed" for e in ev)
    assert "experimenter" in [e["reason"] for e in ev if e["type"] == "paused"]


def longest_run(mask):
    """(first, last) index of the longest run of True."""
    best, start = (0, -1), None
    for i, v in enumerate(list(mask) + [False]):
        if v and start is None:
            start = i
        elif not v and start is not None:
            if i - 1 - start > best[1] - best[0]:
                best = (start, i - 1)
            start = None
    return best


def ticks_aborted(srv):
    path = next((srv.session.path / "timeseries").glob("trial_000_aborted*.csv"))
    return ticks(srv, 0, path.name)


def test_participant_page_cannot_reach_the_console(browser, live):
    srv = live(practice=0)
    page = open_participant(browser, srv, gamepad=False)
    base = srv.participant_url.rstrip("/")
    assert page.request.get(f"{base}/console").status == 403
    assert page.request.get(f"{base}/console?token=wrong").status == 403
    result = page.evaluate("""async () => new Promise((resolve) => {
        const ws = new WebSocket(`ws://${location.host}/ws/console`);
        ws.onopen = () => resolve("open"); ws.onerror = () => resolve("refused");
        setTimeout(() => resolve("timeout"), 3000); })""")
    assert result == "refused"
    # console commands over the participant's own socket are ignored
    page.evaluate("""() => { const ws = new WebSocket(`ws://${location.host}/ws/participant`);
        ws.onopen = () => { ws.send(JSON.stringify({type: "command", name: "end"}));
                            ws.send(JSON.stringify({type: "command", name: "pause"})); }; }""")
    time.sleep(1.0)
    assert srv.session.state == State.CONSENT
    assert page.locator("#pause").count() == 0 and page.locator("button[data-cmd]").count() == 0
    ok = page.request.get(srv.console_url)
    assert ok.status == 200 and "Pause" in ok.text()


def test_disconnect_pauses_the_trial_and_reconnecting_resumes_it(browser, live):
    srv = live(practice=0, limit=30.0)
    page = open_participant(browser, srv, gamepad=True)
    start_main_trial(page, srv)
    page.evaluate("window.__setPad([1, 0], false)")
    wait_for(lambda: abs(srv.channel.latest().u).max() > 0.9, what="full stick")
    page.evaluate("window.__unplugPad()")               # the pad is unplugged: zeros, no pause
    wait_for(lambda: srv.channel.latest().raw[:2] == (0.0, 0.0) and not srv.channel.latest().stale,
             what="zero input after unplugging")
    assert srv.session.state == State.RUNNING
    assert page.locator("#source").inner_text() == "no input"
    page.close()                                        # the participant's tab goes away
    wait_for(lambda: srv.session.state == State.PAUSED, what="fault pause")
    assert srv.pause_reason in ("disconnected", "input_stale")
    page = open_participant_any(browser, srv)
    page.evaluate("window.__setPad([1, 0], false)")
    wait_for(lambda: srv.session.state == State.RUNNING, what="auto resume")
    assert page.evaluate("window.__study.role") == "controller"
    ev = events(srv)
    reasons = [e.get("reason") for e in ev if e["type"] == "paused"]
    assert reasons and reasons[0] in ("disconnected", "input_stale")
    assert any(e["type"] == "participant_disconnect" for e in ev)
    assert any(e["type"] == "unpaused" for e in ev)


def open_participant_any(browser, srv):
    page = browser.new_page(viewport={"width": 900, "height": 600})
    page.add_init_script(FAKE_PAD)
    page.goto(srv.participant_url)
    wait_for(lambda: page.evaluate("window.__study && window.__study.role") == "controller",
             what="new tab takes control")
    return page


def test_second_tab_is_an_observer_and_viewer_renders(browser, live):
    srv = live(practice=0)
    page = open_participant(browser, srv, gamepad=False)
    other = browser.new_page(viewport={"width": 900, "height": 600})
    other.goto(srv.participant_url)
    wait_for(lambda: other.evaluate("window.__study && window.__study.role") == "observer", what="observer")
    other.keyboard.press("Enter")                       # an observer cannot advance the session
    time.sleep(0.6)
    assert srv.flow.kind == "consent"
    assert srv.channel.stats.not_controller > 0          # its input reached the server and was refused
    # the embedded viser viewer connected and draws into a canvas (catches viser changes)
    wait_for(lambda: len(srv.viser.get_clients()) >= 1, timeout=40, what="viewer connected to viser")
    frame = wait_for(lambda: next((f for f in page.frames if f is not page.main_frame), None), what="frame")
    wait_for(lambda: frame.locator("canvas").count() >= 1, timeout=40, what="viewer canvas")
    page.keyboard.press("Enter")
    wait_screen(page, srv, "instructions")
