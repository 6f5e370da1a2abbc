"""`constraint-study bench loop`: the live server loop under a scripted browser.

Runs a real SessionServer on loopback with a scripted participant (its own
socket, input at 60 Hz) and a scripted viewer (viser's socket, decoding every
frame), through one trial, twice: a baseline with no assistant, then the
assistant at window M (default 300). Reports, per run: control-tick time
median/p99, dropped ticks, input-to-pose latency (scripted client: input
sent -> first arm pose frame received, on loopback; and server side: input
arrival -> poses flushed), frames and bytes per second to the browser.
"""
from __future__ import annotations

import argparse
import json
import os
import tempfile
import textwrap
import threading
import time
from pathlib import Path

import numpy as np

PROTOCOL = """
version = 1
[study]
name = "bench_loop"
[design]
factors = {{ assistance = ["x"] }}
task = "line"
counterbalance = "fixed"
[levels.assistance.x]
assistance = {assistance}
[timing]
time_limit_s = {limit}
ready_countdown_s = 0
[training]
trials = 0
[questionnaire]
likert = []
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seconds", type=float, default=60.0, help="trial length per run (default 60)")
    p.add_argument("--baseline-seconds", type=float, default=None,
                   help="length of the unassisted baseline run (default: --seconds)")
    p.add_argument("--rate-hz", type=float, default=60.0, help="control rate (default 60)")
    p.add_argument("--input-hz", type=float, default=60.0, help="scripted client's send rate (default 60)")
    p.add_argument("--window", type=int, default=300, help="assistant window M (default 300)")
    p.add_argument("--json", default=None, help="write the numbers to this JSON file")


class ScriptedParticipant:
    """The participant page's part: actions through the screens, then a stick that
    rests 0.5 s and then circles for 1 s (each rest->move is one latency probe)."""

    def __init__(self, url: str, hz: float):
        from websockets.sync.client import connect  # noqa: PLC0415
        self.ws = connect(url, max_queue=None, close_timeout=1)
        self.hz = hz
        self.bytes = 0
        self.state: dict = {}
        self.onsets: list[float] = []
        self.sent = 0
        self._stop = threading.Event()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        try:
            for raw in self.ws:
                self.bytes += len(raw)
                m = json.loads(raw)
                if m.get("type") == "state":
                    self.state = m
        except Exception:
            pass

    def press_through(self, want: str, timeout: float = 20.0) -> None:
        t0, seq = time.time(), 0
        while self.state.get("screen") != want:
            if time.time() - t0 > timeout:
                raise RuntimeError(f"scripted client stuck on screen {self.state.get('screen')!r}")
            sid = self.state.get("screen_id")
            if sid is not None and self.state.get("button"):
                self.ws.send(json.dumps({"type": "action", "name": "next", "screen_id": sid}))
            seq += 1
            time.sleep(0.15)

    def drive(self, seconds: float) -> None:
        period, seq = 1.0 / self.hz, 10_000
        t0 = time.perf_counter()
        next_t, moving = t0, False
        while not self._stop.is_set() and time.perf_counter() - t0 < seconds:
            t = time.perf_counter() - t0
            phase = t % 1.5
            if phase < 0.5:
                axes, now_moving = [0.0, 0.0], False
            else:
                w = 2 * np.pi * (phase - 0.5)          # one circle per second
                axes, now_moving = [0.9 * float(np.cos(w)), 0.9 * float(np.sin(w))], True
            seq += 1
            sent_at = time.perf_counter()
            self.ws.send(json.dumps({"type": "input", "seq": seq, "t": sent_at * 1000, "axes": axes,
                                     "a": False, "source": "script", "focused": True}))
            self.sent += 1
            if now_moving and not moving:
                self.onsets.append(sent_at)
            moving = now_moving
            next_t += period
            time.sleep(max(0.0, next_t - time.perf_counter()))

    def close(self) -> None:
        self._stop.set()
        self.ws.close()


class ScriptedViewer:
    """viser's browser side: receives and decodes every frame, notes when arm poses arrive."""

    def __init__(self, port: int):
        import msgspec  # noqa: PLC0415 - viser's own dependencies
        import viser  # noqa: PLC0415
        import zstandard  # noqa: PLC0415
        from websockets.sync.client import connect  # noqa: PLC0415
        self.ws = connect(f"ws://127.0.0.1:{port}", subprotocols=[f"viser-v{viser.__version__}"],
                          max_queue=None, max_size=None, close_timeout=1)
        self._decode, self._zstd = msgspec.msgpack.decode, zstandard.ZstdDecompressor()
        self.bytes = 0
        self.frames: list[tuple[float, int, int]] = []     # (t, bytes, arm pose updates)
        self.tool: list[tuple[float, np.ndarray]] = []     # (t, position) of the last arm body
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        try:
            for raw in self.ws:
                t = time.perf_counter()
                n, c = int.from_bytes(raw[:8], "little"), int.from_bytes(raw[8:16], "little")
                inner = self._decode(self._zstd.decompress(raw[16:16 + c], max_output_size=n))
                arm = [m for m in inner["messages"] if m.get("type") == "SetPositionMessage"
                       and str(m.get("name", "")).startswith("/world/b")]
                poses = len(arm)
                last = max(arm, key=lambda m: int(str(m["name"])[8:].split("_")[0]), default=None)
                if last is not None:
                    self.tool.append((t, np.asarray(last["position"], float)))
                self.bytes += len(raw)
                self.frames.append((t, len(raw), poses))
        except Exception:
            pass

    def close(self) -> None:
        self.ws.close()


