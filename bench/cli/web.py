"""``bench web``: the dashboard over the results database (docs/architecture.md §14)."""

from __future__ import annotations

import argparse
import json
import socket
import sys
from pathlib import Path
from typing import Any

from core.net import is_loopback

from .common import EXIT_OK, UsageError, add_db, add_json, err


def _listen(host: str, port: int) -> socket.socket:
    """A listening TCP socket on ``host``:``port`` (0: any free port); UsageError saying
    why it cannot be had (the address in use, not this machine's)."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host.strip("[]"), port))
        sock.listen(128)
    except OSError as e:
        sock.close()
        raise UsageError(f"cannot listen on {host} port {port}: {e.strerror or e}") from None
    sock.set_inheritable(True)
    return sock


def cmd_web(args: argparse.Namespace) -> int:
    import uvicorn

    from ..record import runs_dir
    from ..web.app import create_app
    from .common import db_url

    if not is_loopback(args.host) and not args.token:
        raise UsageError(
            f"--host {args.host}: the dashboard is served beyond this machine only with "
            "--token TOKEN (every request then needs Authorization: Bearer TOKEN)"
        )
    if args.token is not None and len(args.token) < 8:
        raise UsageError("--token: at least 8 characters")
    if not 0 <= args.port <= 65535:
        raise UsageError(f"--port {args.port}: within 0 … 65535")
    roots = [runs_dir(o) for o in (args.out or [None])]
    url = db_url(args, roots[0])
    app = create_app(url, [Path(r) for r in roots], args.token)
    sock = _listen(args.host, args.port)  # bound before it is announced: --port 0 works
    port = sock.getsockname()[1]
    where = f"http://{args.host if ':' not in args.host else f'[{args.host}]'}:{port}/"
    if args.json:  # one line once it listens, as every server's
        doc = {"listening": True, "host": args.host, "port": port, "url": where}
        doc |= {"db": url.masked, "runs": [str(r) for r in roots], "token": bool(args.token)}
        sys.stdout.write(json.dumps(doc) + "\n")
        sys.stdout.flush()
    else:
        err.print(
            f"ValveBench dashboard on {where} — results database {url.masked}; runs folders "
            f"{', '.join(map(str, roots))}" + ("; token required" if args.token else ""),
            soft_wrap=True,
            markup=False,
        )
    config = uvicorn.Config(
        app,
        log_level="warning",
        access_log=False,
        timeout_graceful_shutdown=2,
        server_header=False,
    )
    uvicorn.Server(config).run(sockets=[sock])
    return EXIT_OK


def register(sub: Any) -> None:
    w = sub.add_parser("web", help="the dashboard: runs, reports, trends, campaigns, live runs")
    add_db(w)
    w.add_argument(
        "--out",
        action="append",
        metavar="DIR",
        help="a runs folder whose run folders the dashboard may read (repeatable; "
        "default ./runs or $BENCH_RUNS)",
    )
    w.add_argument("--host", default="127.0.0.1", help="address to listen on (default loopback)")
    w.add_argument("--port", type=int, default=8080, help="port to listen on (default 8080)")
    w.add_argument(
        "--token",
        help="required on every request (Authorization: Bearer TOKEN); "
        "needed for any --host that is not loopback",
    )
    add_json(w)
    w.set_defaults(func=cmd_web)
