"""The dashboard (``bench web``): a read-only Starlette application over the results
database, served by uvicorn.

Routes (GET only): ``/`` the runs (filters ``serial, valve, status, bench, since, until,
page``), ``/runs/<run id>`` the run's certificate and report (the HTML ``bench report``
writes, rendered from the run folder when it lies in one of the runs folders, else the
copy a shared database keeps) under a bar linking back to the runs, to the trend of
each of its characteristics, its PDF (``/runs/<run id>/report.pdf``, if ``bench report
--pdf`` made one) and its checks (``/runs/<run id>/checks.csv``, ``.json``) — a run in
progress its progress from the live table —, ``/trend/<characteristic>`` (``valve, serial, bench,
procedure``), ``/campaigns`` and ``/campaigns/<id>``, ``/live`` with its event stream
``/live/events`` (server-sent events, fed from the ``live`` table the running benches
write), ``/api/runs`` (a JSON list, the same filters), ``/api/live``; the repair shop's
``/orders``, ``/orders/<order>`` (its certificate, as found and as left), ``/spc`` and
``/spc/<characteristic>`` (``valve, serial, bench, procedure, since, until``: its
capability) — :mod:`.shop`.

Safety: with a token every route needs ``Authorization: Bearer TOKEN`` (or HTTP Basic
with the token as password, so a plain browser can log in), compared in constant time,
else 401; run ids, campaign ids and characteristic names are checked against a pattern
and a run folder must resolve inside a runs folder (no path traversal); every query is
bounded (a page of at most 100 runs, a trend of at most 5 000 values, at most 32 event
streams at once); nothing writes.
"""

from __future__ import annotations

import asyncio
import base64
import binascii
import csv
import hmac
import io
import json
import logging
import queue
import re
import threading
import time
from collections.abc import AsyncIterator, Callable, Iterator
from contextlib import asynccontextmanager, contextmanager
from pathlib import Path
from typing import Any, Protocol, TypeVar

from starlette.applications import Starlette
from starlette.concurrency import run_in_threadpool
from starlette.requests import Request
from starlette.responses import (
    FileResponse,
    HTMLResponse,
    JSONResponse,
    PlainTextResponse,
    RedirectResponse,
    Response,
    StreamingResponse,
)
from starlette.routing import Route
from starlette.types import ASGIApp, Receive, Scope, Send

from .. import trend as trends
from ..events import StoreError
from ..record.db import DbUrl, open_database
from ..record.db.base import Unreachable
from ..record.filters import FilterError, RunFilter
from ..record.format import RUN_JSON, strict
from ..record.protocols import CampaignStore, LiveFeed, OrderStore, ReportStore, RunIndex
from . import pages, shop

log = logging.getLogger(__name__)

#: run ids, campaign ids: what the bench makes (date, time, slug, suffix), nothing else
ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,159}$")
#: characteristic names (``t90_ms_a2.5``) and procedure names
NAME = re.compile(r"^[A-Za-z0-9_.-]{1,100}$")
PAGE_SIZE = 50
MAX_PAGE_SIZE = 100
MAX_PAGES = 10_000
TREND_POINTS = 5_000
#: the query parameters of the runs' filter and of a trend's
FILTERS = ("serial", "valve", "status", "bench", "since", "until")
TREND_FILTERS = ("valve", "serial", "bench", "procedure")
#: the event streams served at once (each polls the database)
MAX_STREAMS = 32
#: how often an event stream looks for new progress rows [s]
POLL_S = 0.1
#: a comment sent on an idle stream, so proxies keep it open [s]
KEEPALIVE_S = 15.0
#: the live page shows runs whose progress changed within this [s]
LIVE_WINDOW_S = 3600.0
#: database connections the application keeps
POOL_SIZE = 4
#: the PDF ``bench report --pdf`` writes in a run folder
PDF = "report.pdf"


T = TypeVar("T")


class BadRequest(Exception):
    pass


