"""What the participant sees, screen by screen, on top of `study.session.Session`.

The session machine owns the study's states and writes every transition; this
module adds only what is about the screen: the countdown after 'press A',
stepping through the questionnaire items one screen at a time, and the text
and button of each screen. Pure logic: no threads, sockets or robots.

Every action names the screen it answers (`screen_id`), so a double press or a
late message can never skip a screen.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

from study.session import Session, SessionError, State


@dataclass
class Screen:
    kind: str
    id: int
    title: str = ""
    text: str = ""
    hint: str = ""
    button: str | None = None
    extra: dict = field(default_factory=dict)


class FlowError(ValueError):
    """An action that does not fit the current screen (ignored, logged)."""


class Flow:
    """Screens over a Session. `start_trial(spec)` is called when a countdown ends
    (after `session.start_trial()`); the server runs the trial and reports its end
    with `trial_finished(summary)` or the experimenter's `abort(redo)`."""

    def __init__(self, session: Session, clock: Callable[[], float],
                 start_trial: Callable[[Any], None], countdown_s: float | None = None):
        self.session = session
        self.clock = clock
        self._start_trial = start_trial
        m = session.protocol.model
        self.countdown_s = m.timing.ready_countdown_s if countdown_s is None else countdown_s
        self.texts = m.instructions
        self.counting_since: float | None = None
        self._q = 0
        self.answers: dict[str, Any] = {}
        self._screen_id = 0
        self._key = None

    # ---- the current screen -------------------------------------------------------
    @property
    def state(self) -> State:
        """The state the screen shows (under a pause: the one paused from)."""
        s = self.session
        st, frm = s.state, s.paused_from
        return (frm or State.CONSENT) if st == State.PAUSED else st

    @property
    def paused(self) -> bool:
        return self.session.state == State.PAUSED

    @property
    def kind(self) -> str:
        st = self.state
        return {State.CONSENT: "consent", State.INSTRUCTIONS: "instructions",
                State.TRIAL_INSTRUCTIONS: "instructions_trial",
                State.READY: "countdown" if self.counting_since is not None else "ready",
                State.RUNNING: "trial", State.QUESTIONNAIRE: self._item_kind(),
                State.BREAK: "break", State.DONE: "thanks"}[st]

    @property
    def screen_id(self) -> int:
        key = (self.kind, self.session.cursor, self.session.attempt, self._q)
        if key != self._key:    # a new screen: a new id, so old actions no longer fit
            self._key = key
            self._screen_id += 1
        return self._screen_id

    def _items(self) -> list[dict]:
        spec = self.session.current
        return list(spec.questionnaire or []) if spec else []

    def _item_kind(self) -> str:
        items = self._items()
        if not items or self._q >= len(items):
            return "rating"
        return "tlx" if items[self._q]["kind"] == "nasa_tlx" else "rating"

    def progress(self) -> str:
        s = self.session
        spec = s.current
        if spec is None:
            return "Done"
        if spec.block == "practice":
            return "Practice"
        main = [t for t in s.schedule if t.block == "main"]
        k = sum(1 for t in main if t.trial_index <= spec.trial_index)
        return f"Trial {k} of {len(main)}"

    def screen(self) -> Screen:
        k, sid, spec = self.kind, self.screen_id, self.session.current
        t = self.texts
        if k == "consent":
            return Screen(k, sid, "Welcome", t.consent, "Press A (or Enter) if you agree to take part.",
                          "I agree (A)")
        if k == "instructions":
            return Screen(k, sid, "How it works", t.welcome, "Press A to continue.", "Continue (A)")
        if k == "instructions_trial":
            title = "Practice" if spec.block == "practice" else self.progress()
            return Screen(k, sid, title, spec.instructions or "Follow the path to the goal.",
                          "Press A to continue.", "Continue (A)")
        if k == "ready":
            return Screen(k, sid, "Ready?", "Hold the stick still. The trial starts after a short countdown.",
                          "Press A when you are ready.", "Ready (A)")
        if k == "countdown":
            left = max(0.0, self.countdown_s - (self.clock() - self.counting_since))
            return Screen(k, sid, "Get ready", "", "", None, {"countdown": int(left) + 1})
        if k == "trial":
            return Screen(k, sid)
        if k == "rating":
            item = self._items()[self._q]
            return Screen(k, sid, item["prompt"], "",
                          "Stick left/right (or arrow keys) to choose, A to confirm.", None,
                          {"likert": {"question": item["prompt"], "low": item.get("low", ""),
                                      "high": item.get("high", ""), "points": int(item.get("points", 7))}})
        if k == "tlx":
            item = self._items()[self._q]
            scales = [{"key": x["id"], "label": x["prompt"], "low": x["low"], "high": x["high"]}
                      for x in item["scales"]]
            return Screen(k, sid, "How was this trial?", "", "Stick left/right to set, A for the next scale.",
                          "Next (A)", {"tlx": {"scales": scales}})
        if k == "break":
            left = self.break_left()
            return Screen(k, sid, "Break", t.break_text,
                          f"You can continue in {left:.0f} s." if left > 0 else "Press A to continue.",
                          None if left > 0 else "Continue (A)")
        return Screen("thanks", sid, "Thank you!", t.done, "You can close this window.", None)

    def break_left(self) -> float:
        return self.session.break_left_s()

    # ---- participant actions ----------------------------------------------------
    def action(self, name: str, screen_id: int, payload: dict | None = None) -> None:
        """Apply one action from the controlling browser; raises FlowError if it does not fit."""
        payload = payload or {}
        if self.paused:
            raise FlowError(f"action '{name}': the session is paused")
        if screen_id != self.screen_id:
            raise FlowError(f"action '{name}' answers screen {screen_id}, the current one is {self.screen_id}")
        k, s = self.kind, self.session
        try:
            if k == "consent" and name == "next":
                s.consent(True)
            elif k in ("instructions", "instructions_trial") and name == "next":
                s.proceed()
            elif k == "ready" and name == "next":
                self.counting_since = self.clock()
            elif k == "break" and name == "next":
                s.proceed()
            elif k == "rating" and name == "rate":
                self._rate(payload.get("value"))
            elif k == "tlx" and name == "tlx":
                self._tlx(payload.get("values"))
            else:
                raise FlowError(f"action '{name}' does not fit the '{k}' screen")
        except SessionError as exc:
            raise FlowError(str(exc)) from None

    def _rate(self, v) -> None:
        item = self._items()[self._q]
        points = int(item.get("points", 7))
        if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= points:
            raise FlowError(f"rating: an integer 1..{points} expected, got {v!r}"[:80])
        self.answers[item["column"]] = v
        self._next_item()

    def _tlx(self, values) -> None:
        item = self._items()[self._q]
        if not isinstance(values, dict):
            raise FlowError("tlx: field 'values' must be an object of scale -> 0..100")
        got = {}
        for sc in item["scales"]:
            v = values.get(sc["id"])
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not sc["min"] <= v <= sc["max"]:
                raise FlowError(f"tlx: scale '{sc['id']}' needs a number {sc['min']}..{sc['max']}, got {v!r}"[:90])
            got[sc["column"]] = float(v)
        self.answers.update(got)
        self._next_item()

    def _next_item(self) -> None:
        if self._q + 1 < len(self._items()):
            self._q += 1
            return
        answers, self.answers, self._q = self.answers, {}, 0
        self.session.submit_answers(answers)

    # ---- clock and trial ends ---------------------------------------------------
    def update(self) -> None:
        """Clock-driven transitions: the countdown ends -> the trial starts."""
        if self.session.state == State.READY and self.counting_since is not None \
                and self.clock() - self.counting_since >= self.countdown_s:
            self.counting_since = None
            spec = self.session.start_trial()
            self._q, self.answers = 0, {}
            self._start_trial(spec)

    def trial_finished(self, summary: dict) -> None:
        self.session.finish_trial(summary)
        self._q, self.answers = 0, {}

    # ---- experimenter --------------------------------------------------------------
    def pause(self, reason: str) -> None:
        self.counting_since = None      # a countdown starts over after a pause
        self.session.pause(reason)

    def resume(self) -> None:
        self.session.unpause()

    def abort(self, reason: str, redo: bool) -> None:
        self.counting_since = None
        self._q, self.answers = 0, {}
        self.session.abort_trial(reason, redo=redo)

    def skip(self) -> None:
        """Move past a waiting screen (e.g. the participant cannot press A)."""
        k = self.kind
        if k in ("consent",):
            self.session.consent(True)
        elif k in ("instructions", "instructions_trial"):
            self.session.proceed()
        elif k == "break":
            self.session.proceed(force=True)
        elif k == "ready":
            self.counting_since = self.clock()
        else:
            raise FlowError(f"skip: nothing to skip on the '{k}' screen")
