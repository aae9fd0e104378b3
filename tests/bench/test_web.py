"""The dashboard (``bench web``): routes, filters and pagination, the token, path
traversal, bounded and read-only; then the real server (uvicorn) with a run in progress
on another process — its server-sent events, and the pages in headless Chromium
(selenium, as the report tests): no console errors, filters narrow the list, the live page
moves while the run progresses, a request without the token is refused."""

from __future__ import annotations

import base64
import json
import os
import re
import shutil
import subprocess
import sys
import time

import pytest
from conftest import BROWSER, DRIVER, ROOT, bench
from dbruns import SHORT, clone, run
from servers import spawn, stop

from bench.record.db import parse
from bench.report import QUIET_BROWSER_FLAGS

TOKEN = "t0ken-for-the-tests"


@pytest.fixture(scope="module")
def shop(tmp_path_factory):
    """A runs folder with three real runs (two benches) and 60 copies, and a shop
    database (SQLite) that holds them all."""
    base = tmp_path_factory.mktemp("shop")
    out = base / "runs"
    db = f"sqlite:///{base / 'shop.sqlite'}"
    ids = [
        run(out, db, "bench-A", "SN-1", twin={"stroke_time_ms": 80.0}).run_id,
        run(out, db, "bench-A", "SN-1").run_id,
        run(out, db, "bench-B", "SN-2").run_id,
    ]
    copies = clone(out / ids[2], out, 60, "zz")
    r = bench("db", "sync", "--out", out, "--db", db, "--bench", "bench-C", "--json")
    assert json.loads(r.stdout) == {"pushed": 60, "already": 3, "failed": 0}
    return out, db, ids, copies


@pytest.fixture(scope="module")
def client(shop):
    from starlette.testclient import TestClient

    from bench.web.app import create_app

    out, db, _, _ = shop
    with TestClient(create_app(parse(db), [out], TOKEN)) as c:
        c.headers["Authorization"] = f"Bearer {TOKEN}"
        yield c


def test_every_route_needs_the_token(client, shop):
    _, _, ids, _ = shop
    routes = ["/", "/api/runs", f"/runs/{ids[0]}", "/trend/t90_ms_a100", "/live", "/api/live"]
    routes += ["/live/events", "/campaigns", "/favicon.ico", "/nope"]
    routes += ["/orders", "/orders/RO-1", "/spc", "/spc/t90_ms_a100"]
    for route in routes:
        for auth in (None, "Bearer wrong-token", "Basic " + base64.b64encode(b"x:wrong").decode()):
            headers = {"Authorization": auth} if auth else {}
            r = client.get(route, headers={"Authorization": ""} | headers)
            assert r.status_code == 401, (route, auth)
            assert "Bearer" in r.headers["www-authenticate"]
    basic = base64.b64encode(f"qa:{TOKEN}".encode()).decode()
    assert client.get("/", headers={"Authorization": f"Basic {basic}"}).status_code == 200


def test_runs_filter_and_page(client, shop):
    _, _, ids, copies = shop
    page1 = client.get("/api/runs").json()
    assert len(page1) == 50 and all(r["run_id"] in ids + copies for r in page1)
    page2 = client.get("/api/runs", params={"page": 2}).json()
    assert len(page2) == 13 and not {r["run_id"] for r in page1} & {r["run_id"] for r in page2}
    a = client.get("/api/runs", params={"bench": "bench-A"}).json()
    assert [r["run_id"] for r in a] == ids[1::-1]
    assert {"run_id", "bench", "started", "valve", "serial", "operator", "status"} <= set(a[0])
    failed = client.get("/api/runs", params={"status": "failed", "serial": "SN-1"}).json()
    assert [r["run_id"] for r in failed] == [ids[0]]
    assert client.get("/api/runs", params={"since": "2999-01-01"}).json() == []
    html = client.get("/", params={"bench": "bench-B"}).text
    assert ids[2] in html and ids[0] not in html
    assert client.get("/api/runs", params={"page_size": 1000}).status_code == 400  # bounded
    for bad in ({"status": "nope"}, {"since": "yesterday"}, {"page": "0"}, {"serial": "x" * 500}):
        assert client.get("/", params=bad).status_code == 400, bad


def test_a_run_shows_the_report_bench_report_writes(client, shop):
    out, _, ids, _ = shop
    r = client.get(f"/runs/{ids[0]}")
    assert r.status_code == 200
    assert "Valve test certificate" in r.text and "SN-1" in r.text
    # the same page as the file, but for the plots' own time stamps and random ids
    plots = re.compile(r"<svg.*?</svg>", re.S)
    written = (out / ids[0] / "report.html").read_text()
    nav = re.compile(r"<nav id='dash-nav'.*?</nav>", re.S)  # the dashboard's bar (below)
    assert len(nav.findall(r.text)) == 1
    assert plots.sub("", nav.sub("", r.text)) == plots.sub("", written)
    assert len(plots.findall(r.text)) == len(plots.findall(written)) >= 1
    assert r.headers["x-content-type-options"] == "nosniff"


