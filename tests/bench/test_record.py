"""The run record (bench/record): one reader for every command, one behaviour for a
damaged record (exit 2 naming the file), runs found by id, start or folder; and what a
user met on the way: a fit of a user's own valve file, an export to a .csv file, a
history that fits 80 columns, a recipe without limits that says it only characterised."""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import pytest
from conftest import ROOT, bench

from bench.limits import decimals
from bench.outcome import Outcome
from bench.record import RecordError, RunRecord, find_run
from procedures import PROCEDURES

# one worker builds this module's shared runs once (pyproject: --dist loadgroup)
pytestmark = pytest.mark.xdist_group("record")


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A flow run and a step run of a user's own valve file (not in the catalogue): an
    example servovalve relabelled and re-rated to 45 l/min."""
    tmp = tmp_path_factory.mktemp("record")
    text = (ROOT / "recipes" / "valves" / "example-servo-40.yaml").read_text()
    own = tmp / "valves" / "my-servo.yaml"
    own.parent.mkdir()
    own.write_text(
        text.replace("id: example-servo-40", "id: my-servo").replace(
            "rated_flow_lpm: 40", "rated_flow_lpm: 45"
        )
    )
    recipe = tmp / "mine.yaml"
    recipe.write_text(
        "recipe: 1\nname: my valve\nvalve: valves/my-servo.yaml\nrig: {supply_pressure_bar: 70}\n"
        "steps:\n"
        "  - procedure: flow\n    ramp_time_s: 8\n"
        "    limits: {hysteresis_pct: {max: 1.0}}\n"
        "  - procedure: step\n    amplitudes_pct: [25, 100]\n"
    )
    out = tmp / "runs"
    r = bench("run", recipe, "--out", out, "--json", "--serial", "SN-77")
    assert r.returncode == 0, r.stderr[-2000:]
    doc = json.loads(r.stdout)
    shutil.rmtree(own.parent)  # the valve file is gone: the record must hold it
    return out, doc


def copy_of(run, tmp_path) -> Path:
    _, doc = run
    target = tmp_path / "runs" / doc["run_id"]
    shutil.copytree(doc["record_dir"], target)
    return target


def test_the_record_reads_typed_and_finds_runs_by_id_start_and_folder(run):
    out, doc = run
    rec = find_run(out, doc["run_id"])
    assert isinstance(rec, RunRecord) and rec.status is Outcome.PASSED and rec.completed
    assert rec.valve == "my-servo" and rec.serial == "SN-77" and rec.is_twin
    assert [s.procedure for s in rec.steps] == ["flow", "step"]
    flow = rec.step("flow")
    assert flow.supply_pressure_bar == 70 and flow.params["ramp_time_s"] == 8
    assert flow.checks[0].name == "hysteresis_pct" and flow.checks[0].passed
    assert find_run(out, doc["run_id"][:15]).run_id == doc["run_id"]  # its start
    assert find_run(out, doc["record_dir"]).path == Path(doc["record_dir"])
    with pytest.raises(RecordError, match="no run 'nope'"):
        find_run(out, "nope")
    assert [a.procedure for a in rec.acquisitions()][:1] == ["flow"]
    assert rec.valve_file().id == "my-servo"  # the copy in the record


def test_a_fit_uses_the_valve_as_run_from_the_record(run, tmp_path):
    """Found with hidden data: a run of a valve file outside recipes/valves could not be
    fitted ("no catalogue file"). The record's copy is the valve."""
    _, doc = run
    target = tmp_path / "fitted.yaml"
    r = bench("twin", "fit", doc["record_dir"], "-o", target, "--json")
    assert r.returncode == 0, r.stderr[-2000:]
    fit = json.loads(r.stdout)
    assert fit["valve"] == "my-servo"
    # the measured rated flow is the re-rated valve's (45 l/min), not the catalogue's 40;
    # the flow evaluation's own scatter is far below 1 %
    assert fit["parameters"]["rated_flow_lpm"] == pytest.approx(45, rel=0.01)


