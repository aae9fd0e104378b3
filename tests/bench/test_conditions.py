"""Conditions per result (ISO/IEC 17025 §7.8.3.1 a): each step states the supply, return
pressure and oil temperature its transducers measured — mean, range, spread, beside the
setpoint — in results.json, and the certificate states the ones common to every result in
its header and the rest per result."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
from conftest import ROOT, bench

from bench.conditions import Condition, common, measured
from devices.base import Recording


def _recording(**channels) -> Recording:
    n = len(next(iter(channels.values())))
    data = {k: np.asarray(v, float) for k, v in channels.items()}
    return Recording(np.arange(n) * 1e-3, data, 1000.0, 0.0)


def test_measured_conditions_are_the_samples_statistics():
    a = _recording(p_p=[99.0, 101.0, np.nan], oil_temp=[40.0, 40.2, 40.4])
    b = _recording(p_p=[100.0, 100.0, 100.0], oil_temp=[40.0, 40.0, 40.0])
    c = measured([a, b], {"supply_pressure_bar": 100.0})
    supply = c["supply_pressure_bar"]
    values = [99.0, 101.0, 100.0, 100.0, 100.0]  # the NaN is a sample not taken
    assert supply.mean == pytest.approx(np.mean(values)) and supply.samples == 5
    assert (supply.low, supply.high) == (99.0, 101.0)
    assert supply.sd == pytest.approx(np.std(values, ddof=1))
    assert supply.setpoint == 100.0 and supply.unit == "bar"
    assert c["oil_temp_c"].setpoint is None  # none was asked
    assert "tank_pressure_bar" not in c  # not sampled: not stated
    assert Condition.from_dict(supply.as_dict()) == supply
    assert Condition.from_dict({"mean": "x"}) is None  # a damaged record's entry


def test_the_header_states_only_conditions_common_to_every_result():
    at = {bar: Condition(bar, bar - 0.2, bar + 0.2, 0.05, 100, "bar") for bar in (70.0, 100.0)}
    assert common([{"p": at[70.0]}, {"p": at[70.0]}], "p") == "70.0 bar (69.8 … 70.2)"
    assert common([{"p": at[70.0]}, {"p": at[100.0]}], "p") is None
    assert common([{}, {}], "p") is None


def test_a_run_at_two_supplies_states_each_results_conditions(tmp_path):
    recipe = tmp_path / "two.yaml"
    recipe.write_text(
        "recipe: 1\nname: two supplies\nvalve: example-servo-40\n"
        "rig: {supply_pressure_bar: 70}\nsteps:\n"
        "  - {procedure: flow, amplitude_pct: 100, ramp_time_s: 4}\n"
        "  - {procedure: pressure, supply_pressure_bar: 100, amplitude_pct: 10, ramp_time_s: 4,"
        " limits: {pressure_sum_null_pct: {min: 90, max: 110}}}\n"
    )
    site = tmp_path / "site.yaml"
    site.write_text(
        "site: 1\nlaboratory: {name: Prüflabor Nord, address: Kiel}\n"
        "authorised_by: {name: A. Lovelace, function: Head of laboratory}\n"
    )
    out = tmp_path / "runs"
    env = {**os.environ, "VALVEBENCH_SITE": str(site)}
    r = bench(
        *("run", recipe, "--no-ui", "--json", "--out", out, "--customer", "Fluidtech AG"),
        *("--received", "2026-12-18"),
        env=env,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    doc = json.loads(r.stdout)
    flow, pressure = (p["conditions"] for p in doc["procedures"])
    # the twin's rig holds its setpoints within its transducers' noise (0.05 bar rms)
    assert flow["supply_pressure_bar"]["mean"] == pytest.approx(70.0, abs=0.1)
    assert pressure["supply_pressure_bar"]["mean"] == pytest.approx(100.0, abs=0.1)
    assert pressure["supply_pressure_bar"]["setpoint"] == 100.0
    assert pressure["oil_temp_c"]["mean"] == pytest.approx(40.0, abs=0.1)
    page = (out / doc["run_id"] / "report.html").read_text()
    assert "per result: see Checks" in page  # supply: no one value for all
    assert "2. pressure — measured at supply 100.0 bar" in page
    assert "Prüflabor Nord, Kiel" in page and "Fluidtech AG" in page and "2026-12-18" in page
    assert "Authorised by A. Lovelace, Head of laboratory" in page
    assert "ISO 10770-1:2009, clause 8" in page and "clause 7" not in page  # no electrical test
    assert "Ambient temperature</td><td>not stated" in page


def test_a_bad_site_file_and_a_bad_received_date_are_refused(tmp_path):
    site = tmp_path / "site.yaml"
    site.write_text("site: 1\nlaboratory: {nme: X}\n")
    env = {**os.environ, "VALVEBENCH_SITE": str(site)}
    r = bench(
        "run", ROOT / "recipes" / "flow.yaml", "--no-ui", "--json", "--out", tmp_path, env=env
    )
    assert r.returncode == 2
    problem = json.loads(r.stdout)["problems"][0]
    assert problem["key"] == "laboratory.nme" and problem["line"] == 2
    r = bench("run", "recipes/flow.yaml", "--no-ui", "--json", "--received", "18.12.2026")
    assert r.returncode == 2 and "--received" in json.loads(r.stdout)["reason"]
