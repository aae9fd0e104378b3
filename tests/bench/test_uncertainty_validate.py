"""``bench uncertainty validate``: a short twin run's GUM uncertainties against the
adaptive Monte Carlo of JCGM 101 (§7.9, §8), with ``--max-trials`` to keep it short."""

from __future__ import annotations

import json

import pytest
from conftest import bench

from procedures.montecarlo import tolerance

STATIC = ("rated_flow_pos_lpm", "hysteresis_pct", "null_bias_pct")


def test_tolerance_from_the_significant_digits_of_u():
    """JCGM 101 §7.9.2: u = 0.158 with one digit is 2·10⁻¹, δ = 0.05; with two 0.16, 0.005."""
    assert tolerance(0.158, 1) == 0.05
    assert tolerance(0.158, 2) == 0.005


#: one worker makes the short flow run (flow_run) once; spread over two workers, each made it
pytestmark = pytest.mark.xdist_group("uncertainty_validate")


@pytest.fixture(scope="module")
def flow_run(tmp_path_factory):
    """A short flow run on the twin: its runs folder and run id."""
    runs = tmp_path_factory.mktemp("validate") / "runs"
    r = bench("run", "tests/data/hil_flow.yaml", "--json", "--out", runs)
    assert r.returncode == 0, r.stderr[-2000:]
    return runs, json.loads(r.stdout)["run_id"]


def test_validate_a_short_flow_run(flow_run):
    """The Monte Carlo reproduces the GUM's standard uncertainty of the static flow results
    to within a third (the GUM's linearisation and k against the Monte Carlo's
    distribution), and states per JCGM 101 §8 whether each GUM interval is validated at
    its tolerance δ — whichever the verdict, with the numbers that give it."""
    runs, run_id = flow_run
    r = bench("uncertainty", "validate", run_id, "--json", "--out", runs, "--max-trials", "2000")
    assert r.returncode == 0, r.stderr[-2000:]
    doc = json.loads(r.stdout)
    assert doc["trials"] == 2000
    got = {x["characteristic"]: x for x in doc["results"]}
    assert set(STATIC) <= set(got)
    for name in STATIC:
        x = got[name]
        assert x["procedure"] == "flow" and isinstance(x["validated"], bool)
        assert x["mc_low"] < x["value"] < x["mc_high"]
        gum_u = x["gum_U"] / x["gum_k"]
        assert abs(x["mc_u"] - gum_u) < gum_u / 3, x
        d_low = abs(x["value"] - x["gum_U"] - x["mc_low"])
        assert x["d_low"] == d_low
        assert x["validated"] == (x["d_low"] <= x["delta"] and x["d_high"] <= x["delta"])


def test_a_recording_read_back_evaluates_to_the_run_s_own_values(flow_run):
    """``Acquisition.recording()`` / ``RunRecord.recordings()``: each acquisition of a flow
    step as a Recording — every column of its file unchanged (float64), the rate, circuit,
    supply and waveform the plan ran it with, the run's device description — evaluates
    to the values the run recorded: exactly (the same samples, the same evaluation),
    except a value the run corrected for its noise's bias, which is the recorded one less
    the correction its note states (printed to 4 significant digits)."""
    import re

    import numpy as np

    from bench.recipe import load_recipe
    from bench.record import RunRecord
    from procedures import PROCEDURES

    runs, run_id = flow_run
    record = RunRecord.open(runs / run_id)
    recipe = load_recipe(record.path / "recipe.yaml", str(record.valve_path))
    (step,) = [s for s in record.steps if s.procedure == "flow"]
    plan = recipe.plans()[step.index]
    acqs = list(record.acquisitions(step.index))
    recs = record.recordings(step.index)
    assert len(acqs) == len(recs) == len(plan.actions)
    for a, rec, action in zip(acqs, recs, plan.actions, strict=True):
        cols, units, _ = a.read()
        assert np.array_equal(rec.t, cols["t"]) and rec.t.dtype == np.float64
        assert set(rec.data) == set(cols) - {"t"} and rec.units == units
        assert all(np.array_equal(rec.data[k], cols[k], equal_nan=True) for k in rec.data)
        assert rec.sample_rate_hz == action.sample_rate_hz and rec.complete
        assert rec.circuit == str(action.circuit)
        assert rec.supply_pressure_bar == action.supply_pressure_bar
        assert rec.waveform == json.loads(json.dumps(action.waveform.describe()))
        assert rec.device == record.meta["device"] and "meter_lag_ms" in rec.device["rig"]
    res = PROCEDURES["flow"].evaluate(recs, plan, recipe.info)
    recorded = {k: step.value(k) for k in step.characteristics if step.value(k) is not None}
    assert set(STATIC) <= set(recorded)
    corrected = 0
    for name, value in recorded.items():
        m = re.search(r"corrected by ([-+][0-9.e+-]+)", step.notes.get(name, ""))
        if m is None:
            assert res.characteristics[name] == value, name
            continue
        corrected += 1
        correction = float(m.group(1))
        # half a unit of the printed correction's 4th significant digit
        tol = 5e-4 * abs(correction)
        assert abs(res.characteristics[name] - (value - correction)) <= tol, name
    assert corrected < len(recorded)  # most values are the run's own, unchanged
