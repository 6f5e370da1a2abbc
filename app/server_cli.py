"""`constraint-study serve`: run one participant's session in the browser."""
from __future__ import annotations

import argparse
import signal
import sys
import threading
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--protocol", help="protocol TOML, e.g. protocols/demo.toml")
    p.add_argument("--participant", help="participant ID, e.g. P07 (letters, digits, _ -)")
    p.add_argument("--session", default="s01", help="session ID (default s01)")
    p.add_argument("--participant-index", type=int, default=None,
                   help="row of the counterbalancing scheme (default: the next one in this study)")
    p.add_argument("--data", default="data", help="where sessions are written (default ./data)")
    p.add_argument("--resume", nargs="?", const=True, default=None, metavar="SESSION_DIR",
                   help="continue an interrupted session (the trial in progress is redone): either "
                        "data/<study>/<participant>/<session>, or bare with --protocol and --participant")
    p.add_argument("--host", default="127.0.0.1", help="interface to serve on (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8080, help="participant/console page port (default 8080)")
    p.add_argument("--viewer-port", type=int, default=None, help="viser's port (default PORT+1)")
    p.add_argument("--viewer-url", default=None,
                   help="URL of viser's page as the browser sees it, behind a proxy (e.g. https://viewer.lab.org/)")
    p.add_argument("--viewer-websocket", default=None,
                   help="URL of viser's socket as the browser sees it, behind a proxy (e.g. wss://viewer.lab.org)")
    p.add_argument("--rate-hz", type=float, default=60.0, help="control rate (default 60)")
    p.add_argument("--token", default=None, help="console token (default: random, printed)")
    p.add_argument("--exit-when-done", action="store_true", help="stop when the session is complete")


def open_session(args):
    from study.protocol import ProtocolError, load_protocol  # noqa: PLC0415
    from study.session import Session, SessionError  # noqa: PLC0415
    from study.storage import SessionExists, StorageError  # noqa: PLC0415
    if isinstance(args.resume, str):
        # The session folder holds its own protocol copy, so nothing else is needed.
        session_dir = Path(args.resume)
        if not (session_dir / "session.json").exists():
            raise SystemExit(f"serve --resume: no session at {session_dir} (session.json missing)")
        try:
            return Session.resume(session_dir, protocol_path=args.protocol)
        except (SessionError, StorageError, ValueError) as exc:
            raise SystemExit(f"serve: {exc}")
    if not args.protocol or not args.participant:
        raise SystemExit("serve: --protocol and --participant are required "
                         "(or --resume data/<study>/<participant>/<session>)")
    try:
        protocol = load_protocol(args.protocol)
    except FileNotFoundError:
        raise SystemExit(f"serve: protocol file {args.protocol}: no such file")
    except ProtocolError as exc:
        raise SystemExit(f"serve: the protocol has problems:\n{exc}")
    session_dir = Path(args.data) / protocol.name / args.participant / args.session
    try:
        if args.resume:
            if not (session_dir / "session.json").exists():
                raise SystemExit(f"serve --resume: no session at {session_dir} (session.json missing)")
            return Session.resume(session_dir, protocol_path=args.protocol)
        return Session.create(protocol, args.participant, args.data, session=args.session,
                              participant_index=args.participant_index)
    except SessionExists:
        raise SystemExit(f"serve: {session_dir} already exists; add --resume to continue it, "
                         f"or choose another --session")
    except (SessionError, StorageError, ValueError) as exc:
        raise SystemExit(f"serve: {exc}")


def run(args) -> int:
    from app.server import SessionServer  # noqa: PLC0415 - heavy imports only here
    session = open_session(args)
    try:
        server = SessionServer(session, host=args.host, port=args.port, viewer_port=args.viewer_port,
                               rate_hz=args.rate_hz, token=args.token,
                               viewer_websocket=args.viewer_websocket,
                               viewer_url=args.viewer_url).start()
    except OSError as exc:
        session.close()
        raise SystemExit(f"serve: {exc} (is another server running? try --port)")
    m = session.meta
    print(f"study        {m['study']}   participant {m['participant']}   session {m['session']}")
    print(f"data         {session.path}")
    print(f"participant  {server.participant_url}")
    print(f"experimenter {server.console_url}")
    print("Ctrl-C stops the server; `--resume` continues the session later.", flush=True)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        while not stop.is_set():
            if server.finished.wait(0.5) and args.exit_when_done:
                break
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()
    print(f"session {session.meta.get('status', '?')}: {session.path}", file=sys.stderr)
    return 0