class Pool:
    """A few database connections shared by the request threads (a connection that
    failed is dropped: the next request opens a new one). :meth:`call` runs a read on a
    pooled connection and, if that connection turns out dead (the server restarted since:
    :class:`~bench.record.db.base.Unreachable`), once more on a new one — so a restarted
    server costs no failed request."""

    def __init__(self, opener: Callable[[], DashboardDb | None], size: int = POOL_SIZE) -> None:
        self.opener = opener
        self._free: queue.LifoQueue[DashboardDb | None] = queue.LifoQueue()
        self._slots = threading.BoundedSemaphore(size)

    def call(self, fn: Callable[[DashboardDb | None], T]) -> T:
        reused = False
        try:
            with self._get() as (db, reused):
                return fn(db)
        except Unreachable:
            if not reused:
                raise
        log.info("dashboard: a pooled database connection was lost; reconnecting")
        with self._get(fresh=True) as (db, _):
            return fn(db)

    @contextmanager
    def get(self) -> Iterator[DashboardDb | None]:
        with self._get() as (db, _):
            yield db

    @contextmanager
    def _get(self, fresh: bool = False) -> Iterator[tuple[DashboardDb | None, bool]]:
        if not self._slots.acquire(timeout=30):
            raise StoreError("the results database is busy")
        db: DashboardDb | None = None
        ok = False
        reused = False
        try:
            try:
                if fresh:
                    raise queue.Empty
                db = self._free.get_nowait()
                reused = True
            except queue.Empty:
                db = self.opener()
            yield db, reused
            ok = True
        finally:
            if ok:
                self._free.put(db)
            elif db is not None:
                try:
                    db.close()
                except Exception:
                    pass
            self._slots.release()

    def close(self) -> None:
        while True:
            try:
                db = self._free.get_nowait()
            except queue.Empty:
                return
            if db is not None:
                db.close()


class TokenGate:
    """ASGI middleware: every request needs the token (401 otherwise)."""

    def __init__(self, app: ASGIApp, token: str) -> None:
        self.app = app
        self.token = token.encode()

    def _allowed(self, header: str) -> bool:
        scheme, _, value = header.partition(" ")
        given = b""
        if scheme.lower() == "bearer":
            given = value.strip().encode()
        elif scheme.lower() == "basic":
            try:
                given = base64.b64decode(value.strip(), validate=True).partition(b":")[2]
            except (binascii.Error, ValueError):
                return False
        return bool(given) and hmac.compare_digest(given, self.token)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        header = ""
        for k, v in scope.get("headers", []):
            if k == b"authorization":
                header = v.decode("latin-1")
        if not self._allowed(header):
            response = PlainTextResponse(
                "401: this dashboard needs its token (Authorization: Bearer TOKEN)",
                status_code=401,
                headers={"WWW-Authenticate": 'Bearer realm="ValveBench", Basic realm="ValveBench"'},
            )
            await response(scope, receive, send)
            return
        await self.app(scope, receive, send)


class Headers:
    """ASGI middleware: the same security headers on every response."""

    HEADERS = (
        (b"x-content-type-options", b"nosniff"),
        (b"referrer-policy", b"no-referrer"),
        (b"x-frame-options", b"DENY"),
        (
            b"content-security-policy",
            b"default-src 'self'; style-src 'self' 'unsafe-inline'; "
            b"script-src 'self' 'unsafe-inline'; img-src 'self' data:; frame-ancestors 'none'",
        ),
    )

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return

        async def with_headers(message: Any) -> None:
            if message["type"] == "http.response.start":
                message.setdefault("headers", [])
                message["headers"] = [*message["headers"], *self.HEADERS]
            await send(message)

        await self.app(scope, receive, with_headers)


def _filter(request: Request, **kw: Any) -> RunFilter:
    """The run filter of a request's query, checked (BadRequest naming the parameter)."""
    try:
        return RunFilter.from_query(
            request.query_params,
            page_size=PAGE_SIZE,
            max_page_size=MAX_PAGE_SIZE,
            max_pages=MAX_PAGES,
            **kw,
        )
    except FilterError as e:
        raise BadRequest(str(e)) from None


class DashboardDb(RunIndex, ReportStore, CampaignStore, LiveFeed, OrderStore, Protocol):
    """What the dashboard reads of a results database."""


