"""The live session server: one participant, one session, in the browser.

Threads (none waits on another's I/O):
  control  the fixed-rate loop: drains queued browser actions and experimenter
           commands, advances the screens, and during a trial runs the ONE
           control tick shared with headless runs (`TrialRunner.tick`), logging
           each record through the session machine. It alone touches the
           session, the runner and the robot.
  render   ~30-60 Hz: pushes the latest body poses (a copy made by the control
           thread) to viser in one atomic batch, and the screen state to pages.
  web      asyncio: pages, sockets; input goes straight into the InputChannel,
           everything else into the control thread's queue.
  viser    viser's own server thread.

Faults: if the controlling page disconnects or its input goes stale (> 250 ms)
during a trial, the session pauses (arm holds, event logged) and resumes by
itself once fresh input is back; an unfocused page sends zeros (logged, no
pause). Nothing a browser sends reaches the loop unvalidated.
"""
from __future__ import annotations

import json
import math
import queue
import threading
import time
from collections import deque
from dataclasses import dataclass

import numpy as np
import viser

from app.input import InputChannel, screen_mapping
from app.scene import MujocoScene, TaskOverlay, look_camera
from app.ui_flow import Flow, FlowError
from app.ui_state import num, participant_state, vec
from app.ui_web import Peer, WebEndpoint
from study.session import Session, SessionError, State
from study.tasks import get_task

AUTO_PAUSE = ("disconnected", "input_stale")
RESUME_AFTER_MS = 300.0      # fresh input must last this long before a fault-pause lifts


@dataclass
class Frame:
    """What the render thread draws; built by the control thread, then read-only."""
    poses: np.ndarray | None
    cursor: np.ndarray | None
    ghost: np.ndarray | None
    projection: np.ndarray | None
    trail: np.ndarray | None
    constraint: np.ndarray | None


def make_assistant(spec, task):
    """The assistant a trial's condition asks for (None: unassisted, nothing computed)."""
    from app.loop import assistant_from_table  # noqa: PLC0415
    return assistant_from_table(spec.assistance, task)


def make_runner(robot, spec, control_hz: float):
    """The shared control tick (app.loop.TrialRunner) set up for one TrialSpec."""
    from app.loop import TrialRunner  # noqa: PLC0415
    task = get_task(spec.task)
    return TrialRunner(robot, task, make_assistant(spec, task),
                       v_max=float(spec.control.get("v_max", 0.08)), control_hz=control_hz,
                       degradation=spec.degradation, time_limit_s=spec.time_limit_s)


