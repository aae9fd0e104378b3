"""``bench uncertainty validate``: a short twin run's GUM uncertainties against the
adaptive Monte Carlo of JCGM 101 (§7.9, §8), with ``--max-trials`` to keep it short."""

from __future__ import annotations

import json

from conftest import bench

from procedures.montecarlo import tolerance

STATIC = ("rated_flow_pos_lpm", "hysteresis_pct", "null_bias_pct")


def test_tolerance_from_the_significant_digits_of_u():
    """JCGM 101 §7.9.2: u = 0.158 with one digit is 2·10⁻¹, δ = 0.05; with two 0.16, 0.005."""
    assert tolerance(0.158, 1) == 0.05
    assert tolerance(0.158, 2) == 0.005


def test_validate_a_short_flow_run(tmp_path):
    """The Monte Carlo reproduces the GUM's standard uncertainty of the static flow results
    to within a third (the GUM's linearisation and k against the Monte Carlo's
    distribution), and states per JCGM 101 §8 whether each GUM interval is validated at
    its tolerance δ — whichever the verdict, with the numbers that give it."""
    runs = tmp_path / "runs"
    r = bench("run", "tests/data/hil_flow.yaml", "--json", "--out", runs)
    assert r.returncode == 0, r.stderr[-2000:]
    run_id = json.loads(r.stdout)["run_id"]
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
