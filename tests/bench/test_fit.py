"""The twin of one valve: runs of twins whose parameters are known (worn, mis-adjusted,
two kinds, noise on) → `bench twin fit` → parameters within the stated accuracy; the
fitted file used like any valve; compare within the instrument accuracy; a static-only
run says what it kept; bad runs get clear errors."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml
from conftest import ROOT, bench

from twin.catalogue import from_catalogue
from twin.valvefile import load_valve

#: one worker builds the fitted servovalve (servo_fit, a module fixture of about a
#: minute) once; spread over two workers, each built it
pytestmark = pytest.mark.xdist_group("fit")

#: away from example-servo-40's catalogue twin in every fitted parameter
WORN_SERVO = yaml.safe_load((ROOT / "tests" / "data" / "worn_servo.yaml").read_text())
PROP_RECIPE = """\
recipe: 1
name: prop valve for the fit
valve: example-prop-24
rig: {supply_pressure_bar: 70}
steps:
  - procedure: flow
  - procedure: leakage
  - procedure: step
    amplitudes_pct: [25, 100]
  - procedure: frequency
    amplitudes_pct: [5, 90]
"""
MISADJUSTED_PROP = {
    "natural_frequency_hz": 40.0,
    "damping": 0.9,
    "stroke_time_ms": 30.0,
    "hysteresis_pct": 0.5,
    "null_bias_pct": -0.4,
    "overlap_pct": 3.0,
    "leakage_lpm": 0.3,
    "rated_flow_lpm": 25.0,
}


def run_twin(recipe: Path, out: Path, serial: str, params: dict) -> str:
    sets = [a for k, v in params.items() for a in ("--twin-set", f"{k}={v}")]
    r = bench("run", str(recipe), "--json", "--out", str(out), "--serial", serial, *sets)
    assert r.returncode in (0, 1), r.stderr[-2000:]
    return json.loads(r.stdout)["run_id"]


def fit(out: Path, *run_ids: str, target: Path) -> dict:
    r = bench("twin", "fit", *run_ids, "--out", str(out), "-o", str(target), "--json", timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads(r.stdout)


@pytest.fixture(scope="module")
def servo_fit(tmp_path_factory):
    out = tmp_path_factory.mktemp("fit")
    rid = run_twin(ROOT / "recipes" / "acceptance.yaml", out, "SN-4711", WORN_SERVO)
    return out, rid, fit(out, rid, target=out / "sn-4711.yaml")


def accurate(got: dict, true: dict) -> None:
    """The issue's accuracy: f_n 2 %, ξ 0.03, stroke time 3 %, hysteresis 0.05 %
    absolute, null bias 0.03 %, lap 0.2 %, rated flow 0.5 %, leakage 5 %."""
    p = got["parameters"]
    assert p["natural_frequency_hz"] == pytest.approx(true["natural_frequency_hz"], rel=0.02)
    assert p["damping"] == pytest.approx(true["damping"], abs=0.03)
    assert p["stroke_time_ms"] == pytest.approx(true["stroke_time_ms"], rel=0.03)
    assert p["hysteresis_pct"] == pytest.approx(true["hysteresis_pct"], abs=0.05)
    assert p["null_bias_pct"] == pytest.approx(true["null_bias_pct"], abs=0.03)
    for edge in ("pa", "at", "pb", "bt"):
        assert p[f"overlap_{edge}_pct"] == pytest.approx(true["overlap_pct"], abs=0.2)
    assert p["rated_flow_lpm"] == pytest.approx(true["rated_flow_lpm"], rel=0.005)
    assert p["leakage_lpm"] == pytest.approx(true["leakage_lpm"], rel=0.05)


@pytest.mark.slow
def test_a_worn_servovalve_is_fitted_within_the_stated_accuracy(servo_fit):
    _, rid, doc = servo_fit
    accurate(doc, WORN_SERVO)
    assert doc["parameters"]["pilot_flow_lpm"] == pytest.approx(0.3, abs=0.03)
    for k in ("natural_frequency_hz", "damping", "stroke_time_ms", "hysteresis_pct"):
        assert 0 < doc["uncertainty"][k] < 0.05 * abs(doc["parameters"][k])  # stated, small
    assert doc["runs"] == [rid] and doc["serial"] == "SN-4711"
    assert any("bode" in k for k in doc["residuals"]) and any("step" in k for k in doc["residuals"])
    assert "natural_frequency_hz" not in doc["kept_from_catalogue"]


@pytest.mark.slow
def test_the_fitted_valve_file_is_a_valve_file(servo_fit):
    out, rid, doc = servo_fit
    vf = load_valve(Path(doc["valve_file"]))
    assert vf.source == f"fitted from run {rid} (serial SN-4711)"
    assert vf.step_figures and vf.bode_figures  # the figures it measured
    assert vf.fit["parameters"]["damping"]["uncertainty"] > 0
    params = from_catalogue(vf)  # the twin block takes precedence over the figures
    assert params.natural_frequency_hz == pytest.approx(doc["parameters"]["natural_frequency_hz"])
    r = bench("run", "recipes/flow.yaml", "--valve", doc["valve_file"], "--out", str(out), "--json")
    assert r.returncode in (0, 1), r.stderr
    assert json.loads(r.stdout)["status"] in ("passed", "failed")


@pytest.mark.slow
def test_compare_reproduces_every_characteristic_within_the_instrument_accuracy(servo_fit):
    out, rid, doc = servo_fit
    r = bench("twin", "compare", rid, "--valve", doc["valve_file"], "--out", str(out), "--json")
    assert r.returncode == 0, r.stderr[-2000:]
    cmp = json.loads(r.stdout)
    judged = [row for row in cmp["rows"] if row["within"] is not None]
    assert len(judged) >= 25
    assert [row["characteristic"] for row in judged if not row["within"]] == []
    assert Path(cmp["page"]).exists() and "<svg" in Path(cmp["page"]).read_text()


@pytest.mark.slow
def test_a_mis_adjusted_lapped_proportional_valve(tmp_path):
    recipe = tmp_path / "prop.yaml"
    recipe.write_text(PROP_RECIPE)
    rid = run_twin(recipe, tmp_path, "P-7", MISADJUSTED_PROP)
    doc = fit(tmp_path, rid, target=tmp_path / "p-7.yaml")
    accurate(doc, MISADJUSTED_PROP)
    assert doc["parameters"]["pilot_flow_lpm"] == 0.0  # direct-operated: no pilot stage
    assert "threshold_pct" in doc["kept_from_catalogue"]  # no threshold test in the run


def test_a_static_run_fits_the_static_parameters_and_says_what_it_kept(tmp_path):
    rid = run_twin(ROOT / "recipes" / "flow.yaml", tmp_path, "S-1", {"hysteresis_pct": 0.7})
    doc = fit(tmp_path, rid, target=tmp_path / "s-1.yaml")
    assert doc["parameters"]["hysteresis_pct"] == pytest.approx(0.7, abs=0.05)
    kept = set(doc["kept_from_catalogue"])
    assert {"natural_frequency_hz", "damping", "stroke_time_ms", "leakage_lpm"} <= kept
    catalogue = from_catalogue("example-servo-40")
    assert doc["parameters"]["natural_frequency_hz"] == catalogue.natural_frequency_hz


@pytest.mark.slow  # three runs of the twin: the full suite's
def test_bad_runs_get_clear_errors(tmp_path):
    faulted = tmp_path / "faulted.yaml"
    faulted.write_text(
        "recipe: 1\nname: f\nvalve: example-servo-40\n"
        "twin: {faults: [{kind: supply_loss, at_s: 2}]}\nsteps: [{procedure: flow}]\n"
    )
    r = bench("run", str(faulted), "--out", str(tmp_path), "--json")
    rid = json.loads(r.stdout)["run_id"]
    r = bench("twin", "fit", rid, "--out", str(tmp_path), "--json")
    assert r.returncode == 2 and "only a completed run" in json.loads(r.stdout)["reason"]
    other = run_twin(ROOT / "recipes" / "flow.yaml", tmp_path, "S-1", {})
    prop = tmp_path / "prop.yaml"
    prop.write_text(PROP_RECIPE.replace("  - procedure: leakage\n", ""))
    third = run_twin(prop, tmp_path, "S-1", {})
    r = bench("twin", "fit", other, third, "--out", str(tmp_path), "--json")
    assert r.returncode == 2 and "different valves" in json.loads(r.stdout)["reason"]
    r = bench("twin", "fit", "nope", "--out", str(tmp_path), "--json")
    assert r.returncode == 2 and "no run 'nope'" in json.loads(r.stdout)["reason"]
