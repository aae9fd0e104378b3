"""Traceable transducers: a calibration's id, laboratory, dates and uncertainty in a recipe
(or rig file) reach the certificate; a transducer past its due date is refused before
anything moves (exit 2, naming the channel and the calibration), unless overridden — which
the certificate states; one due within the last tenth of its interval is warned about."""

from __future__ import annotations

import datetime
import json

import pytest
from conftest import ROOT, bench

from core.sensors import Calibration

FLOW = (ROOT / "recipes" / "flow.yaml").read_text().replace("ramp_time_s: 20", "ramp_time_s: 4")


def recipe(tmp_path, calibration: str):
    """recipes/flow.yaml (a short ramp) with ``calibration`` on the p_a transducer."""
    text = FLOW.replace(
        "  tank_pressure_bar: 0\n",
        "  tank_pressure_bar: 0\n  sensors:\n    p_a:\n      accuracy: {pct_fs: 0.1}\n"
        f"      calibration: {calibration}\n",
    )
    path = tmp_path / "flow-cal.yaml"
    path.write_text(text)
    return path


def test_the_status_of_a_calibration_on_a_date():
    cal = Calibration.from_dict({"id": "X", "date": "2025-01-01", "due": "2026-01-01"})
    assert cal.status(datetime.date(2025, 6, 1)) == "valid"
    assert cal.status(datetime.date(2025, 12, 1)) == "due soon"  # 31 of 365 days left
    assert cal.status(datetime.date(2026, 1, 1)) == "due soon"  # the due date itself
    assert cal.status(datetime.date(2026, 1, 2)) == "expired"
    assert Calibration.from_dict({"id": "X", "date": "2025-01-01"}).status(
        datetime.date(2099, 1, 1)
    ) == ("valid")  # no due date stated: nothing to refuse


def test_an_expired_calibration_is_refused_before_anything_moves(tmp_path):
    path = recipe(tmp_path, "{id: PT-0412, date: 2024-01-10, due: 2025-01-10, lab: Acme}")
    r = bench("run", path, "--no-ui", "--json", "--out", tmp_path / "runs")
    assert r.returncode == 2, r.stdout + r.stderr
    doc = json.loads(r.stdout)
    assert doc["status"] == "invalid"
    (problem,) = doc["problems"]
    assert problem["key"] == "rig.sensors.p_a.calibration.due"
    assert "p_a" in problem["message"] and "PT-0412" in problem["message"]
    assert "--allow-expired-calibration" in problem["message"]
    assert not list((tmp_path / "runs").glob("*/run.json"))  # no run was made


def test_the_override_runs_and_the_certificate_states_it(tmp_path):
    path = recipe(
        tmp_path,
        "{id: PT-0412, date: 2024-01-10, due: 2025-01-10, lab: Acme Kalibrier, uncertainty: 0.05}",
    )
    out = tmp_path / "runs"
    r = bench(*("run", path, "--no-ui", "--json", "--out", out, "--allow-expired-calibration"))
    assert r.returncode == 0, r.stdout + r.stderr
    run = out / json.loads(r.stdout)["run_id"]
    meta = json.loads((run / "run.json").read_text())
    overridden = meta["calibration_check"]["overridden"]
    assert overridden == [{"channel": "p_a", "id": "PT-0412", "due": "2025-01-10"}]
    cert = meta["transducers"]["p_a"]["certificate"]
    assert cert == {
        "id": "PT-0412",
        "date": "2024-01-10",
        "due": "2025-01-10",
        "lab": "Acme Kalibrier",
        "uncertainty": "0.05",
    }
    page = (run / "report.html").read_text()
    assert "Acme Kalibrier" in page and "2025-01-10" in page
    assert "PT-0412 expired on 2025-01-10" in page and "--allow-expired-calibration" in page


def test_a_calibration_due_soon_is_warned_about_and_recorded(tmp_path):
    today = datetime.date.today()
    date, due = today - datetime.timedelta(days=355), today + datetime.timedelta(days=10)
    path = recipe(tmp_path, f"{{id: PT-7, date: {date}, due: {due}}}")
    out = tmp_path / "runs"
    r = bench("run", path, "--no-ui", "--json", "--out", out)
    assert r.returncode == 0, r.stdout + r.stderr
    assert f"p_a: calibration PT-7 is due on {due}" in r.stderr
    meta = json.loads((out / json.loads(r.stdout)["run_id"] / "run.json").read_text())
    assert meta["calibration_check"]["due_soon"][0]["id"] == "PT-7"


@pytest.mark.parametrize(
    ("calibration", "key", "words"),
    [
        ("{id: X, date: 2025-01-01, due: 2024-01-01}", "due", "not after"),
        ("{id: X, date: 2025-01-01, due: soon}", "due", "not a date"),
        ("{id: X, date: 2025-01-01, lab: ''}", "lab", "empty"),
        ("{id: X, date: 2025-01-01, labs: Acme}", "labs", "unknown key"),
        (f"{{id: {'X' * 300}, date: 2025-01-01}}", "id", "at most 200"),
    ],
)
def test_a_bad_calibration_names_its_file_line_and_key(tmp_path, calibration, key, words):
    path = recipe(tmp_path, calibration)
    r = bench("validate", path, "--json")
    assert r.returncode == 2, r.stdout + r.stderr
    (problem,) = json.loads(r.stdout)["problems"]
    assert problem["key"] == f"rig.sensors.p_a.calibration.{key}"
    assert problem["line"] == 13 and words in problem["message"]