def latencies(onsets, tool, move_m: float = 5e-4) -> list[float]:
    """For each rest->move onset: time until a received frame shows the arm's last body
    more than `move_m` from where it rested (settling after a rest moves it far less)."""
    if not tool:
        return []
    ts = np.array([t for t, _ in tool])
    ps = np.array([p for _, p in tool])
    out = []
    for t0 in onsets:
        i = np.searchsorted(ts, t0)            # first frame after the onset
        if i == 0 or i >= len(ts):
            continue
        rest = ps[i - 1]
        moved = np.flatnonzero(np.linalg.norm(ps[i:] - rest, axis=1) > move_m)
        if len(moved) and ts[i + moved[0]] - t0 < 0.5:
            out.append(1000.0 * (ts[i + moved[0]] - t0))
    return out


def one_run(label: str, seconds: float, assistance: str, args) -> dict:
    from app.server import SessionServer  # noqa: PLC0415
    from study.session import Session  # noqa: PLC0415
    with tempfile.TemporaryDirectory() as tmp:
        proto = Path(tmp) / "bench.toml"
        proto.write_text(textwrap.dedent(PROTOCOL.format(assistance=assistance, limit=seconds + 30)))
        session = Session.create(proto, "BENCH", Path(tmp) / "data")
        srv = SessionServer(session, port=0, viewer_port=0, rate_hz=args.rate_hz, verbose=False).start()
        viewer = part = None
        try:
            viewer = ScriptedViewer(srv.viser.get_port())
            part = ScriptedParticipant(f"ws://127.0.0.1:{srv.web.port}/ws/participant", args.input_hz)
            part.press_through("trial")
            ticks0, drop0 = srv.stats["ticks"], srv.stats["dropped_ticks"]
            n_tick0, n_lat0 = len(srv.stats["tick_ms"]), len(srv.latency_ms)
            vb0, pb0, nf0 = viewer.bytes, part.bytes, len(viewer.frames)
            t0 = time.perf_counter()
            part.drive(seconds)
            wall = time.perf_counter() - t0
            ticks = srv.stats["ticks"] - ticks0
            time.sleep(0.2)
            tick_ms = np.array(list(srv.stats["tick_ms"])[n_tick0:])
            server_lat = np.array(list(srv.latency_ms)[n_lat0:])
            frames = [f for f in viewer.frames[nf0:] if f[0] >= t0]
            lat = np.array(latencies(part.onsets, [x for x in viewer.tool if x[0] >= t0]))
            paused = srv.session.state.value == "paused"
            return {
                "run": label, "seconds": round(wall, 2), "ticks": ticks,
                "tick_hz": round(ticks / wall, 2),
                "tick_ms_median": round(float(np.median(tick_ms)), 3),
                "tick_ms_p99": round(float(np.percentile(tick_ms, 99)), 3),
                "tick_ms_max": round(float(tick_ms.max()), 3),
                "dropped_ticks": srv.stats["dropped_ticks"] - drop0,
                "input_sent": part.sent, "input_accepted": srv.channel.stats.accepted,
                "latency_client_ms_median": round(float(np.median(lat)), 1) if len(lat) else None,
                "latency_client_ms_p95": round(float(np.percentile(lat, 95)), 1) if len(lat) else None,
                "latency_probes": int(len(lat)),
                "latency_server_ms_median": round(float(np.median(server_lat)), 1) if len(server_lat) else None,
                "viewer_frames_per_s": round(len(frames) / wall, 1),
                "viewer_bytes_per_s": round((viewer.bytes - vb0) / wall),
                "page_bytes_per_s": round((part.bytes - pb0) / wall),
                "paused_at_end": paused,
            }
        finally:
            for c in (part, viewer):
                if c is not None:
                    c.close()
            srv.stop()


def run(args) -> int:
    base_s = args.seconds if args.baseline_seconds is None else args.baseline_seconds
    assisted = (f'{{ confidence = "c1", window = {args.window}, components = 3, kernel = "poly", '
                f'degree = 3, gamma1 = 2.0 }}')
    results = [one_run("baseline (no assistant)", base_s, '{ confidence = "none" }', args),
               one_run(f"assistant c1, M = {args.window}", args.seconds, assisted, args)]
    info = {"benchmark": "loop", "rate_hz": args.rate_hz, "input_hz": args.input_hz,
            "window": args.window, "cpus": os.cpu_count(),
            "load_average_1min": round(os.getloadavg()[0], 2), "runs": results}
    keys = [k for k in results[0] if k != "run"]
    w = max(len(k) for k in keys)
    print(f"{'':{w}}  " + "  ".join(f"{r['run']:>26}" for r in results))
    for k in keys:
        print(f"{k:{w}}  " + "  ".join(f"{str(r[k]):>26}" for r in results))
    print(f"(rate {args.rate_hz} Hz, {os.cpu_count()} CPUs, load average {info['load_average_1min']})")
    if args.json:
        Path(args.json).write_text(json.dumps(info, indent=2))
    return 0