class SessionServer:
    def __init__(self, session: Session, *, host: str = "127.0.0.1", port: int = 8080,
                 viewer_port: int | None = None, rate_hz: float = 60.0, render_hz: float = 45.0,
                 token: str | None = None, robot=None, verbose: bool = True,
                 viewer_websocket: str | None = None, viewer_url: str | None = None):
        self.session = session
        self.protocol = session.protocol
        self.rate_hz, self.render_hz = float(rate_hz), float(render_hz)
        self.verbose = verbose
        self.viewer_websocket = viewer_websocket
        self.viewer_url = viewer_url
        ctl = self.protocol.model.control
        self.channel = InputChannel(deadzone=ctl.deadzone, sensitivity=ctl.sensitivity)
        self.robot = robot
        self._queue: queue.Queue = queue.Queue(maxsize=1000)
        self._stop = threading.Event()
        self.finished = threading.Event()
        self.controller: Peer | None = None
        self._peers_lock = threading.Lock()
        self.runner = None
        self.task = None
        self.overlay: TaskOverlay | None = None
        self.overlays_on = set(self.protocol.model.display.overlays)
        self.pause_reason: str | None = None
        self._fresh_since: float | None = None
        self._trial_t = 0.0
        self._devs: list[float] = []
        self._last_rec: dict = {}
        self._trail: deque = deque(maxlen=600)
        self._proj_hist: deque = deque(maxlen=150)
        self._frame: Frame | None = None
        self._scene_lock = threading.Lock()
        self._lat_seq = -1
        self._focused = True
        self._states = self._sent_states = None
        self._events: deque = deque(maxlen=40)
        self._rows: list | None = None          # trials.csv rows for the console, None = re-read
        self._n_pub = 0
        self.stats = {"ticks": 0, "dropped_ticks": 0, "tick_ms": deque(maxlen=100000),
                      "frames": 0, "pose_push_ms": deque(maxlen=100000), "render_late": 0}
        self.latency_ms: deque = deque(maxlen=100000)   # input arrival -> poses pushed
        self._pending_seq: tuple[int, float] | None = None
        self._tick_seq = (-1, 0.0)

        self.viser = viser.ViserServer(host=host, port=viewer_port if viewer_port is not None else (port + 1 if port else 0),
                                       verbose=False)
        self.viser.gui.configure_theme(show_logo=False, show_share_button=False)
        self.viser.gui.main_panel.minimize()     # participants need no viewer controls
        self.viser.on_client_connect(self._aim)  # every viewer starts at the task's camera
        self.web = WebEndpoint(host, port, self._on_open, self._on_message, self._on_close, token=token)
        self.flow = Flow(session, time.monotonic, self._start_trial)
        session.subscribe(self._on_event)
        self._threads = [threading.Thread(target=self._control_loop, name="control", daemon=True),
                         threading.Thread(target=self._render_loop, name="render", daemon=True)]

    # ---- lifecycle -------------------------------------------------------------------
    def start(self) -> "SessionServer":
        if self.robot is None:
            from app.robot import Robot  # noqa: PLC0415 - heavy import, only when serving
            self.robot = Robot.default()
        self.scene = MujocoScene(self.viser, self.robot.model, self.robot.data)
        self._set_task(self._next_task_name())
        self.web.start()
        for t in self._threads:
            t.start()
        self._safe_log("server_started", port=self.web.port, viewer_port=self.viser.get_port(),
                       rate_hz=self.rate_hz)
        return self

    def stop(self) -> None:
        self._stop.set()
        self._safe_log("server_stopped", ticks=self.stats["ticks"], dropped_ticks=self.stats["dropped_ticks"],
                       malformed_input=self.channel.stats.malformed)
        for t in self._threads:
            if t.is_alive() and t is not threading.current_thread():
                t.join(3)
        self.web.stop()
        self.viser.stop()
        self.session.close()

    @property
    def participant_url(self) -> str:
        return f"http://{self._shown_host()}:{self.web.port}/"

    @property
    def console_url(self) -> str:
        return f"http://{self._shown_host()}:{self.web.port}/console?token={self.web.token}"

    def _shown_host(self) -> str:
        h = self.web.host
        return "localhost" if h in ("127.0.0.1", "0.0.0.0", "::", "") else h

    # ---- the task on screen ----------------------------------------------------------
    def _next_task_name(self) -> str:
        spec = self.session.current
        return spec.task if spec else self.session.schedule[-1].task

    def _set_task(self, name: str) -> None:
        if self.task is not None and self.task.name == name:
            return
        with self._scene_lock:      # the render thread must not draw a half-replaced overlay
            self._replace_task(get_task(name))

    def _replace_task(self, task) -> None:
        self.task = task
        if self.overlay is not None:
            self.overlay.remove()
        world = task.frame.origin + task.polyline @ task.frame.axes.T
        self.overlay = TaskOverlay(self.viser, world)
        axes = task.frame.axes.T                     # (dim, 3)
        center = world.mean(axis=0)
        # From across the table, facing the robot: the arm is behind the workspace and
        # never hides the cup or the path (seen from behind the robot it does).
        pos, look, up, right, cup = look_camera(center, axes[:2], distance=0.9, elevation_deg=55.0,
                                               azimuth_deg=180.0)
        m2 = screen_mapping(axes[:2], right, cup)
        mapping = np.zeros((task.dim, task.dim))
        mapping[:2, :2] = m2
        if task.dim == 3:                            # right stick y: along the plane normal
            mapping[2, 2] = 1.0
        self.channel.mapping = mapping
        self.camera = (pos, look, up)
        self.viser.initial_camera.position = tuple(pos)
        self.viser.initial_camera.look_at = tuple(look)
        self.viser.initial_camera.up = tuple(up)
        for client in self.viser.get_clients().values():
            self._aim(client)
        self._trail.clear()
        self._proj_hist.clear()
        self._apply_overlay_visibility()

    def _aim(self, client) -> None:
        pos, look, up = self.camera
        with client.atomic():
            client.camera.up_direction = tuple(up)
            client.camera.position = tuple(pos)
            client.camera.look_at = tuple(look)

    def _apply_overlay_visibility(self) -> None:
        if self.overlay is not None:
            on = self.overlays_on
            self.overlay.set_visible(ghost="projection" in on or "ghost" in on,
                                     constraint="inferred_constraint" in on,
                                     trail="trail" in on)

    # ---- browser callbacks (web thread) ---------------------------------------------
    def _config(self) -> dict:
        return {"send_hz": 60, "deadzone": self.channel.deadzone, "dim": self.task.dim if self.task else 2,
                "viewer": {"port": self.viser.get_port(), "websocket": self.viewer_websocket,
                           "url": self.viewer_url}}

    def _on_open(self, peer: Peer) -> None:
        if peer.role == "participant":
            with self._peers_lock:
                if self.controller is None:
                    self.controller = peer
                    self.channel.reset(owner=peer)
                    role = "controller"
                else:
                    role = "observer"
            self.web.send(peer, {"type": "hello", "role": role, "config": self._config()})
            self._post("connect", peer=peer.id, role=role)
        else:
            self.web.send(peer, {"type": "hello", "role": "console", "config": self._config()})

    def _on_close(self, peer: Peer) -> None:
        if peer.role != "participant":
            return
        with self._peers_lock:
            if self.controller is not peer:
                self._post("observer_left", peer=peer.id)
                return
            rest = [p for p in self.web.peers.values() if p.role == "participant"]
            self.controller = rest[0] if rest else None
            self.channel.reset(owner=self.controller)
        self._post("disconnect", peer=peer.id)
        if self.controller is not None:
            self.web.send(self.controller, {"type": "role", "role": "controller"})

    def _on_message(self, peer: Peer, text) -> None:
        if peer.role == "participant":
            if isinstance(text, str) and '"input"' in text[:40]:
                self.channel.submit(text, owner=peer)   # validated there; never raises
                return
            if peer is not self.controller:
                return
            msg = _json(text)
            if msg is None or msg.get("type") != "action":
                self._post("bad_message", peer=peer.id, detail=str(text)[:80])
                return
            self._post("action", peer=peer.id, msg=msg)
        else:   # the console: its socket was opened with the token
            msg = _json(text)
            if msg is None or msg.get("type") != "command":
                return
            self._post("command", peer=peer.id, msg=msg)

    def _post(self, kind: str, **fields) -> None:
        try:
            self._queue.put_nowait((kind, fields))
        except queue.Full:
            pass   # a flood of messages: drop, the loop must keep its rate

    # ---- control thread ---------------------------------------------------------------
    def _control_loop(self) -> None:
        # Small eigh/SVD calls: multithreaded BLAS only adds contention with the render
        # and web threads (40x slower under load, docs/method.md). Limits are process-wide.
        from threadpoolctl import threadpool_limits  # noqa: PLC0415
        threadpool_limits(1)
        period = 1.0 / self.rate_hz
        next_t = time.perf_counter()
        while not self._stop.is_set():
            t0 = time.perf_counter()
            try:
                self._step(period)
            except Exception as exc:  # never let the loop die: log, pause, carry on
                self._log_error(exc)
            dt = time.perf_counter() - t0
            self.stats["tick_ms"].append(1000 * dt)
            self.stats["ticks"] += 1
            next_t += period
            late = time.perf_counter() - next_t
            if late > period:           # a whole period missed: skip, do not bunch up
                missed = int(late / period)
                self.stats["dropped_ticks"] += missed
                next_t += missed * period
            time.sleep(max(0.0, next_t - time.perf_counter()))

    def _log_error(self, exc: Exception) -> None:
        import traceback
        traceback.print_exception(exc)
        try:
            self.session.log("error", error=f"{type(exc).__name__}: {exc}"[:300])
        except Exception:
            pass

    def _step(self, period: float) -> None:
        self._drain()
        fl = self.flow
        fl.update()
        if self.session.state == State.DONE:
            self.finished.set()
        spec = self.session.current
        if spec is not None and fl.kind in ("instructions_trial", "ready", "countdown"):
            self._prepare(spec)
        if self.runner is not None and fl.state == State.RUNNING:
            self._trial_tick(period)
        self._publish()

    def _prepare(self, spec) -> None:
        """Put the arm at the start of the coming trial so the participant sees it."""
        key = (spec.trial_index, self.session.attempt)
        if getattr(self, "_prepared", None) == key:
            return
        self._prepared = key
        self._set_task(spec.task)
        self.runner = make_runner(self.robot, spec, self.rate_hz)
        self._trial_t, self._devs, self._last_rec = 0.0, [], {}
        self._trail.clear()
        self._proj_hist.clear()

    def _start_trial(self, spec) -> None:
        """Flow callback when the countdown ends; the runner was made by `_prepare`."""
        self._trial_t, self._devs = 0.0, []

    def _trial_tick(self, period: float) -> None:
        sample = self.channel.latest()
        now = time.monotonic()
        fault = None
        if self.controller is None:
            fault = "disconnected"
        elif sample.stale:
            fault = "input_stale"
        if sample.focused != self._focused and not sample.stale:
            # an unfocused page sends zeros (the arm holds) but does not pause: on a
            # one-PC setup the experimenter clicking the console must not stop the study
            self._focused = sample.focused
            self._safe_log("participant_focus", focused=sample.focused)
        paused = self.session.state == State.PAUSED
        if fault and not paused:
            self.flow.pause(fault)
            self.pause_reason = fault
            paused = True
        elif paused and self.pause_reason in AUTO_PAUSE and fault is None:
            self._fresh_since = self._fresh_since or now
            if (now - self._fresh_since) * 1000 >= RESUME_AFTER_MS:
                self.flow.resume()
                self.pause_reason, self._fresh_since = None, None
                paused = False
        if fault is not None:
            self._fresh_since = None
        u = np.zeros(self.task.dim) if paused else sample.u
        age = sample.age_ms if math.isfinite(sample.age_ms) else 1e6
        rec = self.runner.tick(u, age, paused)
        self.session.tick(rec)
        self._last_rec = rec
        self._trial_t = self.runner.elapsed_s
        if not paused:
            d = num(rec.get("deviation_m"))
            if d is not None:
                self._devs.append(d)
            if sample.seq != self._tick_seq[0]:
                self._tick_seq = (sample.seq, now - sample.age_ms / 1000)
        if self.runner.finished:
            self.flow.trial_finished(self.runner.summary())
            self.runner = None

    def _drain(self) -> None:
        for _ in range(200):
            try:
                kind, f = self._queue.get_nowait()
            except queue.Empty:
                return
            if kind == "action":
                m = f["msg"]
                sid = m.get("screen_id")
                if isinstance(sid, bool) or not isinstance(sid, int):
                    continue
                payload = {k: m[k] for k in ("value", "values") if k in m}
                try:
                    self.flow.action(str(m.get("name"))[:20], sid, payload)
                except FlowError as exc:
                    self._note(f"ignored: {exc}")
            elif kind == "command":
                self._command(f["msg"])
            elif kind in ("connect", "disconnect"):
                self._safe_log(f"participant_{kind}", peer=f["peer"], role=f.get("role"))
                if kind == "disconnect" and self.controller is None and self.flow.state == State.RUNNING \
                        and self.session.state != State.PAUSED:
                    self.flow.pause("disconnected")
                    self.pause_reason = "disconnected"
            elif kind == "bad_message":
                self._note(f"bad message from page {f['peer']}: {f['detail']}")

    def _safe_log(self, type_: str, **fields) -> None:
        try:
            self.session.log(type_, **fields)
        except SessionError:
            pass

    def _note(self, text: str) -> None:
        self._events.append({"t": time.time(), "type": "note", "detail": text[:200]})

    def _command(self, m: dict) -> None:
        name = m.get("name")
        try:
            if name == "pause":
                if self.session.state != State.PAUSED:
                    self.flow.pause("experimenter")
                elif self.pause_reason != "experimenter":   # already fault-paused: now it stays
                    self.session.log("pause_taken_over", reason="experimenter", was=self.pause_reason)
                self.pause_reason = "experimenter"
            elif name == "resume":
                if self.session.state == State.PAUSED:
                    self.flow.resume()
                    self.pause_reason = None
            elif name in ("abort", "redo"):
                self.flow.abort("experimenter", redo=name == "redo")
                self.runner, self.pause_reason, self._prepared = None, None, None
            elif name == "skip":
                self.flow.skip()
            elif name == "end":
                self.session.end_session("experimenter")
                self.runner = None
            elif name == "note":
                text = m.get("text")
                if isinstance(text, str) and text.strip():
                    self.session.log("note", text=text.strip()[:2000])
            elif name == "overlay":
                k, on = m.get("overlay"), m.get("on")
                if k in ("constraint", "inferred_constraint"):
                    k = "inferred_constraint"
                if k in ("inferred_constraint", "ghost", "projection", "confidence", "trail", "timer") \
                        and isinstance(on, bool):
                    (self.overlays_on.add if on else self.overlays_on.discard)(k)
                    self._apply_overlay_visibility()
                    self.session.log("overlay", overlay=k, on=on)
            else:
                self._note(f"unknown command {str(name)[:30]!r}")
        except (SessionError, FlowError) as exc:
            self._note(f"{name}: {exc}")

    def _on_event(self, ev: dict) -> None:
        detail = ", ".join(f"{k}={v}" for k, v in ev.items()
                           if k not in ("t", "type", "from", "to", "attempt") and v not in (None, "", {}, []))
        self._events.append({"t": ev.get("t", time.time()), "type": ev.get("type"), "detail": detail[:200]})
        self._rows = None        # trials.csv only changes with an event: re-read it then

    # ---- what the render thread draws ----------------------------------------------
    def _publish(self) -> None:
        rec, task = self._last_rec, self.task
        poses = self.scene.snapshot(self.robot.data)
        cursor = ghost = proj = None
        s = vec(rec, "s") if rec else None
        if s is not None and len(s) == task.dim:
            cursor = task.to_world(s)
            self._trail.append(cursor)
            su, pj = vec(rec, "s_user"), vec(rec, "proj")
            if su is not None and len(su) == task.dim:
                ghost = task.to_world(su + 5 * (su - s))     # 5 ticks ahead: visible, not twitchy
            if pj is not None and len(pj) == task.dim and np.all(np.isfinite(pj)):
                proj = task.to_world(pj)
                self._proj_hist.append(proj)
        else:
            cursor = self.robot.ee_world() if hasattr(self.robot, "ee_world") else None
        # The histories are copied only for an overlay that draws them (60 copies a second otherwise)
        on = self.overlays_on
        self._frame = Frame(poses, cursor, ghost, proj,
                            np.array(self._trail) if "trail" in on and len(self._trail) > 1 else None,
                            np.array(self._proj_hist) if "inferred_constraint" in on and self._proj_hist else None)
        self._n_pub += 1
        if self._n_pub % 2 == 0:       # screens: ~30 Hz is plenty
            self._states = self._screen_states(console=self._n_pub % 12 == 0)

    # ---- render thread ----------------------------------------------------------------
    def _render_loop(self) -> None:
        period = 1.0 / self.render_hz
        next_t = time.perf_counter()
        k = 0
        while not self._stop.is_set():
            try:
                self._render(k)
            except Exception as exc:
                self._log_error(exc)
            k += 1
            next_t += period
            if time.perf_counter() > next_t + period:
                self.stats["render_late"] += 1
                next_t = time.perf_counter()
            time.sleep(max(0.0, next_t - time.perf_counter()))

    def _render(self, k: int) -> None:
        fr = self._frame
        if fr is not None and fr.poses is not None:
            with self._scene_lock:
                self._draw(fr, k)
        states = self._states
        if states is not None and states is not self._sent_states:
            self._sent_states = states
            self._send_states(*states)

    def _draw(self, fr: Frame, k: int) -> None:
        """Arm and overlays in one atomic batch, then flushed so the browser gets it now."""
        t0 = time.perf_counter()
        seq = self._tick_seq
        with self.viser.atomic():
            self.scene.push(fr.poses)
            if self.overlay is not None and fr.cursor is not None:
                self.overlay.update(fr.cursor,
                                    ghost_world=fr.projection if "projection" in self.overlays_on else fr.ghost,
                                    constraint_world=fr.constraint,
                                    trail_world=fr.trail if k % 6 == 0 else None)
        self.viser.flush()
        if seq[0] >= 0 and seq[0] != self._lat_seq:
            self._lat_seq = seq[0]
            self.latency_ms.append(1000 * (time.monotonic() - seq[1]))
        self.stats["pose_push_ms"].append(1000 * (time.perf_counter() - t0))
        self.stats["frames"] += 1

    def _send_states(self, participant: dict, console: dict | None) -> None:
        """Render thread: send what the control thread prepared."""
        for p in list(self.web.peers.values()):
            if p.role != "participant":
                continue
            role = "controller" if p is self.controller else "observer"
            self.web.send(p, {**participant, "role": role}, latest_only=True)
        if console is not None:
            self.web.broadcast("console", console, latest_only=True)

    def _screen_states(self, console: bool):
        """Control thread: the participant's screen and (sometimes) the console's view."""
        fl = self.flow
        screen = fl.screen()
        sample = self.channel.latest()
        rec = self._last_rec if fl.state == State.RUNNING else {}
        conf = num(rec.get("c")) if rec and "confidence" in self.overlays_on else None
        spec = self.session.current
        t = {"elapsed": round(self._trial_t, 2), "limit": spec.time_limit_s} \
            if spec is not None and fl.kind == "trial" and "timer" in self.overlays_on else None
        banner = None
        if self.session.state == State.PAUSED:
            banner = {"experimenter": "Paused by the experimenter — please wait.",
                      "disconnected": "Connection lost — the robot is holding still.",
                      "input_stale": "No input — move the stick or press a key to continue.",
                      }.get(self.pause_reason or "", "Paused.")
        elif fl.kind == "trial" and not sample.focused and not sample.stale:
            banner = "This window is not focused: click it to drive the robot."
        received = [round(v, 3) for v in sample.raw[:2]] if not sample.stale else [0, 0]
        dev = num(rec.get("deviation_m")) if rec and "deviation" in self.overlays_on else None
        part = participant_state(screen, fl.progress(), "", time=t, banner=banner, confidence=conf,
                                 received=received, deviation_mm=None if dev is None else round(1000 * dev))
        return part, (self._console_state(screen, sample, rec, t) if console else None)

    def _console_state(self, screen, sample, rec, t) -> dict:
        s, spec = self.session, self.session.current
        c = self.controller
        if self._rows is None:
            self._rows = s.store.trial_rows()[-30:]
        rows = self._rows
        return {"type": "console", "study": s.meta["study"], "participant": s.meta["participant"],
                "session": s.meta["session"], "progress": self.flow.progress(), "screen": screen.kind,
                "state": s.state.value, "paused": self.pause_reason if s.state == State.PAUSED else None,
                "trial": None if spec is None else {"index": spec.trial_index, "block": spec.block,
                                                    "task": spec.task, "condition": spec.condition,
                                                    "attempt": s.attempt},
                "time": t or ({"elapsed": round(self._trial_t, 2), "limit": spec.time_limit_s}
                              if spec is not None and screen.kind == "trial" else None),
                "deviation_m": num(rec.get("deviation_m")) if rec else None,
                "mean_deviation_m": float(np.mean(self._devs)) if self._devs else None,
                "confidence": num(rec.get("c")) if rec else None,
                "link": "connected" if c else "no participant page",
                "input": {"source": sample.source, "age_ms": num(sample.age_ms, 1e9),
                          "u": [round(float(x), 3) for x in sample.u]},
                "overlays": {"constraint": "inferred_constraint" in self.overlays_on,
                             "ghost": "ghost" in self.overlays_on or "projection" in self.overlays_on,
                             "confidence": "confidence" in self.overlays_on},
                "events": list(self._events)[-25:], "summary": rows}


def _json(text):
    try:
        v = json.loads(text)
    except (TypeError, ValueError, RecursionError):
        return None
    return v if isinstance(v, dict) else None
