"""Repair orders on the twin: as found (null bias 1.2 %: fails ±1 %), a finding and a
replaced part, as left (0.1 %: passes); the order's certificate shows both values, their
U and decisions and the change, checked against the two runs' own results.json."""

from __future__ import annotations

import dataclasses
import json
import threading
from pathlib import Path

import pytest
from conftest import ROOT, bench, short_flow_recipe

from bench.orders import add_note, read_order

# one worker builds this module's shared runs once (pyproject: --dist loadgroup)
pytestmark = pytest.mark.xdist_group("orders")


@pytest.fixture(scope="module")
def order(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("order")
    recipe, out = (
        short_flow_recipe(tmp, str(ROOT / "recipes/valves/example-servo-40.yaml")),
        tmp / "runs",
    )
    import yaml

    doc = yaml.safe_load(recipe.read_text())
    doc["steps"][0]["name"] = "flow at 70 bar"  # a step named otherwise than its procedure
    recipe.write_text(yaml.safe_dump(doc))
    ids = {}
    for stage, bias, code in (("as-found", 1.2, 1), ("as-left", 0.1, 0)):
        r = bench(
            "run", recipe, "--no-ui", "--json", "--out", out, "--serial", "SN-77",
            "--order", "RO-2026-17", "--stage", stage, "--twin-set", f"null_bias_pct={bias}",
            "--customer", "Hydraulik <Nord> GmbH",
        )  # fmt: skip
        assert r.returncode == code, r.stdout[-2000:] + r.stderr[-2000:]
        ids[stage] = json.loads(r.stdout)["run_id"]
        if stage == "as-found":
            n = bench(
                "order", "note", "RO-2026-17", "--finding", "null bias off: worn <nozzle>",
                "--part", "FLT-0042", "--part", "OR-12x2", "--out", out, "--json",
            )  # fmt: skip
            assert n.returncode == 0, n.stdout
    return out, ids


def results(out: Path, run_id: str) -> dict:
    doc = json.loads((out / run_id / "results.json").read_text())
    return {c["name"]: c for p in doc["procedures"] for c in p["checks"]}


def test_runs_record_their_order_and_stage(order):
    out, ids = order
    for stage, run_id in ids.items():
        meta = json.loads((out / run_id / "run.json").read_text())
        assert (meta["order"], meta["stage"]) == ("RO-2026-17", stage)
    rows = json.loads(bench("history", "--out", out, "--json").stdout)["runs"]
    assert {(r["id"], r["order"], r["stage"]) for r in rows} == {
        (ids["as-found"], "RO-2026-17", "as-found"),
        (ids["as-left"], "RO-2026-17", "as-left"),
    }
    r = bench("history", "--out", out, "--order", "RO-other", "--json")
    assert json.loads(r.stdout)["runs"] == []


def test_the_order_report_shows_both_values_and_the_change(order):
    out, ids = order
    r = bench("report", "--order", "RO-2026-17", "--out", out, "--json")
    assert r.returncode == 0, r.stdout
    doc = json.loads(r.stdout)
    assert doc["runs"] == [
        {"run_id": ids["as-found"], "stage": "as-found", "status": "failed"},
        {"run_id": ids["as-left"], "stage": "as-left", "status": "passed"},
    ]
    found, left = results(out, ids["as-found"]), results(out, ids["as-left"])
    row = next(c for c in doc["changes"] if c["characteristic"] == "null_bias_pct")
    assert row["as_found"]["value"] == found["null_bias_pct"]["value"]
    assert row["as_left"]["value"] == left["null_bias_pct"]["value"]
    assert row["as_found"]["uncertainty"] == found["null_bias_pct"]["uncertainty"]
    assert (row["as_found"]["decision"], row["as_left"]["decision"]) == ("fail", "pass")
    change = left["null_bias_pct"]["value"] - found["null_bias_pct"]["value"]
    assert row["change"] == pytest.approx(change, rel=1e-12)
    assert change == pytest.approx(-1.1, abs=0.1)
    assert {c["characteristic"] for c in doc["changes"]} == set(found)
    assert doc["findings"] == ["null bias off: worn <nozzle>"]
    assert doc["parts"] == ["FLT-0042", "OR-12x2"]
    page = Path(doc["report"]).read_text()
    assert Path(doc["report"]) == out / "orders" / "RO-2026-17" / "report.html"
    from bench.limits import value_with_u
    from bench.report import fmt
    from bench.trend import describe

    table = page[page.index("id=changes") : page.index("</table>", page.index("id=changes"))]
    nb = table[table.index("null_bias_pct") :].split("</tr>")[0]
    # each value ± U as the run's own certificate states it (resolution, U to 2 digits)
    res = describe("null_bias_pct", "flow")[2]
    for state in (found, left):
        c = state["null_bias_pct"]
        assert value_with_u(c["value"], c["uncertainty"], res) in nb
    assert fmt(change, res) in nb
    assert "class=fail>fail" in nb and "class=pass>pass" in nb
    assert "worn &lt;nozzle&gt;" in page and "FLT-0042, OR-12x2" in page


def test_order_errors_are_exit_2(order, tmp_path):
    out, _ = order
    r = bench("report", "--order", "RO-none", "--out", out, "--json")
    assert r.returncode == 2 and "no run of order" in json.loads(r.stdout)["reason"]
    r = bench("order", "note", "../escape", "--finding", "x", "--out", out, "--json")
    assert r.returncode == 2
    r = bench("order", "note", "RO-1", "--out", out, "--json")
    assert r.returncode == 2 and "--finding" in json.loads(r.stdout)["reason"]
    r = bench("run", "recipes/flow.yaml", "--order", "RO-1", "--no-ui", "--json", "--out", tmp_path)
    assert r.returncode == 2 and "--stage" in json.loads(r.stdout)["reason"]
    r = bench("report", "--out", out, "--json")
    assert r.returncode == 2


def test_notes_are_appended_whole(tmp_path):
    threads = [
        threading.Thread(target=add_note, args=(tmp_path, "RO-9", f"finding {i}", []))
        for i in range(8)
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    doc = read_order(tmp_path, "RO-9")
    assert sorted(n["finding"] for n in doc["notes"]) == [f"finding {i}" for i in range(8)]
    assert not [p for p in (tmp_path / "orders").iterdir() if p.suffix == ".tmp"]


def two_bench_copies(out: Path, ids: dict, base: Path) -> tuple[Path, Path]:
    """The order's runs as two benches recorded them: the as-found run and the notes in
    one runs folder (bench A), the as-left run in another (bench B)."""
    import shutil

    folders = {}
    for stage, name in (("as-found", "bench-A"), ("as-left", "bench-B")):
        dst = base / name / ids[stage]
        shutil.copytree(out / ids[stage], dst)
        meta = json.loads((dst / "run.json").read_text())
        (dst / "run.json").write_text(json.dumps({**meta, "bench": name}))
        folders[stage] = dst.parent
    shutil.copytree(out / "orders", folders["as-found"] / "orders", ignore=_no_reports)
    return folders["as-found"], folders["as-left"]


def _no_reports(folder, names):
    return [n for n in names if not n.endswith(".json")]


def test_the_database_keeps_the_order_across_benches(order, tmp_path):
    """Synced from two benches into one SQLite results database, the order reads back
    whole from it — runs of both benches, the notes — and its certificate from the
    database equals the one from the run folders."""
    out, ids = order
    a, b = two_bench_copies(out, ids, tmp_path)
    db = f"sqlite:///{tmp_path / 'shop.sqlite'}"
    for folder in (a, b):
        r = bench("db", "sync", "--out", folder, "--db", db, "--json")
        assert json.loads(r.stdout)["pushed"] == 1, r.stdout
    here = tmp_path / "office"
    r = bench("report", "--order", "RO-2026-17", "--db", db, "--out", here, "--json")
    assert r.returncode == 0, r.stdout
    from_db = json.loads(r.stdout)
    from_folders = json.loads(
        bench("report", "--order", "RO-2026-17", "--out", out, "--json").stdout
    )
    assert from_db["source"] == db and from_folders["source"] == str(out)
    assert from_db["runs"] == from_folders["runs"]
    assert (from_db["findings"], from_db["parts"]) == (
        from_folders["findings"],
        from_folders["parts"],
    )
    key = ("characteristic", "change")
    assert [[c[k] for k in key] for c in from_db["changes"]] == [
        [c[k] for k in key] for c in from_folders["changes"]
    ]
    for a_row, f_row in zip(from_db["changes"], from_folders["changes"], strict=True):
        for side in ("as_found", "as_left"):
            for k in ("value", "uncertainty", "decision", "passed", "min", "max"):
                assert a_row[side][k] == f_row[side][k], (a_row["characteristic"], side, k)
    page = Path(from_db["report"]).read_text()
    assert Path(from_db["report"]) == here / "orders" / "RO-2026-17" / "report.html"
    assert "(bench bench-A)" in page and "(bench bench-B)" in page
    assert "worn &lt;nozzle&gt;" in page
    show = json.loads(bench("order", "show", "RO-2026-17", "--db", db, "--json").stdout)
    assert show["runs"] == from_db["runs"]
    rows = json.loads(bench("history", "--db", db, "--json").stdout)["runs"]
    assert {(r["run_id"], r["order"], r["stage"], r["bench"]) for r in rows} == {
        (ids["as-found"], "RO-2026-17", "as-found", "bench-A"),
        (ids["as-left"], "RO-2026-17", "as-left", "bench-B"),
    }
    # a second sync writes nothing new: the notes are there once
    r = bench("db", "sync", "--out", a, "--db", db, "--json")
    assert json.loads(r.stdout) == {"pushed": 0, "already": 1, "failed": 0}
    import sqlite3

    with sqlite3.connect(tmp_path / "shop.sqlite") as c:
        assert c.execute("SELECT count(*) FROM order_notes").fetchone()[0] == 1
    # a note made on the office's machine goes to the database at once
    r = bench(
        "order", "note", "RO-2026-17", "--finding", "spool re-lapped", "--db", db,
        "--out", here, "--bench", "office", "--json",
    )  # fmt: skip
    assert json.loads(r.stdout)["database"] == {"url": db, "reached": True}
    show = json.loads(bench("order", "show", "RO-2026-17", "--db", db, "--json").stdout)
    assert show["findings"] == ["null bias off: worn <nozzle>", "spool re-lapped"]
    r = bench("report", "--order", "RO-none", "--db", db, "--json")
    assert r.returncode == 2 and "in the results database" in json.loads(r.stdout)["reason"]


def test_a_sync_writes_the_order_into_rows_an_older_version_wrote(order, tmp_path):
    """Rows of schema version 3 (no order): migrated, their order '' — the next sync
    rewrites them from the records."""
    import sqlite3

    out, ids = order
    path = tmp_path / "old.sqlite"
    db = f"sqlite:///{path}"
    assert json.loads(bench("db", "sync", "--out", out, "--db", db, "--json").stdout)["pushed"] == 2
    with sqlite3.connect(path) as c:
        c.execute("UPDATE runs SET repair_order = '', stage = '' WHERE id = ?", [ids["as-left"]])
    r = bench("db", "sync", "--out", out, "--db", db, "--json")
    assert json.loads(r.stdout) == {"pushed": 1, "already": 1, "failed": 0}
    show = json.loads(bench("order", "show", "RO-2026-17", "--db", db, "--json").stdout)
    assert [r["stage"] for r in show["runs"]] == ["as-found", "as-left"]


def test_each_runs_certificate_states_its_order_and_stage(order):
    """The run's own certificate (report.html, which its PDF prints) names the repair
    order and the stage; a run without an order has no such rows."""
    import re

    from bench.report import _order

    out, ids = order
    for stage, run_id in ids.items():
        page = (out / run_id / "report.html").read_text()
        cert = page[page.index("id='certificate'") : page.index("</section>")]
        assert re.search(r"<td>Repair order</td><td>RO-2026-17</td>", cert)
        word = {"as-found": "as found (the valve as received", "as-left": "as left (the valve"}
        assert f"<td>Stage</td><td>{word[stage]}" in cert
    assert _order({"serial": "SN-1"}) == []


def test_a_note_with_a_bad_database_address_writes_nothing(tmp_path):
    r = bench(
        "order", "note", "RO-3", "--finding", "x", "--db", "mysql://qa:s3cret@h/db",
        "--out", tmp_path, "--json",
    )  # fmt: skip
    assert r.returncode == 2 and "s3cret" not in r.stdout
    assert not (tmp_path / "orders").exists()


def test_a_note_is_kept_locally_when_the_database_is_unreachable(tmp_path):
    """The orders file is the record: an unreachable server is said (masked), the note
    is kept, and ``bench db sync`` pushes it later."""
    url = "postgresql://qa:s3cret@127.0.0.1:1/nope"
    r = bench("order", "note", "RO-4", "--finding", "x", "--db", url, "--out", tmp_path, "--json")
    assert r.returncode == 0, r.stdout
    doc = json.loads(r.stdout)
    assert doc["database"]["reached"] is False and "bench db sync" in doc["database"]["reason"]
    assert "s3cret" not in r.stdout and ":***@" in doc["database"]["url"]
    assert [n["finding"] for n in read_order(tmp_path, "RO-4")["notes"]] == ["x"]


def _same_certificate(from_db, from_folders) -> None:
    """The two reports of one order state the same: the certificate's HTML is the same,
    and every change row's values, with every key the database row has."""
    from bench.orders import certificate

    assert certificate(from_db) == certificate(from_folders)
    a, b = from_db.as_dict()["changes"], from_folders.as_dict()["changes"]
    assert [(c["step"], c["characteristic"], c["unit"], c["limit"]) for c in a] == [
        (c["step"], c["characteristic"], c["unit"], c["limit"]) for c in b
    ]
    for x, y in zip(a, b, strict=True):
        for side in ("as_found", "as_left"):
            assert x[side].items() <= y[side].items(), (x["characteristic"], side)


def test_the_certificate_from_the_database_is_the_one_from_the_folders(order, tmp_path):
    """The same order's certificate read from the run folders and from the database —
    the runs folder's own index (written as the runs ran) and a shop database filled by
    ``bench db sync`` — is the same page: the valve's model (not its catalogue id), the
    customer, the steps by their names, the limits as the recipe words them."""
    from bench.orders import load_order, load_order_db
    from bench.record.db import open_database

    out, _ = order
    folders = load_order(out, "RO-2026-17")
    ref = folders.found
    assert ref is not None and ref.valve_model != ref.valve  # "<maker> <model>", not the id
    assert ref.customer == "Hydraulik <Nord> GmbH"
    assert {c.step for c in folders.rows} == {"flow at 70 bar"}
    rated = next(c for c in folders.rows if c.characteristic == "rated_flow_pos_lpm")
    assert rated.limit.endswith("± 10 %")  # the recipe's words, not min … max
    db_url = f"sqlite:///{tmp_path / 'shop.sqlite'}"
    assert (
        json.loads(bench("db", "sync", "--out", out, "--db", db_url, "--json").stdout)["pushed"]
        == 2
    )
    for url in (None, db_url):  # None: the runs folder's index.sqlite, the writer's rows
        db = open_database(url, out, readonly=True)
        assert db is not None
        try:
            rep = load_order_db(db, "RO-2026-17")
            if url is None:  # the runs folder's own index holds runs, not the orders file
                assert rep.notes == []
                rep = dataclasses.replace(rep, notes=folders.notes)
            _same_certificate(rep, folders)
        finally:
            db.close()
    page = json.loads(
        bench("report", "--order", "RO-2026-17", "--db", db_url, "--out", tmp_path / "o",
              "--json").stdout
    )["report"]  # fmt: skip
    text = Path(page).read_text()
    assert f"<td>Valve</td><td>{ref.valve_model}</td>" in text
    assert "<td>Customer</td><td>Hydraulik &lt;Nord&gt; GmbH</td>" in text


def test_a_sync_rewrites_check_rows_without_step_names(order, tmp_path):
    """Rows written before schema version 5 (no step name, no limit wording, no valve
    model): the next sync rewrites them from the records, and the certificate from the
    database is then the one from the folders."""
    import sqlite3

    from bench.orders import load_order, load_order_db
    from bench.record.db import open_database

    out, ids = order
    path = tmp_path / "old.sqlite"
    url = f"sqlite:///{path}"
    r = bench("db", "sync", "--out", out, "--db", url, "--json")
    assert json.loads(r.stdout)["pushed"] == 2
    with sqlite3.connect(path) as c:
        c.execute("UPDATE checks SET step_name = '', limit_text = '' WHERE run_id = ?",
                  [ids["as-left"]])  # fmt: skip
        c.execute("UPDATE runs SET valve_model = '', customer = '' WHERE id = ?", [ids["as-left"]])
    db = open_database(url, out, readonly=True)
    assert db is not None
    thin = load_order_db(db, "RO-2026-17")
    db.close()
    assert thin.left is not None and thin.left.valve_model == thin.left.valve  # the id alone
    r = bench("db", "sync", "--out", out, "--db", url, "--json")
    assert json.loads(r.stdout) == {"pushed": 1, "already": 1, "failed": 0}
    db = open_database(url, out, readonly=True)
    assert db is not None
    try:
        _same_certificate(load_order_db(db, "RO-2026-17"), load_order(out, "RO-2026-17"))
    finally:
        db.close()
