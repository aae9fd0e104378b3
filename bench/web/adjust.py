"""The live page of an adjustment (``bench adjust --web``): served by the adjusting process
itself, on loopback, while the session runs — ``/adjust`` the page (the figures with U,
their windows in green or red, the suggestion; redrawn from its event stream),
``/adjust/events`` the readings as server-sent events (``reading``: the JSON object of
``bench adjust --json``; ``end`` once the session has ended), ``/api/adjust`` the latest
reading as JSON. Read-only; nothing of the results database.
"""

from __future__ import annotations

import asyncio
import html
import json
import socket
import threading
from collections.abc import AsyncIterator, Mapping
from typing import Any

from starlette.applications import Starlette
from starlette.requests import Request
from starlette.responses import (
    HTMLResponse,
    JSONResponse,
    RedirectResponse,
    Response,
    StreamingResponse,
)
from starlette.routing import Route

from ..record.format import strict

#: how often an event stream looks for a new reading [s] (readings come every 0.25 s)
POLL_S = 0.1
#: a comment on an idle stream this often keeps proxies from closing it [s]
KEEPALIVE_S = 15.0
#: streams served at once
MAX_STREAMS = 8


class AdjustFeed:
    """The session's readings for the page: the latest, its sequence number, and whether
    the session has ended (thread-safe: the session publishes, the server reads)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.seq = 0
        self.latest: dict[str, Any] | None = None
        self.ended: dict[str, Any] | None = None

    def publish(self, doc: Mapping[str, Any]) -> None:
        with self._lock:
            self.latest = strict(dict(doc))
            self.seq += 1

    def end(self, doc: Mapping[str, Any]) -> None:
        with self._lock:
            self.ended = strict(dict(doc))
            self.seq += 1

    def snapshot(self) -> tuple[int, dict[str, Any] | None, dict[str, Any] | None]:
        with self._lock:
            return self.seq, self.latest, self.ended


#: the figures as the page shows them, in order, with their units
FIGURES = (
    ("null_bias_pct", "null bias", "%"),
    ("flow_gain_lpm_per_pct", "flow gain near null (mean)", "l/min per %"),
    ("flow_gain_pos_lpm_per_pct", "flow gain, + side", "l/min per %"),
    ("flow_gain_neg_lpm_per_pct", "flow gain, − side", "l/min per %"),
    ("symmetry_pct", "symmetry error", "%"),
    ("hysteresis_pct", "hysteresis", "%"),
)

_PAGE = """<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>{title}</title>
<style>
body {{ font-family: system-ui, sans-serif; margin: 2em; }}
h1 {{ font-size: 1.3em; }}
table {{ border-collapse: collapse; }}
td, th {{ padding: .35em .9em; border-bottom: 1px solid #ddd; text-align: right; }}
td:first-child, th:first-child {{ text-align: left; }}
.inside {{ background: #d9f2d9; color: #135c13; }}
.outside {{ background: #f8d7d7; color: #8a1111; font-weight: bold; }}
#suggest {{ font-size: 1.3em; margin: 1em 0; color: #7a5a00; }}
.muted {{ color: #666; }}
</style></head><body>
<h1>{title}</h1>
<p class="muted" id="status">waiting for the first whole period …</p>
<table id="figures"><thead><tr><th>figure</th><th>value ± U</th><th>unit</th>
<th>window</th><th></th></tr></thead><tbody>
{rows}
</tbody></table>
<p id="suggest"></p>
<p class="muted">U: k = 2 on the fits of the period and the transducers (GUM, Type B);
the operator ends the session at the bench (q, Ctrl-C), the device goes safe.</p>
<script>
const windows = {windows};
function fmt(v, u) {{
  if (v === null || v === undefined) return "—";
  const d = u ? Math.max(3, 1 - Math.floor(Math.log10(u))) : 4;
  return v.toFixed(d) + (u ? " ± " + u.toFixed(d) : "");
}}
function show(r) {{
  document.getElementById("status").textContent =
    "t = " + r.t.toFixed(1) + " s · reading " + (r.index + 1);
  for (const [k] of {keys}) {{
    const row = document.getElementById("f-" + k);
    row.cells[1].textContent = fmt(r[k], r.u[k]);
    const inside = r.inside[k];
    row.className = inside === null ? "" : (inside ? "inside" : "outside");
    row.cells[4].textContent = inside === null ? "" : (inside ? "inside" : "OUTSIDE");
  }}
  document.getElementById("suggest").textContent = r.suggest.text;
}}
const es = new EventSource("/adjust/events");
es.addEventListener("reading", (e) => show(JSON.parse(e.data)));
es.addEventListener("end", (e) => {{
  const d = JSON.parse(e.data);
  document.getElementById("status").textContent =
    "ended (" + d.reason + "): " + d.readings + " readings; the device is safe";
  es.close();
}});
</script></body></html>
"""


def page(title: str, windows: Mapping[str, str]) -> str:
    """The page's HTML: the table of the figures (filled by its event stream)."""
    rows = "\n".join(
        f'<tr id="f-{k}"><td>{html.escape(label)}</td><td>—</td><td>{html.escape(unit)}</td>'
        f"<td>{html.escape(windows.get(k, '—'))}</td><td></td></tr>"
        for k, label, unit in FIGURES
    )
    return _PAGE.format(
        title=html.escape(title),
        rows=rows,
        windows=json.dumps(dict(windows)),
        keys=json.dumps([[k] for k, _, _ in FIGURES]),
    )


async def _events(feed: AdjustFeed) -> AsyncIterator[str]:
    """``reading`` for every new reading, ``end`` once, a comment on an idle stream."""
    yield "retry: 1000\n\n"
    seen, idle = -1, 0.0
    while True:
        seq, latest, ended = feed.snapshot()
        if seq != seen and latest is not None:
            seen, idle = seq, 0.0
            yield f"event: reading\ndata: {json.dumps(latest, allow_nan=False)}\n\n"
        if ended is not None:
            yield f"event: end\ndata: {json.dumps(ended, allow_nan=False)}\n\n"
            return
        idle += POLL_S
        if idle > KEEPALIVE_S:
            idle = 0.0
            yield ": keepalive\n\n"
        await asyncio.sleep(POLL_S)


def create_adjust_app(feed: AdjustFeed, title: str, windows: Mapping[str, str]) -> Starlette:
    """The adjustment's page, its event stream and its JSON (GET only)."""
    streams = threading.BoundedSemaphore(MAX_STREAMS)
    text = page(title, windows)

    async def adjust(request: Request) -> Response:
        return HTMLResponse(text)

    async def api(request: Request) -> Response:
        _, latest, ended = feed.snapshot()
        return JSONResponse({"reading": latest, "end": ended})

    async def events(request: Request) -> Response:
        if not streams.acquire(blocking=False):
            return JSONResponse({"error": "too many streams"}, status_code=503)

        async def stream() -> AsyncIterator[str]:
            try:
                async for chunk in _events(feed):
                    yield chunk
            finally:
                streams.release()

        return StreamingResponse(
            stream(), media_type="text/event-stream", headers={"Cache-Control": "no-store"}
        )

    async def root(request: Request) -> Response:
        return RedirectResponse("/adjust")

    return Starlette(
        routes=[
            Route("/", root),
            Route("/adjust", adjust),
            Route("/adjust/events", events),
            Route("/api/adjust", api),
        ]
    )


class PageServer:
    """The page served by uvicorn in a daemon thread on ``127.0.0.1:port`` (0: any free
    port; loopback only); :attr:`url` once started; :meth:`close` ends it."""

    def __init__(self, app: Starlette, port: int = 0) -> None:
        import uvicorn

        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind(("127.0.0.1", port))  # OSError: the CLI says why (exit 2)
        self.sock.listen(16)
        self.port = int(self.sock.getsockname()[1])
        self.url = f"http://127.0.0.1:{self.port}/adjust"
        config = uvicorn.Config(
            app, log_level="warning", access_log=False, server_header=False,
            timeout_graceful_shutdown=1,
        )  # fmt: skip
        self.server = uvicorn.Server(config)  # in a thread: it leaves the signals alone
        self.thread = threading.Thread(
            target=self.server.run, kwargs={"sockets": [self.sock]}, daemon=True,
            name="adjust-web",
        )  # fmt: skip

    def start(self) -> PageServer:
        self.thread.start()
        return self

    def close(self, wait_s: float = 3.0) -> None:
        """Stop serving (open event streams see the ``end`` first when the feed has it)."""
        self.server.should_exit = True
        self.thread.join(timeout=wait_s)
        self.sock.close()
