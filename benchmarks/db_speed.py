"""The results database's speed, on SQLite and on PostgreSQL.

For each database: runs and checks written per second the way a bench writes them while
it runs (a run row at the start, 8 checks when the step is done, the row updated at the
end: three transactions) and the way ``bench db sync`` writes them (one transaction per
run); then, filled to 10⁴ runs (8 checks each), the query time of ``history`` (the newest
page of 50, a serial's runs, the whole list, the count) and of ``trend`` (a
characteristic across all runs, and one serial's); then the live page's latency end to
end: a real-time run in its own process publishes its progress, ``bench web`` streams it
as server-sent events, and each event's arrival is compared with the time of the bench's
event it carries.

PostgreSQL: ``$VALVEBENCH_TEST_PG`` (an admin URL), else a throw-away cluster started
here (durable settings: fsync on, as a shop's server), removed at the end.

    python benchmarks/db_speed.py --json [--runs 10000] [--writes 300] [--no-live]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "bench"))
sys.path.insert(0, str(ROOT / "tests"))
CHECKS = (
    "rated_flow_pos_lpm",
    "rated_flow_neg_lpm",
    "symmetry_pct",
    "linearity_pct",
    "hysteresis_pct",
    "null_bias_pct",
    "overlap_pct",
    "polarity",
)


def rows_of(
    i: int, t0: float, bench: str = "bench-1"
) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    run_id = f"{time.strftime('%Y%m%d-%H%M%S', time.gmtime(t0 + i))}-bm-{uuid.uuid4().hex[:8]}"
    serial = f"SN-{i % 500:04d}"
    run = {
        "id": run_id,
        "started": t0 + 60.0 * i,
        "ended": t0 + 60.0 * i + 50,
        "status": "passed" if i % 10 else "failed",
        "reason": "",
        "valve": "example-servo-40",
        "serial": serial,
        "operator": "ada",
        "device": "twin",
        "recipe": "Flow-signal characteristic",
        "recipe_sha256": "0" * 64,
        "software": "bench",
        "summary": "8/8 checks passed",
        "pid": 1,
        "host": "bench-host",
        "dir": f"/runs/{run_id}",
        "bench": bench,
    }
    checks = [
        {
            "run_id": run_id,
            "step": 0,
            "procedure": "flow",
            "characteristic": c,
            "unit": "%",
            "value": 0.2 + 0.001 * (i % 100),
            "min": None,
            "max": 1.0,
            "nominal": None,
            "passed": 1,
            "time": t0 + 60.0 * i + 40,
            "serial": serial,
            "valve": "example-servo-40",
            "device": "twin",
            "bench": bench,
        }
        for c in CHECKS
    ]
    return run, checks


def best(fn: Any, repeat: int = 5) -> float:
    """The best of ``repeat`` calls [ms]."""
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return round(min(times) * 1000, 2)


def measure(url: str, runs: int, writes: int) -> dict[str, Any]:
    from bench.record.db import open_database
    from bench.record.filters import RunFilter as F

    db = open_database(url, Path(tempfile.gettempdir()), check=False)
    assert db is not None
    db.upgrade()
    t0 = time.time() - 86400 * 365
    # as the bench writes while it runs: three transactions per run
    t = time.perf_counter()
    for i in range(writes):
        run, checks = rows_of(i, t0)
        head = {k: v for k, v in run.items() if k not in ("ended", "summary")}
        db.insert(**head)
        db.add_checks(checks)
        db.update(run["id"], ended=run["ended"], status=run["status"], summary=run["summary"])
    live_s = time.perf_counter() - t
    # as bench db sync writes: one transaction per run
    t = time.perf_counter()
    for i in range(writes, 2 * writes):
        db.put_run(*rows_of(i, t0))
    sync_s = time.perf_counter() - t
    # fill to `runs` (bulk, not measured)
    fill = time.perf_counter()
    have = 2 * writes
    while have < runs:
        n = min(1000, runs - have)
        batch = [rows_of(i, t0, f"bench-{i % 3 + 1}") for i in range(have, have + n)]
        with db.transaction():
            cols = list(batch[0][0])
            db._raw_many(
                f"INSERT INTO runs ({', '.join(cols)}) VALUES ({', '.join('?' * len(cols))})",
                [[r[c] for c in cols] for r, _ in batch],
            )
            ccols = list(batch[0][1][0])
            db._raw_many(
                f"INSERT INTO checks ({', '.join(ccols)}) VALUES ({', '.join('?' * len(ccols))})",
                [[c[k] for k in ccols] for _, cs in batch for c in cs],
            )
        have += n
    fill_s = time.perf_counter() - fill
    if db.dialect == "postgresql":
        db._raw("ANALYZE", ())
    total = db.count()
    out = {
        "runs_in_database": total,
        "checks_in_database": int(db._query("SELECT count(*) AS n FROM checks")[0]["n"]),
        "bench_writes": {
            "runs_per_s": round(writes / live_s, 1),
            "checks_per_s": round(writes * len(CHECKS) / live_s, 1),
        },
        "sync_writes": {
            "runs_per_s": round(writes / sync_s, 1),
            "checks_per_s": round(writes * len(CHECKS) / sync_s, 1),
        },
        "bulk_fill_runs_per_s": round((runs - 2 * writes) / fill_s, 1)
        if runs > 2 * writes
        else None,
        "query_ms": {
            "history_newest_page_50": best(lambda: db.rows(F(limit=50))),
            "history_page_100_of_50": best(lambda: db.rows(F(limit=50, page=100))),
            "history_one_serial": best(lambda: db.rows(F(serial="SN-0042", limit=0))),
            "history_one_bench_page": best(lambda: db.rows(F(bench="bench-2", limit=50))),
            "history_all": best(lambda: db.rows(F(limit=0)), 3),
            "count": best(lambda: db.count()),
            "trend_all_runs": best(lambda: db.checks(F(characteristic="hysteresis_pct")), 3),
            "trend_one_serial": best(
                lambda: db.checks(F(characteristic="hysteresis_pct", serial="SN-0042"))
            ),
        },
    }
    db.close()
    return out


def live_latency(url: str, work: Path) -> dict[str, Any]:
    """A real-time run publishes; ``bench web`` streams; arrival − event time [ms]."""
    import httpx
    from dbserver import free_port

    out = work / f"runs-{uuid.uuid4().hex[:6]}"
    port = free_port()
    web = subprocess.Popen(
        [sys.executable, "-m", "bench.cli", "web", "--db", url, "--out", out, "--port", str(port)],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    base = f"http://127.0.0.1:{port}"
    try:
        for _ in range(300):
            try:
                httpx.get(base + "/favicon.ico", timeout=1)
                break
            except httpx.HTTPError:
                time.sleep(0.1)
        serial = f"SN-LAT-{uuid.uuid4().hex[:4]}"
        run = subprocess.Popen(
            [
                *(sys.executable, "-m", "bench.cli", "run", "tests/data/short_steps.yaml"),
                *("--realtime", "--no-ui", "--json", "--out", out, "--db", url, "--serial", serial),
            ],
            cwd=ROOT,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        lat = []
        with httpx.stream("GET", base + "/live/events", timeout=60) as r:
            for line in r.iter_lines():
                if not line.startswith("data: "):
                    continue
                row = json.loads(line[6:])
                if row["serial"] != serial:
                    continue
                lat.append(time.time() - row["event_time"])
                if row["status"] != "running":
                    break
        run.wait(60)
    finally:
        web.terminate()
        web.wait(10)
    lat.sort()
    return {
        "events": len(lat),
        "median_ms": round(statistics.median(lat) * 1000, 1),
        "p95_ms": round(lat[int(0.95 * (len(lat) - 1))] * 1000, 1),
        "max_ms": round(lat[-1] * 1000, 1),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=10_000)
    ap.add_argument("--writes", type=int, default=300)
    ap.add_argument("--no-live", action="store_true")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    from dbserver import from_env, start_cluster

    report: dict[str, Any] = {"runs": args.runs, "writes": args.writes}
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        sqlite_url = f"sqlite:///{work / 'bench.sqlite'}"
        report["sqlite"] = measure(sqlite_url, args.runs, args.writes)
        if not args.no_live:
            report["sqlite"]["live_latency"] = live_latency(sqlite_url, work)
        server = from_env()
        own = server is None
        try:
            if server is None:
                server = start_cluster()
            url = server.create_db("bench")
            report["postgresql"] = measure(url, args.runs, args.writes)
            if not args.no_live:
                report["postgresql"]["live_latency"] = live_latency(url, work)
        except RuntimeError as e:
            report["postgresql"] = {"skipped": str(e)}
        finally:
            if own and server is not None:
                server.remove()
    if args.json:
        print(json.dumps(report, indent=1))
        return
    for kind in ("sqlite", "postgresql"):
        print(kind, json.dumps(report[kind], indent=1))


if __name__ == "__main__":
    main()