@pytest.mark.parametrize(
    "route",
    [
        "/runs/..%2F..%2Fetc%2Fpasswd",
        "/runs/%2e%2e",
        "/runs/.hidden",
        "/runs/a%00b",
        "/trend/..%2Fx",
        "/campaigns/..%2F..%2Fsummary",
    ],
)
def test_no_path_leads_out_of_the_runs_folders(client, route):
    r = client.get(route)
    assert r.status_code in (400, 404)
    assert "root:" not in r.text


def test_a_database_row_pointing_outside_the_runs_folders_is_not_followed(shop, tmp_path):
    import sqlite3

    from starlette.testclient import TestClient

    from bench.web.app import create_app

    out, _, ids, _ = shop
    outside = tmp_path / "elsewhere"
    shutil.copytree(out / ids[1], outside / ids[1])
    db_path = tmp_path / "evil.sqlite"
    shutil.copy(out.parent / "shop.sqlite", db_path)
    con = sqlite3.connect(db_path)
    con.execute("UPDATE runs SET dir = ? WHERE id = ?", (str(outside / ids[1]), ids[1]))
    con.commit()
    con.close()
    empty = tmp_path / "runs"
    empty.mkdir()
    with TestClient(create_app(parse(f"sqlite:///{db_path}"), [empty])) as c:
        assert c.get(f"/runs/{ids[1]}").status_code == 404


def test_the_dashboard_is_read_only(client, shop):
    _, _, ids, _ = shop
    for route in ("/", "/api/runs", f"/runs/{ids[0]}", "/live"):
        for method in ("post", "put", "delete", "patch"):
            assert getattr(client, method)(route).status_code == 405


def test_trend_and_campaign_pages(client):
    r = client.get("/trend/t90_ms_a100", params={"serial": "SN-1"})
    assert r.status_code == 200 and "<svg" in r.text
    assert r.text.count("class='value'") == 2 and "upper limit" in r.text
    # each value with its U (k = 2) and the rule it was decided by
    assert len(re.findall(r"<td class='num'>[0-9.]+ ± [0-9.]+</td>", r.text)) == 2
    assert r.text.count("<td>simple</td>") == 2
    assert client.get("/trend", params={"characteristic": "t90_ms_a100"}, follow_redirects=False)
    r = client.get("/trend/t90_ms")  # not a recorded characteristic: the recorded ones
    assert r.status_code == 404 and "t90_ms_a100" in r.text
    assert client.get("/campaigns").status_code == 200
    assert client.get("/campaigns/nope").status_code == 404


def test_a_non_loopback_host_needs_a_token():
    r = bench("web", "--host", "0.0.0.0", "--port", "0", "--json")
    assert r.returncode == 2 and "--token" in json.loads(r.stdout)["reason"]


# ---- the real server, a run in progress ---------------------------------------------
@pytest.fixture
def server(shop):
    """``bench web`` with a token on a free loopback port."""
    out, db, _, _ = shop
    yield from serve(db, out)


def serve(db: str, out) -> object:
    """``bench web --db DB --out OUT`` with a token on a free loopback port: its URL, once
    it answers; stopped after."""
    import httpx

    p, doc = spawn("web", "--db", db, "--out", str(out), "--token", TOKEN, stderr=subprocess.PIPE)
    url = doc["url"].rstrip("/")
    assert doc["host"] == "127.0.0.1" and url == f"http://127.0.0.1:{doc['port']}"
    t0 = time.monotonic()
    while True:
        try:
            httpx.get(url + "/favicon.ico", timeout=1)
            break
        except httpx.HTTPError:
            assert p.poll() is None, p.communicate()[1]
            assert time.monotonic() - t0 < 30
            time.sleep(0.1)
    yield url
    stop(p)