def create_app(url: DbUrl, roots: list[Path], token: str | None = None) -> ASGIApp:
    """The dashboard over the results database ``url``; ``roots``: the runs folders whose
    run folders it may read (reports); ``token``: required on every route if given."""
    roots = [r.resolve() for r in roots]
    pool = Pool(lambda: open_database(url, roots[0], readonly=True))
    streams = threading.BoundedSemaphore(MAX_STREAMS)

    def with_db(fn: Callable[[DashboardDb | None], Response]) -> Response:
        try:
            return pool.call(fn)
        except StoreError as e:
            log.warning("dashboard: %s", e)
            return HTMLResponse(
                pages.message_page("Results database unavailable", str(e)), status_code=503
            )

    async def handle(request: Request, fn: Callable[[DashboardDb | None], Response]) -> Response:
        try:
            return await run_in_threadpool(with_db, fn)
        except BadRequest as e:
            return HTMLResponse(pages.message_page("Bad request", str(e)), status_code=400)

    # ---- runs --------------------------------------------------------------------------
    async def runs(request: Request) -> Response:
        try:
            where = _filter(request)
        except BadRequest as e:
            return HTMLResponse(pages.message_page("Bad request", str(e)), status_code=400)
        where = where.replace(limit=PAGE_SIZE)
        shown = {k: request.query_params.get(k) for k in FILTERS}

        def render(db: DashboardDb | None) -> Response:
            if db is None:
                return HTMLResponse(pages.runs_page([], shown, [], 1, 1, 0, []))
            total = db.count(where)
            rows = db.rows(where)
            benches = [b["name"] for b in db.benches()]
            n_pages = max(1, -(-total // PAGE_SIZE))
            chars = db.characteristics()
            return HTMLResponse(
                pages.runs_page(rows, shown, benches, where.page, n_pages, total, chars)
            )

        return await handle(request, render)

    async def api_runs(request: Request) -> Response:
        try:
            where = _filter(request)
        except BadRequest as e:
            return JSONResponse({"error": str(e)}, status_code=400)

        def render(db: DashboardDb | None) -> Response:
            rows = db.rows(where) if db else []
            keep = (
                "run_id",
                "bench",
                "started",
                "ended",
                "valve",
                "serial",
                "operator",
                "status",
                "reason",
                "device",
                "recipe",
                "summary",
                "order",
                "stage",
            )
            return JSONResponse(strict([{k: r.get(k) for k in keep} for r in rows]))

        try:
            return await run_in_threadpool(with_db, render)
        except BadRequest as e:
            return JSONResponse({"error": str(e)}, status_code=400)

    async def run_report(request: Request) -> Response:
        run_id = request.path_params["run_id"]
        if not ID.fullmatch(run_id) or ".." in run_id:
            return HTMLResponse(pages.message_page("Bad request", "not a run id"), 400)

        def render(db: DashboardDb | None) -> Response:
            from ..record import RunRecord
            from ..report import render as render_report

            row = db.run(run_id) if db else None
            report: str | None = None
            pdf = False
            for folder in _folders(run_id, row, roots):
                report = render_report(RunRecord.open(folder, row))
                pdf = (folder / PDF).is_file()
            if report is None and db and db.keeps_reports:
                report = db.report(run_id)
            if report is None:
                in_progress = row is None or row.get("status") == "running"
                live = db.live_run(run_id) if db and in_progress else None
                if live is not None:  # in progress: not in the database yet, or no report
                    return HTMLResponse(pages.run_live_page(strict(live)))
                why = "no such run" if row is None else "its report is not reachable from here"
                return HTMLResponse(pages.message_page(f"Run {run_id}", why), 404)
            names = sorted({str(c["characteristic"]) for c in db.run_checks(run_id)}) if db else []
            return HTMLResponse(pages.with_nav(report, pages.run_nav(run_id, names, pdf)))

        return await handle(request, render)

    async def run_pdf(request: Request) -> Response:
        run_id = request.path_params["run_id"]
        if not ID.fullmatch(run_id) or ".." in run_id:
            return HTMLResponse(pages.message_page("Bad request", "not a run id"), 400)

        def render(db: DashboardDb | None) -> Response:
            row = db.run(run_id) if db else None
            for folder in _folders(run_id, row, roots):
                if (folder / PDF).is_file():
                    return FileResponse(
                        folder / PDF, media_type="application/pdf", filename=f"{run_id}.pdf"
                    )
            return HTMLResponse(
                pages.message_page(
                    f"Run {run_id}",
                    f"no PDF of this run here: make it on the bench with "
                    f"`bench report {run_id} --pdf` (it writes report.pdf in the run folder)",
                ),
                404,
            )

        return await handle(request, render)

    async def run_checks(request: Request) -> Response:
        run_id, kind = request.path_params["run_id"], request.path_params["kind"]
        if not ID.fullmatch(run_id) or ".." in run_id or kind not in ("csv", "json"):
            return HTMLResponse(pages.message_page("Bad request", "not a run id"), 400)

        def render(db: DashboardDb | None) -> Response:
            if db is None or db.run(run_id) is None:
                return HTMLResponse(pages.message_page(f"Run {run_id}", "no such run"), 404)
            rows = strict(db.run_checks(run_id))
            name = f"{run_id}-checks.{kind}"
            disposition = {"Content-Disposition": f'attachment; filename="{name}"'}
            if kind == "json":
                return JSONResponse(rows, headers=disposition)
            buf = io.StringIO()
            if rows:
                w = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
                w.writeheader()
                w.writerows(rows)
            return Response(buf.getvalue(), media_type="text/csv", headers=disposition)

        return await handle(request, render)

    # ---- trends ------------------------------------------------------------------------
    async def trend_query(request: Request) -> Response:
        name = request.query_params.get("characteristic", "")
        if not NAME.fullmatch(name):
            return HTMLResponse(pages.message_page("Bad request", "not a characteristic"), 400)
        return RedirectResponse(f"/trend/{name}", status_code=303)

    async def trend(request: Request) -> Response:
        name = request.path_params["name"]
        if not NAME.fullmatch(name):
            return HTMLResponse(pages.message_page("Bad request", "not a characteristic"), 400)
        try:
            where = _filter(request, names=TREND_FILTERS, characteristic=name, limit=TREND_POINTS)
        except BadRequest as e:
            return HTMLResponse(pages.message_page("Bad request", str(e)), status_code=400)
        shown = {k: request.query_params.get(k) for k in TREND_FILTERS}

        def render(db: DashboardDb | None) -> Response:
            try:
                t = trends.load(db, where)
            except trends.UnknownCharacteristic as e:
                return HTMLResponse(pages.message_page(f"Trend of {name}", str(e)), 404)
            benches = [b["name"] for b in db.benches()] if db else []
            return HTMLResponse(pages.trend_page(t, shown, benches, trends.svg(t)))

        return await handle(request, render)

    # ---- campaigns ---------------------------------------------------------------------
    async def campaigns(request: Request) -> Response:
        return await handle(
            request, lambda db: HTMLResponse(pages.campaigns_page(db.campaigns() if db else []))
        )

    async def campaign(request: Request) -> Response:
        ident = request.path_params["ident"]
        if not ID.fullmatch(ident):
            return HTMLResponse(pages.message_page("Bad request", "not a campaign id"), 400)

        def render(db: DashboardDb | None) -> Response:
            row = db.campaign(ident) if db else None
            if row is None:
                return HTMLResponse(pages.message_page("Campaign", "no such campaign"), 404)
            return HTMLResponse(pages.campaign_page(row))

        return await handle(request, render)

    # ---- repair orders, capability -----------------------------------------------------
    async def orders(request: Request) -> Response:
        from ..orders import order_list

        return await handle(
            request, lambda db: HTMLResponse(shop.orders_page(order_list(db) if db else []))
        )

    async def order(request: Request) -> Response:
        from ..orders import ORDER_RE, OrderError, load_order_db

        ident = request.path_params["ident"]
        if not ORDER_RE.fullmatch(ident):
            return HTMLResponse(pages.message_page("Bad request", "not a repair order"), 400)

        def render(db: DashboardDb | None) -> Response:
            try:
                if db is None:
                    raise OrderError(f"no run of order {ident!r}: the database holds no runs")
                rep = load_order_db(db, ident)
            except OrderError as e:
                return HTMLResponse(pages.message_page(f"Repair order {ident}", str(e)), 404)
            return HTMLResponse(shop.order_page(rep))

        return await handle(request, render)

    async def spc_index(request: Request) -> Response:
        return await handle(
            request,
            lambda db: HTMLResponse(shop.spc_index_page(db.characteristics() if db else [])),
        )

    async def spc(request: Request) -> Response:
        from .. import spc as capability

        name = request.path_params["name"]
        if not NAME.fullmatch(name):
            return HTMLResponse(pages.message_page("Bad request", "not a characteristic"), 400)
        try:
            where = _filter(request, names=shop.SPC_FILTERS, characteristic=name, limit=0)
        except BadRequest as e:
            return HTMLResponse(pages.message_page("Bad request", str(e)), status_code=400)
        shown = {k: request.query_params.get(k) for k in shop.SPC_FILTERS}

        def render(db: DashboardDb | None) -> Response:
            try:
                cap = capability.load(db, where)
            except trends.UnknownCharacteristic as e:
                return HTMLResponse(pages.message_page(f"Capability of {name}", str(e)), 404)
            benches = [b["name"] for b in db.benches()] if db else []
            return HTMLResponse(shop.spc_page(cap, shown, benches))

        return await handle(request, render)

    # ---- live --------------------------------------------------------------------------
    async def live(request: Request) -> Response:
        try:
            rows = await run_in_threadpool(live_rows, time.time() - LIVE_WINDOW_S)
        except StoreError as e:
            log.warning("dashboard: %s", e)
            return HTMLResponse(pages.live_page([], error=str(e)), status_code=503)
        return HTMLResponse(pages.live_page(strict(rows)))

    def live_rows(since: float) -> list[dict[str, Any]]:
        return pool.call(lambda db: db.live(since, limit=100) if db else [])

    async def api_live(request: Request) -> Response:
        try:
            rows = await run_in_threadpool(live_rows, time.time() - LIVE_WINDOW_S)
        except StoreError as e:
            return JSONResponse({"error": str(e)}, status_code=503)
        return JSONResponse(strict(rows))

    async def live_events(request: Request) -> Response:
        if not streams.acquire(blocking=False):
            return PlainTextResponse("too many live streams", status_code=503)
        try:
            since = float(request.headers.get("last-event-id") or 0)
        except ValueError:
            since = 0.0
        since = max(since, time.time() - LIVE_WINDOW_S)

        async def events() -> AsyncIterator[str]:
            try:
                async for chunk in live_stream(live_rows, since):
                    yield chunk
            finally:
                streams.release()

        return StreamingResponse(
            events(),
            media_type="text/event-stream",
            headers={"Cache-Control": "no-store", "X-Accel-Buffering": "no"},
        )

    async def favicon(request: Request) -> Response:
        return Response(pages.ICON, media_type="image/svg+xml")

    routes = [
        Route("/", runs),
        Route("/api/runs", api_runs),
        Route("/runs/{run_id}", run_report),
        Route("/runs/{run_id}/report.pdf", run_pdf),
        Route("/runs/{run_id}/checks.{kind}", run_checks),
        Route("/trend", trend_query),
        Route("/trend/{name}", trend),
        Route("/orders", orders),
        Route("/orders/{ident}", order),
        Route("/spc", spc_index),
        Route("/spc/{name}", spc),
        Route("/campaigns", campaigns),
        Route("/campaigns/{ident}", campaign),
        Route("/live", live),
        Route("/live/events", live_events),
        Route("/api/live", api_live),
        Route("/favicon.ico", favicon),
    ]

    @asynccontextmanager
    async def lifespan(app: Starlette) -> AsyncIterator[None]:
        yield
        pool.close()

    app = Starlette(routes=routes, lifespan=lifespan)
    wrapped: ASGIApp = Headers(app)
    if token:
        wrapped = TokenGate(wrapped, token)
    return wrapped


async def live_stream(
    fetch: Callable[[float], list[dict[str, Any]]], since: float
) -> AsyncIterator[str]:
    """The live page's server-sent events: ``run`` for each live row changed after
    ``since`` (``fetch(since)``, run in a thread), ``dberror`` with why while the database
    cannot be read (not ``error``: EventSource's own event for a lost connection) and
    ``dbok`` once it can again, a comment on an idle stream."""
    quiet = time.monotonic()
    failing = False
    yield "retry: 1000\n\n"
    while True:
        try:
            rows = await run_in_threadpool(fetch, since)
        except StoreError as e:
            failing = True
            yield f"event: dberror\ndata: {json.dumps(str(e))}\n\n"
            await asyncio.sleep(2.0)
            continue
        if failing:
            failing = False
            yield "event: dbok\ndata: {}\n\n"
        for r in rows:
            since = max(since, float(r["updated"] or 0))
            data = json.dumps(strict(r), allow_nan=False)
            yield f"id: {since!r}\nevent: run\ndata: {data}\n\n"
        if rows:
            quiet = time.monotonic()
        elif time.monotonic() - quiet > KEEPALIVE_S:
            quiet = time.monotonic()
            yield ": keepalive\n\n"
        await asyncio.sleep(POLL_S)


def _folders(run_id: str, row: dict[str, Any] | None, roots: list[Path]) -> list[Path]:
    """The run's folder, if one of the runs folders holds it: ``<root>/<run id>``, or the
    folder the database names when it lies inside a runs folder (resolved: no way out
    through ``..`` or a link)."""
    candidates = [root / run_id for root in roots]
    if row and row.get("dir"):
        candidates.append(Path(str(row["dir"])))
    found = []
    for c in candidates:
        try:
            real = c.resolve()
        except OSError:
            continue
        if real.name != run_id or not any(real.is_relative_to(root) for root in roots):
            continue
        if (real / RUN_JSON).is_file():
            found.append(real)
    return found[:1]
