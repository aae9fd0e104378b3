"""Repair orders on the twin: as found (null bias 1.2 %: fails ±1 %), a finding and a
replaced part, as left (0.1 %: passes); the order's certificate shows both values, their
U and decisions and the change, checked against the two runs' own results.json."""

from __future__ import annotations

import json
import threading
from pathlib import Path

import pytest
from conftest import ROOT, bench, short_flow_recipe

from bench.orders import add_note, read_order


@pytest.fixture(scope="module")
def order(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("order")
    recipe, out = (
        short_flow_recipe(tmp, str(ROOT / "recipes/valves/example-servo-40.yaml")),
        tmp / "runs",
    )
    ids = {}
    for stage, bias, code in (("as-found", 1.2, 1), ("as-left", 0.1, 0)):
        r = bench(
            "run", recipe, "--no-ui", "--json", "--out", out, "--serial", "SN-77",
            "--order", "RO-2026-17", "--stage", stage, "--twin-set", f"null_bias_pct={bias}",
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
    from bench.report import fmt

    table = page[page.index("id=changes") : page.index("</table>", page.index("id=changes"))]
    nb = table[table.index("null_bias_pct") :].split("</tr>")[0]
    for v in (found["null_bias_pct"]["value"], left["null_bias_pct"]["value"], change):
        assert fmt(v) in nb
    assert fmt(found["null_bias_pct"]["uncertainty"]) in nb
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