@pytest.mark.parametrize("damage", ["truncated", "not an object", "unknown status"])
@pytest.mark.parametrize("command", ["show", "report", "export", "fit"])
def test_a_damaged_results_file_is_exit_2_naming_it(run, tmp_path, damage, command):
    d = copy_of(run, tmp_path)
    res = d / "results.json"
    text = res.read_text()
    res.write_text(
        {
            "truncated": text[: len(text) // 2],
            "not an object": "[1, 2]",
            "unknown status": text.replace('"status": "passed"', '"status": "great"', 1),
        }[damage]
    )
    args = {
        "show": ("show", d, "--json"),
        "report": ("report", d, "--json"),
        "export": ("export", d, "-o", tmp_path / "x.csv", "--json"),
        "fit": ("twin", "fit", d, "-o", tmp_path / "v.yaml", "--json"),
    }[command]
    r = bench(*args)
    assert r.returncode == 2, (r.stdout, r.stderr)
    err = json.loads(r.stdout)
    assert err["status"] == "invalid" and "results.json" in err["reason"], err
    assert "Traceback" not in r.stderr


def test_a_record_without_results_is_interrupted_once_its_process_is_gone(run, tmp_path):
    d = copy_of(run, tmp_path)
    (d / "results.json").unlink()
    meta = json.loads((d / "run.json").read_text())
    meta["pid"] = 2**22 + 12345  # no such process on this host
    (d / "run.json").write_text(json.dumps(meta))
    rec = RunRecord.open(d)
    assert rec.status is Outcome.INTERRUPTED and not rec.completed and rec.steps == []
    r = bench("twin", "fit", d, "--json")
    assert r.returncode == 2 and "ended interrupted" in json.loads(r.stdout)["reason"]
    (d / "run.json").unlink()
    with pytest.raises(RecordError, match=r"run\.json is missing"):
        RunRecord.open(d)


def test_export_to_a_csv_file_writes_that_file_and_the_curves_beside_it(run, tmp_path):
    _, doc = run
    target = tmp_path / "qa" / "checks.csv"
    r = bench("export", doc["record_dir"], "--format", "csv", "-o", target, "--json")
    assert r.returncode == 0, r.stderr
    assert target.is_file()
    rows = list(csv.DictReader(target.open()))
    assert [x["characteristic"] for x in rows] == ["hysteresis_pct"]
    curves = sorted((tmp_path / "qa" / "checks-curves" / doc["run_id"]).glob("*.csv"))
    assert curves and curves[0].name.startswith("01-flow")
    other = tmp_path / "elsewhere"
    r = bench("export", doc["record_dir"], "-o", tmp_path / "c2.csv", "--curves", other)
    assert r.returncode == 0 and (other / doc["run_id"]).is_dir()


def test_history_fits_80_columns_without_wrapping_run_ids(run):
    from rich.console import Console

    from bench.cli.records import history_table, index_rows

    out, doc = run
    console = Console(width=80, record=True)
    console.print(history_table(index_rows(out), "Runs", 80))
    lines = console.export_text().splitlines()
    assert all(len(x) <= 80 for x in lines)
    assert any(doc["run_id"] in x for x in lines)  # whole, on one line


def test_a_recipe_without_limits_says_it_only_characterised(tmp_path):
    recipe = tmp_path / "r.yaml"
    recipe.write_text(
        "recipe: 1\nname: just measure\nvalve: example-servo-40\n"
        "steps:\n  - procedure: pressure\n    ramp_time_s: 4\n"
    )
    r = bench("run", recipe, "--out", tmp_path / "runs", "--no-ui")
    assert r.returncode == 0, r.stderr
    assert "CHARACTERISED" in r.stdout and "PASSED" not in r.stdout
    (d,) = (tmp_path / "runs").glob("2*")
    html = (d / "report.html").read_text()
    assert "CHARACTERISED" in html and "PASSED" not in html
    r = bench("run", recipe, "--out", tmp_path / "runs", "--json")
    doc = json.loads(r.stdout)
    assert doc["status"] == "passed" and doc["verdict"] == "characterised"


def test_the_console_states_checks_as_the_report_does(run):
    from rich.console import Console

    from bench.console import checks_table

    _, doc = run
    console = Console(width=120, record=True)
    console.print(checks_table(doc))
    text = console.export_text()
    assert "Hysteresis" in text and "%" in text  # readable name and unit
    value = doc["procedures"][0]["checks"][0]["value"]
    resolution = PROCEDURES["flow"].describe("hysteresis_pct").resolution
    assert f"{value:.{decimals(resolution)}f}" in text and repr(value) not in text


def test_plan_problems_name_the_steps_line(tmp_path):
    recipe = tmp_path / "r.yaml"
    recipe.write_text(
        "recipe: 1\nname: long\nvalve: example-servo-40\nsteps:\n"
        "  - procedure: pressure\n    ramp_time_s: 4\n"
        "  - procedure: flow\n    ramp_time_s: 100000\n"
    )
    r = bench("validate", recipe, "--json")
    assert r.returncode == 2
    problems = json.loads(r.stdout)["problems"]
    assert problems and all(p["key"] == "steps[1]" and p["line"] == 7 for p in problems)
