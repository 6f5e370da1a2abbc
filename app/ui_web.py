"""The app's own web endpoint: the participant page, the console page, and the
WebSockets that carry input in and screens out.

Why our own page and socket rather than injecting a script through viser's
internal RunJavascriptMessage: the page, its input script and its protocol
then belong to this app and survive viser upgrades; viser's viewer is embedded
in an iframe from viser's own port and only its public Python API is used.
The cost is a second port; docs/browser.md says how to tunnel or proxy both.

Everything runs on one asyncio loop in a daemon thread; other threads talk to
it only through `broadcast`, which is thread-safe and never blocks.
"""
from __future__ import annotations

import asyncio
import hmac
import http
import itertools
import json
import secrets
import threading
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

import websockets
from websockets.asyncio.server import ServerConnection, serve
from websockets.datastructures import Headers
from websockets.http11 import Request, Response

WEB_DIR = Path(__file__).resolve().parent / "web"
STATIC = {"participant.js": "application/javascript", "console.js": "application/javascript",
          "style.css": "text/css; charset=utf-8"}
MAX_IN_BYTES = 16 * 1024   # browser messages are tiny; anything bigger is refused


@dataclass(eq=False)
class Peer:
    id: int
    role: str                 # "participant" or "console"
    conn: ServerConnection
    meta: dict = field(default_factory=dict)


def _resp(status: int, body: bytes, ctype: str = "text/plain; charset=utf-8") -> Response:
    return Response(status, http.HTTPStatus(status).phrase,
                    Headers({"Content-Type": ctype, "Content-Length": str(len(body)),
                             "Cache-Control": "no-store"}), body)


class WebEndpoint:
    """HTTP pages + WebSockets on `host:port`. Callbacks run on the web thread:
    on_open(peer), on_message(peer, text), on_close(peer)."""

    def __init__(self, host: str, port: int, on_open, on_message, on_close,
                 token: str | None = None):
        self.host, self.port = host, port
        self.token = token or secrets.token_urlsafe(16)
        self.on_open, self.on_message, self.on_close = on_open, on_message, on_close
        self.peers: dict[int, Peer] = {}
        self.bytes_sent = 0
        self.messages_in = 0
        self._ids = itertools.count(1)
        self._loop: asyncio.AbstractEventLoop | None = None
        self._ready = threading.Event()
        self._stop: asyncio.Future | None = None
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="web", daemon=True)

    # ---- lifecycle ------------------------------------------------------------
    def start(self) -> "WebEndpoint":
        self._thread.start()
        self._ready.wait(10)
        if self._error:
            raise OSError(f"could not serve the participant page on {self.host}:{self.port}: {self._error}")
        return self

    def stop(self) -> None:
        if self._loop and self._stop and not self._stop.done():
            self._loop.call_soon_threadsafe(self._stop.set_result, None)
        self._thread.join(5)

    def _run(self) -> None:
        self._loop = asyncio.new_event_loop()
        try:
            self._loop.run_until_complete(self._main())
        except BaseException as exc:  # port in use etc.: reported by start()
            self._error = exc
            self._ready.set()

    async def _main(self) -> None:
        self._stop = self._loop.create_future()
        async with serve(self._handler, self.host, self.port, process_request=self._http,
                         max_size=MAX_IN_BYTES, compression=None, close_timeout=1) as server:
            self.port = server.sockets[0].getsockname()[1]
            self._ready.set()
            await self._stop

    # ---- HTTP -----------------------------------------------------------------
    def token_ok(self, query: str) -> bool:
        given = parse_qs(query).get("token", [""])[0]
        return hmac.compare_digest(given.encode(), self.token.encode())

    def _http(self, conn: ServerConnection, request: Request):
        url = urlsplit(request.path)
        path = url.path
        if request.headers.get("Upgrade", "").lower() == "websocket":
            if path == "/ws/participant":
                return None
            if path == "/ws/console":
                return None if self.token_ok(url.query) else _resp(403, b"console: wrong or missing token")
            return _resp(404, b"no such socket")
        if path in ("/", "/index.html"):
            return _resp(200, (WEB_DIR / "participant.html").read_bytes(), "text/html; charset=utf-8")
        if path == "/console":
            if not self.token_ok(url.query):
                return _resp(403, b"The experimenter console needs the token printed when the server started.")
            return _resp(200, (WEB_DIR / "console.html").read_bytes(), "text/html; charset=utf-8")
        if path.startswith("/static/") and path[8:] in STATIC:
            return _resp(200, (WEB_DIR / path[8:]).read_bytes(), STATIC[path[8:]])
        if path == "/favicon.ico":
            return _resp(204, b"")
        return _resp(404, b"not found")

    # ---- sockets --------------------------------------------------------------
    async def _handler(self, conn: ServerConnection) -> None:
        role = "console" if urlsplit(conn.request.path).path == "/ws/console" else "participant"
        peer = Peer(next(self._ids), role, conn)
        self.peers[peer.id] = peer
        try:
            self._safe(self.on_open, peer)
            async for text in conn:
                self.messages_in += 1
                if isinstance(text, bytes):
                    text = text[:MAX_IN_BYTES]
                self._safe(self.on_message, peer, text)
        except websockets.exceptions.ConnectionClosed:
            pass
        finally:
            self.peers.pop(peer.id, None)
            self._safe(self.on_close, peer)

    @staticmethod
    def _safe(fn, *args) -> None:
        try:
            fn(*args)
        except Exception as exc:  # a callback bug must not kill the socket loop
            import traceback
            traceback.print_exception(exc)

    def send(self, peer: Peer, obj: dict, latest_only: bool = False) -> None:
        """Thread-safe: queue one JSON message to one peer (latest_only: may be
        replaced by a newer one before it goes out)."""
        self._post([peer], json.dumps(obj, separators=(",", ":"), allow_nan=False), latest_only)

    def broadcast(self, role: str, obj: dict, latest_only: bool = False) -> None:
        """Thread-safe: queue one JSON message to every peer of `role`."""
        peers = [p for p in list(self.peers.values()) if p.role == role]
        if peers:
            self._post(peers, json.dumps(obj, separators=(",", ":"), allow_nan=False), latest_only)

    def _post(self, peers, text: str, latest_only: bool = False) -> None:
        if self._loop is None or self._loop.is_closed():
            return

        def go():
            for p in peers:
                if p.id in self.peers:
                    self._enqueue(p, text, latest_only)
        try:
            self._loop.call_soon_threadsafe(go)
        except RuntimeError:
            pass  # loop shutting down

    def _enqueue(self, p: Peer, text: str, latest_only: bool) -> None:
        """One send in flight per peer. Screen states keep only the newest, so a
        stalled tab costs one message of memory, not a growing backlog."""
        q = p.meta.setdefault("queue", [])
        if latest_only:
            p.meta["latest"] = text
        else:
            q.append(text)
        if not p.meta.get("busy"):
            p.meta["busy"] = True
            asyncio.ensure_future(self._drain(p))

    async def _drain(self, p: Peer) -> None:
        q = p.meta["queue"]
        try:
            while p.id in self.peers:
                if q:
                    text = q.pop(0)
                elif p.meta.get("latest") is not None:
                    text, p.meta["latest"] = p.meta["latest"], None
                else:
                    break
                self.bytes_sent += len(text)
                await p.conn.send(text)
        except websockets.exceptions.ConnectionClosed:
            pass
        finally:
            p.meta["busy"] = False