def start_run(shop, serial: str) -> subprocess.Popen:
    """A real-time run of the short recipe on bench-L, publishing to the shop database."""
    out, db, _, _ = shop
    return subprocess.Popen(
        [
            *(sys.executable, "-m", "bench.cli", "run", SHORT, "--realtime", "--no-ui"),
            *("--json", "--out", out, "--db", db, "--bench", "bench-L", "--serial", serial),
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


@pytest.mark.realtime
def test_the_live_stream_follows_a_run_on_another_process(server, shop):
    """Server-sent events carry the run's progress as it goes; the latency from the
    bench's event to the browser's message is logged (measured, not asserted: the
    benchmark reports it)."""
    import httpx

    p = start_run(shop, "SN-LIVE")
    seen: list[tuple[float, dict]] = []
    headers = {"Authorization": f"Bearer {TOKEN}"}
    try:
        with httpx.stream("GET", server + "/live/events", headers=headers, timeout=30) as r:
            assert r.status_code == 200
            assert r.headers["content-type"].startswith("text/event-stream")
            for line in r.iter_lines():
                if not line.startswith("data: "):
                    continue
                row = json.loads(line[6:])
                if row["serial"] != "SN-LIVE":
                    continue
                seen.append((time.time(), row))
                if row["status"] != "running":
                    break
    finally:
        stdout, stderr = p.communicate(timeout=60)
    assert p.returncode == 0, stderr
    progress = [row["progress"] for _, row in seen]
    assert progress == sorted(progress) and progress[-1] == 1.0
    assert len({x for x in progress if 0 < x < 1}) >= 3  # it moved while the run went on
    assert seen[-1][1]["run_id"] == json.loads(stdout)["run_id"]
    assert seen[-1][1]["bench"] == "bench-L" and seen[-1][1]["latest"]["spool"] is not None
    lat = sorted(t - row["event_time"] for t, row in seen)
    print(f"live latency: median {lat[len(lat) // 2] * 1000:.0f} ms, max {lat[-1] * 1000:.0f} ms")
    r = httpx.get(server + "/api/runs", params={"serial": "SN-LIVE"}, headers=headers)
    assert [x["status"] for x in r.json()] == ["passed"]


@pytest.mark.browser
def test_the_dashboard_in_a_real_browser(server, shop, tmp_path):
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import Select, WebDriverWait

    _, _, ids, _ = shop
    opts = webdriver.ChromeOptions()
    opts.binary_location = BROWSER
    for flag in ("--headless=new", *QUIET_BROWSER_FLAGS, f"--user-data-dir={tmp_path / 'p'}"):
        opts.add_argument(flag)
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(service=Service(DRIVER), options=opts)

    def errors():
        return [e for e in driver.get_log("browser") if e["level"] == "SEVERE"]

    try:
        driver.get(server + "/")  # no token: refused
        assert "401" in driver.find_element(By.TAG_NAME, "body").text
        driver.get_log("browser")  # (the refusal is logged as a failed load)
        driver.execute_cdp_cmd("Network.enable", {})
        driver.execute_cdp_cmd(
            "Network.setExtraHTTPHeaders", {"headers": {"Authorization": f"Bearer {TOKEN}"}}
        )
        driver.get(server + "/")
        assert driver.title.startswith("Runs")
        assert len(driver.find_elements(By.CSS_SELECTOR, "tr.run")) == 50
        assert driver.find_element(By.ID, "next").is_displayed()
        # filters narrow the list
        Select(driver.find_element(By.ID, "f-bench")).select_by_value("bench-A")
        driver.find_element(By.ID, "apply").click()
        WebDriverWait(driver, 10).until(lambda d: "bench=bench-A" in d.current_url)
        shown = [
            e.get_attribute("data-run") for e in driver.find_elements(By.CSS_SELECTOR, "tr.run")
        ]
        assert shown == ids[1::-1]
        driver.find_element(By.ID, "f-serial").send_keys("SN-1")
        Select(driver.find_element(By.ID, "f-status")).select_by_value("failed")
        driver.find_element(By.ID, "apply").click()
        WebDriverWait(driver, 10).until(lambda d: "status=failed" in d.current_url)
        shown = [
            e.get_attribute("data-run") for e in driver.find_elements(By.CSS_SELECTOR, "tr.run")
        ]
        assert shown == [ids[0]]
        # the report, and a trend
        driver.find_element(By.LINK_TEXT, ids[0]).click()
        WebDriverWait(driver, 10).until(lambda d: d.title.startswith("Valve test report"))
        assert driver.find_element(By.ID, "certificate").is_displayed()
        driver.get(server + "/trend/t90_ms_a100")
        assert len(driver.find_elements(By.CSS_SELECTOR, "svg")) >= 1
        assert len(driver.find_elements(By.CSS_SELECTOR, "tr.value")) >= 63  # + live runs
        assert errors() == []
        # the live page moves while a run progresses
        driver.get(server + "/live")
        WebDriverWait(driver, 10).until(lambda d: d.find_element(By.ID, "conn").text == "connected")
        p = start_run(shop, "SN-BROWSER")
        try:
            moves: list[float] = []
            t0 = time.monotonic()
            while time.monotonic() - t0 < 60:
                rows = [
                    r
                    for r in driver.find_elements(By.CSS_SELECTOR, "tr.live")
                    if "SN-BROWSER" in r.text
                ]
                if rows:
                    x = float(rows[0].get_attribute("data-progress"))
                    if not moves or x != moves[-1]:
                        moves.append(x)
                    if rows[0].get_attribute("data-status") == "passed":
                        break
                time.sleep(0.05)
        finally:
            p.communicate(timeout=60)
        assert p.returncode == 0
        assert moves[-1] == 1.0 and len([x for x in moves if 0 < x < 1]) >= 2, moves
        assert errors() == []
        driver.save_screenshot(str(tmp_path / "live.png"))
    finally:
        driver.quit()
    if os.environ.get("VALVEBENCH_SCREENSHOTS"):
        shutil.copy(tmp_path / "live.png", os.environ["VALVEBENCH_SCREENSHOTS"])


# ---- the live page: synced runs, stale rows, rows on the first response, errors --------
def live_row(run_id: str, **kw) -> dict:
    now = time.time()
    row = {
        "run_id": run_id,
        "bench": "bench-A",
        "recipe": "short.yaml",
        "valve": "V",
        "serial": "SN-1",
        "operator": "qa",
        "state": "running",
        "status": "running",
        "procedure": "step_response",
        "step": 1,
        "steps": 2,
        "progress": 0.4,
        "latest": {"spool": 0.5, "p_a": 101.25},
        "started": now - 10,
        "event_time": now,
        "updated": now,
    }
    return row | kw


@pytest.fixture
def own_shop(shop, tmp_path):
    """A copy of the shop's runs folder index and database this test may change."""
    out, _, ids, _ = shop
    db_path = tmp_path / "shop.sqlite"
    shutil.copy(out.parent / "shop.sqlite", db_path)
    return out, f"sqlite:///{db_path}", ids


def test_sync_closes_the_live_row_of_a_run_the_server_lost(own_shop):
    """A run whose bench lost the database mid-run: its row says running, its live row
    running 40 %; ``bench db sync`` brings the run and ends its live row (its outcome,
    progress 1 for a decided run, updated now so the stream carries it)."""
    import sqlite3

    from bench.record.db import open_database
    from bench.record.db.sync import sync

    out, url, ids = own_shop
    path = url.removeprefix("sqlite:///")
    con = sqlite3.connect(path)
    con.execute("UPDATE runs SET status = 'running', ended = NULL WHERE id = ?", (ids[0],))
    con.commit()
    con.close()
    db = open_database(parse(url), out)
    stale = time.time() - 600
    db.publish_live(live_row(ids[0], updated=stale, event_time=stale))
    db.publish_live(live_row("other-run", updated=stale))  # not in the folder: untouched
    before = time.time()
    result = sync(out, db)
    assert result.pushed == 1
    rows = {r["run_id"]: r for r in db.live(0)}
    assert rows[ids[0]]["status"] == "failed" and rows[ids[0]]["state"] == "failed"
    assert rows[ids[0]]["progress"] == 1.0 and rows[ids[0]]["updated"] >= before
    assert rows["other-run"]["status"] == "running" and rows["other-run"]["updated"] == stale
    db.close()


def test_the_live_page_never_shows_a_finished_run_as_running_and_marks_stale_rows():
    from bench.web import pages

    now = time.time()
    text, cls = pages.live_status(live_row("a", state="done", status="passed"), now)
    assert (text, cls) == ("passed", "passed")
    assert pages.live_status(live_row("a", updated=now - 5), now) == ("running", "running")
    old = now - pages.STALE_S - 1
    text, cls = pages.live_status(live_row("a", updated=old), now)
    assert cls == "stale" and text == "stale — no update since " + time.strftime(
        "%H:%M:%S", time.localtime(old)
    )
    assert "stale" in pages.live_page([]) and "STALE_S = 30.0" in pages.live_page([])


def test_the_live_row_has_the_outcome_as_soon_as_the_sequencer_ends():
    """The state "done" comes before the run's end (its report is written between):
    the row says passed at once, not "done (running)"."""
    from bench.events import StateChanged
    from bench.record.db.live import FINAL, LivePublisher
    from bench.sequencer import STATUS

    assert FINAL == {state: str(status) for state, status in STATUS.items()}
    rows = []

    class Db:
        def publish_live(self, row):
            rows.append(row)

    class Remote:
        def submit(self, job, key=None):
            job(Db())

    pub = LivePublisher(Remote(), "bench-A")
    pub.row = live_row("r")
    pub._state(StateChanged(time=time.time(), run_id="r", state="done", trigger="close_done"))
    assert rows[-1]["status"] == "passed" and rows[-1]["progress"] == 1.0


LIVE_ID = "20991231-235959-V-live"


@pytest.fixture
def live_client(own_shop):
    """The dashboard on a copy of the shop's database whose live table has a run in
    progress (``LIVE_ID``: 40 %, latest spool 0.5 and p_a 101.25) not recorded yet."""
    from starlette.testclient import TestClient

    from bench.record.db import open_database
    from bench.web.app import create_app

    out, url, _ = own_shop
    db = open_database(parse(url), out)
    db.publish_live(live_row(LIVE_ID))
    db.close()
    with TestClient(create_app(parse(url), [out])) as c:
        yield c


def test_the_live_page_shows_the_rows_in_its_first_response(live_client):
    r = live_client.get("/live")
    assert r.status_code == 200
    row = re.search(rf"<tr class='live' id='live-{LIVE_ID}'.*?</tr>", r.text)
    assert row, r.text
    assert "40 %" in row[0] and "<td class='running'>running</td>" in row[0]
    assert "spool 0.5 rel, p_a 101.2 bar" in row[0]  # the latest values with their units
    assert "<p id='none' hidden>" in r.text
    assert "<p id='db-error' class='banner' role='alert' hidden>" in r.text


def test_the_live_page_says_when_the_database_cannot_be_read():
    import asyncio

    from starlette.testclient import TestClient

    from bench.events import StoreError
    from bench.web.app import create_app, live_stream

    url = parse("postgresql://qa:secret@127.0.0.1:1/nope")
    with TestClient(create_app(url, [ROOT])) as c:
        r = c.get("/live")
    assert r.status_code == 503
    banner = re.search(r"<p id='db-error'[^>]*>(.*?)</p>", r.text)
    assert banner and "unreachable" in banner[1] and "secret" not in r.text
    assert "hidden" not in banner[0]

    calls = []

    def fetch(since):
        calls.append(since)
        if len(calls) == 1:
            raise StoreError("the results database is unreachable: x")
        return [live_row("r", updated=5.0)]

    async def first(n):
        out = []
        gen = live_stream(fetch, 0.0)
        async for chunk in gen:
            out.append(chunk)
            if len(out) == n:
                break
        await gen.aclose()
        return out

    import bench.web.app as app_module

    slow, app_module.asyncio.sleep = app_module.asyncio.sleep, lambda s: slow(0)
    try:
        chunks = asyncio.run(first(4))
    finally:
        app_module.asyncio.sleep = slow
    assert chunks[1].startswith("event: dberror\n") and "unreachable" in chunks[1]
    assert chunks[2] == "event: dbok\ndata: {}\n\n" and chunks[3].startswith("id: 5.0\nevent: run")


def test_a_lost_pooled_connection_is_replaced_without_a_failed_request():
    """A pooled connection found dead (the server restarted) is dropped and the read runs
    once more on a new one; a new connection that fails is not retried (the error)."""
    from bench.record.db.base import Unreachable
    from bench.web.app import Pool

    opened, closed = [], []

    class Conn:
        def __init__(self):
            self.dead = False
            opened.append(self)

        def read(self):
            if self.dead:
                raise Unreachable("the results database is unreachable: x (server closed)")
            return "rows"

        def close(self):
            closed.append(self)

    pool = Pool(Conn)
    assert pool.call(lambda db: db.read()) == "rows"
    opened[0].dead = True  # the server restarted
    assert pool.call(lambda db: db.read()) == "rows"
    assert len(opened) == 2 and closed == [opened[0]]
    assert pool.call(lambda db: db.read()) == "rows" and len(opened) == 2  # kept

    def refused():
        raise Unreachable("the results database is unreachable: x (refused)")

    pool = Pool(refused)
    with pytest.raises(Unreachable):
        pool.call(lambda db: db.read())


def test_a_run_page_links_back_to_the_trends_the_pdf_and_the_exports(own_shop, tmp_path):
    from starlette.testclient import TestClient

    from bench.web.app import create_app

    out, url, ids = own_shop
    runs = tmp_path / "runs"
    shutil.copytree(out / ids[0], runs / ids[0])
    with TestClient(create_app(parse(url), [runs])) as c:
        r = c.get(f"/runs/{ids[0]}")
        assert r.status_code == 200
        bar = re.search(r"<nav id='dash-nav'.*?</nav>", r.text, re.S)[0]
        assert "id='back' href='/'" in bar and "href='/trend/t90_ms_a100'" in bar
        assert f"bench report {ids[0]} --pdf" in bar  # no PDF yet: how to make it
        assert c.get(f"/runs/{ids[0]}/report.pdf").status_code == 404
        csv_ = c.get(f"/runs/{ids[0]}/checks.csv")
        assert csv_.status_code == 200 and csv_.headers["content-type"].startswith("text/csv")
        lines = csv_.text.splitlines()
        assert "characteristic" in lines[0] and any("t90_ms_a100" in x for x in lines[1:])
        doc = c.get(f"/runs/{ids[0]}/checks.json").json()
        assert len(doc) == len(lines) - 1 and {x["run_id"] for x in doc} == {ids[0]}
        assert c.get("/runs/nope/checks.csv").status_code == 404
        (runs / ids[0] / "report.pdf").write_bytes(b"%PDF-1.4 test")
        assert f"href='/runs/{ids[0]}/report.pdf'" in c.get(f"/runs/{ids[0]}").text
        pdf = c.get(f"/runs/{ids[0]}/report.pdf")
        assert pdf.status_code == 200 and pdf.content == b"%PDF-1.4 test"
        assert pdf.headers["content-type"] == "application/pdf"


def test_a_run_in_progress_has_a_page(live_client):
    """Linked from the runs and the live page before its record is in the database."""
    r = live_client.get(f"/runs/{LIVE_ID}")
    assert r.status_code == 200
    assert "40 %" in r.text and "spool 0.5 rel, p_a 101.2 bar" in r.text
    assert "<span class='running' id='state'>running</span>" in r.text
    assert live_client.get("/runs/20991231-235959-V-none").status_code == 404


# ---- the repair shop: orders and capability ------------------------------------------
@pytest.fixture(scope="module")
def order_db(shop, tmp_path_factory):
    """A copy of the shop's database in which SN-1's two runs on bench A are repair order
    RO-WEB-1 (the worn valve as found, failing; as left, passing) with one note."""
    import sqlite3

    from bench.record.db import open_database

    out, _, ids, _ = shop
    path = tmp_path_factory.mktemp("orders") / "shop.sqlite"
    shutil.copy(out.parent / "shop.sqlite", path)
    con = sqlite3.connect(path)
    for run_id, stage in ((ids[0], "as-found"), (ids[1], "as-left")):
        con.execute(
            "UPDATE runs SET repair_order = 'RO-WEB-1', stage = ? WHERE id = ?", (stage, run_id)
        )
    con.commit()
    con.close()
    db = open_database(parse(f"sqlite:///{path}"), out)
    note = {"id": "n1", "time": 1.7e9, "finding": "pilot <worn>", "parts": ["PLT-9"]}
    db.put_notes("RO-WEB-1", [note])
    db.close()
    return f"sqlite:///{path}"


@pytest.fixture(scope="module")
def order_client(shop, order_db):
    """The dashboard on :func:`order_db`, in this process."""
    from starlette.testclient import TestClient

    from bench.web.app import create_app

    out = shop[0]
    with TestClient(create_app(parse(order_db), [out])) as c:
        yield c


def test_the_orders_pages_show_the_order_as_found_and_as_left(order_client, shop):
    out, _, ids, _ = shop
    r = order_client.get("/orders")
    assert r.status_code == 200 and "href='/orders'" in r.text
    (row,) = re.findall(r"<tr class='order' data-order='RO-WEB-1'>.*?</tr>", r.text)
    assert "SN-1" in row and "bench-A" in row
    assert f"href='/runs/{ids[0]}'>failed</a>" in row and f"href='/runs/{ids[1]}'>passed</a>" in row
    r = order_client.get("/orders/RO-WEB-1")
    assert r.status_code == 200
    cert = r.text[r.text.index("id=order") :]
    # each check's value ± U and decision, as the runs' own results.json have them
    from bench.limits import value_with_u
    from bench.report import fmt
    from bench.trend import describe

    def results(run_id):
        doc = json.loads((out / run_id / "results.json").read_text())
        return {c["name"]: c for p in doc["procedures"] for c in p["checks"]}

    found, left = results(ids[0]), results(ids[1])
    table = cert[cert.index("id=changes") : cert.index("</table>", cert.index("id=changes"))]
    t90 = table[table.index("<td>t90_ms_a100</td>") :].split("</tr>")[0]
    a, b = found["t90_ms_a100"], left["t90_ms_a100"]
    res = describe("t90_ms_a100", "step")[2]  # stated as the run's own certificate does
    assert f"{value_with_u(a['value'], a['uncertainty'], res)}</td><td class=fail>fail" in t90
    assert f"{value_with_u(b['value'], b['uncertainty'], res)}</td><td class=pass>pass" in t90
    assert fmt(b["value"] - a["value"], res) in t90
    assert "pilot &lt;worn&gt;" in cert and "PLT-9" in cert
    assert f"<a href='/runs/{ids[0]}'>" in r.text  # the runs linked
    sn1 = order_client.get("/api/runs", params={"serial": "SN-1"}).json()
    assert [(x["run_id"], x["order"], x["stage"]) for x in sn1] == [
        (ids[1], "RO-WEB-1", "as-left"),
        (ids[0], "RO-WEB-1", "as-found"),
    ]
    sn2 = order_client.get("/api/runs", params={"bench": "bench-B"}).json()
    assert sn2 and {(x["order"], x["stage"]) for x in sn2} == {(None, None)}
    assert order_client.get("/orders/RO-none").status_code == 404
    assert order_client.get("/orders/..%2Fx").status_code in (400, 404)


def test_the_capability_page_against_statistics_of_its_own(order_client, shop):
    """n, mean, s, Cp, Cpk, the chart's limits and rule-1 points, the first-pass yield
    and the Pareto, each computed here from the database's check rows."""
    import sqlite3
    import statistics

    out, _, ids, _ = shop
    r = order_client.get("/spc")
    assert r.status_code == 200 and "href='/spc/t90_ms_a100'" in r.text
    r = order_client.get("/spc/t90_ms_a100")
    assert r.status_code == 200
    con = sqlite3.connect(out.parent / "shop.sqlite")
    rows = con.execute(
        "SELECT run_id, value, min, max FROM checks WHERE characteristic = 't90_ms_a100' "
        "ORDER BY time, run_id"
    ).fetchall()
    runs = con.execute("SELECT serial, status, started FROM runs").fetchall()
    failing = con.execute(
        "SELECT characteristic, count(*) FROM checks WHERE passed = 0 GROUP BY characteristic"
    ).fetchall()
    con.close()
    values = [v for _, v, _, _ in rows]
    mean, s = statistics.fmean(values), statistics.stdev(values)
    usl = rows[-1][3]
    lsl = rows[-1][2]

    def shown(key):
        return re.search(rf"id='spc-{key}'>([^<]*)<", r.text)[1]

    assert shown("n") == str(len(values)) == "63"
    assert shown("mean").startswith(f"{mean:.4g}") and shown("s").startswith(f"{s:.4g}")
    sides = [d for d in ((usl - mean) if usl is not None else None,
                         (mean - lsl) if lsl is not None else None) if d is not None]  # fmt: skip
    assert shown("cpk") == f"{min(sides) / (3 * s):.3f}"
    if lsl is not None and usl is not None:
        assert shown("cp") == f"{(usl - lsl) / (6 * s):.3f}"
    else:  # one-sided: Cp undefined
        assert shown("cp") == "—"
    low, high = (float(x) for x in shown("cpk_ci").split(" … "))
    assert low < min(sides) / (3 * s) < high
    # the chart: one circle per value, rule 1 the values beyond x̄ ± 2.66·MR̄
    mr = statistics.fmean(abs(values[i] - values[i - 1]) for i in range(1, len(values)))
    ucl, lcl = mean + 2.66 * mr, mean - 2.66 * mr
    found = re.findall(
        r"<circle class='(point|rule\d)' data-run='([^']*)' data-value='([^']*)' "
        r"data-rules='([^']*)'",
        r.text,
    )
    circles = [(cls, run, v) for cls, run, v, _ in found]
    assert [float(v) for _, _, v in circles] == values
    beyond = [run for cls, run, _ in circles if cls == "rule1"]
    # rule 4, counted here: the 8th and later of successive values on one side of x̄
    side = [(v > mean) - (v < mean) for v in values]
    run4 = [i for i in range(7, len(values)) if side[i] and len(set(side[i - 7 : i + 1])) == 1]
    assert [i for i, (*_, rules) in enumerate(found) if "4" in rules.split()] == run4
    assert run4  # the 60 copies of one run sit on one side of the centre
    assert beyond == [run for run, v, _, _ in rows if v > ucl or v < lcl]
    assert beyond == [ids[0]]  # the worn valve's slow response, among 62 good ones
    lines = dict(re.findall(r"data-line='(\w+)' data-value='([^']*)'", r.text))
    assert float(lines["ucl"]) == pytest.approx(ucl, rel=1e-12)
    assert float(lines["lcl"]) == pytest.approx(lcl, rel=1e-12)
    assert float(lines["usl"]) == usl
    # first-pass yield: of each serial's earliest run
    first = {}
    for serial, status, _started in sorted(runs, key=lambda x: x[2]):
        first.setdefault(serial, status)
    passed = sum(1 for v in first.values() if v == "passed")
    assert f"{passed} of {len(first)} serials" in r.text
    assert f"= {100 * passed / len(first):.1f} %" in r.text
    pareto = re.findall(
        r"<tr class='pareto'><td>[^<]*</td><td>([^<]*)</td><td class='num'>(\d+)", r.text
    )
    assert sorted((n, int(k)) for n, k in pareto) == sorted(failing)
    assert order_client.get("/spc/nope_pct").status_code == 404
    assert order_client.get("/spc/t90_ms_a100", params={"since": "x"}).status_code == 400
    assert "0 serials" not in order_client.get("/spc/t90_ms_a100", params={"serial": "SN-2"}).text


@pytest.mark.browser
def test_the_orders_and_capability_pages_in_a_real_browser(shop, order_db, tmp_path):
    """From the navigation to the orders, one order's certificate (both decisions), and
    the capability page with its chart: the SVG drawn, one point per value, the rule-1
    point marked, no console errors; screenshots of both pages."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait

    out, _, ids, _ = shop
    servers = serve(order_db, out)
    url = next(servers)
    opts = webdriver.ChromeOptions()
    opts.binary_location = BROWSER
    for flag in ("--headless=new", *QUIET_BROWSER_FLAGS, f"--user-data-dir={tmp_path / 'p'}"):
        opts.add_argument(flag)
    opts.add_argument("--window-size=1280,1400")
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(service=Service(DRIVER), options=opts)
    try:
        driver.execute_cdp_cmd("Network.enable", {})
        driver.execute_cdp_cmd(
            "Network.setExtraHTTPHeaders", {"headers": {"Authorization": f"Bearer {TOKEN}"}}
        )
        driver.get(url + "/")
        driver.find_element(By.LINK_TEXT, "Orders").click()
        WebDriverWait(driver, 10).until(lambda d: d.title.startswith("Repair orders"))
        rows = driver.find_elements(By.CSS_SELECTOR, "tr.order")
        assert [r.get_attribute("data-order") for r in rows] == ["RO-WEB-1"]
        driver.find_element(By.LINK_TEXT, "RO-WEB-1").click()
        WebDriverWait(driver, 10).until(lambda d: d.title.startswith("Repair order RO-WEB-1"))
        table = driver.find_element(By.ID, "changes")
        assert table.is_displayed()
        t90 = [r for r in table.find_elements(By.TAG_NAME, "tr") if "t90_ms_a100" in r.text]
        cells = [c.text for c in t90[0].find_elements(By.TAG_NAME, "td")]
        assert cells[5] == "fail" and cells[7] == "pass"  # as found, as left
        assert "pilot <worn>" in driver.find_element(By.ID, "findings").text
        driver.save_screenshot(str(tmp_path / "order.png"))
        driver.find_element(By.LINK_TEXT, "SPC").click()
        driver.find_element(By.LINK_TEXT, "t90_ms_a100").click()
        WebDriverWait(driver, 10).until(lambda d: d.title.startswith("Capability of"))
        chart = driver.find_element(By.ID, "chart")
        assert chart.size["width"] > 300 and chart.size["height"] > 100  # drawn
        n = int(driver.find_element(By.ID, "spc-n").text)
        assert len(driver.find_elements(By.CSS_SELECTOR, "#chart circle")) == n
        marked = driver.find_elements(By.CSS_SELECTOR, "#chart circle.rule1")
        assert [m.get_attribute("data-run") for m in marked] == [ids[0]]
        colour = driver.execute_script("return getComputedStyle(arguments[0]).fill", marked[0])
        assert colour == "rgb(179, 38, 30)"  # marked red
        # the other rules' points: each rule its own colour, none the plain points' blue
        fills = {}
        for rule in (2, 3, 4):
            for m in driver.find_elements(By.CSS_SELECTOR, f"#chart circle.rule{rule}"):
                fills.setdefault(rule, set()).add(
                    driver.execute_script("return getComputedStyle(arguments[0]).fill", m)
                )
        assert fills, "no point flagged by rules 2-4"  # the 60 copies: rule 4 at least
        plain = driver.execute_script(
            "return getComputedStyle(document.querySelector('#chart circle.point')).fill"
        )
        seen = [f for fs in fills.values() for f in fs]
        assert len(set(seen)) == len(fills) and plain not in seen and colour not in seen
        assert driver.find_element(By.ID, "mr-chart").size["height"] > 50
        assert "rule 4" in driver.find_element(By.ID, "rules").text
        driver.save_screenshot(str(tmp_path / "spc.png"))
        assert [e for e in driver.get_log("browser") if e["level"] == "SEVERE"] == []
    finally:
        driver.quit()
        next(servers, None)
    if os.environ.get("VALVEBENCH_SCREENSHOTS"):
        for name in ("order.png", "spc.png"):
            shutil.copy(tmp_path / name, os.environ["VALVEBENCH_SCREENSHOTS"])
