"""bench/limits: decision rules with known answers (ILAC-G8 simple and guarded
acceptance), a recipe's and a limit's own rule, and a guarded run end to end."""

from __future__ import annotations

import json

import pytest
from conftest import bench

from bench.limits import (
    CONDITIONAL_FAIL,
    CONDITIONAL_PASS,
    FAIL,
    PASS,
    UNDETERMINED,
    Check,
    Limit,
    value_with_u,
)
from bench.recipe import load_recipe
from core.yamlspec import SpecError

GUARDED = Limit(0.0, 1.0, rule="guarded")


@pytest.mark.parametrize(
    "value, u, decision",
    [
        (0.5, 0.1, PASS),  # the whole interval inside
        (0.95, 0.1, CONDITIONAL_PASS),  # inside, the interval crosses the upper limit
        (1.05, 0.1, CONDITIONAL_FAIL),  # outside, the interval crosses back in
        (1.2, 0.1, FAIL),  # the whole interval outside
        (-0.2, 0.1, FAIL),
        (0.05, 0.1, CONDITIONAL_PASS),
        (0.9, 0.1, PASS),  # touching the limit is inside
        (0.5, 0.6, CONDITIONAL_PASS),  # an interval wider than the limits
        (None, 0.1, FAIL),  # no value: nothing to accept
    ],
)
def test_guarded_decisions(value, u, decision):
    assert GUARDED.decide(value, u) == decision
    check = Check("x", value, GUARDED, uncertainty=u)
    assert check.decision == decision
    assert check.passed is (decision == PASS)  # a conditional pass is not a pass


@pytest.mark.parametrize("value, passed", [(0.95, True), (1.05, False), (None, False)])
def test_simple_decisions_ignore_the_uncertainty(value, passed):
    limit = Limit(0.0, 1.0)
    assert limit.decide(value, 0.5) == (PASS if passed else FAIL)
    d = Check("x", value, limit, uncertainty=0.5).as_dict()
    assert d["passed"] is passed and d["rule"] == "simple" and d["uncertainty"] == 0.5


def test_one_sided_and_nominal_limits_under_the_guarded_rule():
    upper = Limit(None, 0.5, rule="guarded")
    assert upper.decide(0.3, 0.1) == PASS and upper.decide(0.45, 0.1) == CONDITIONAL_PASS
    assert upper.decide(0.7, 0.1) == FAIL
    nominal = Limit.nominal_with(40.0, tolerance_pct=10).with_rule("guarded")
    assert nominal.decide(40.0, 1.0) == PASS and nominal.decide(43.5, 1.0) == CONDITIONAL_PASS
    # without an uncertainty a guarded rule cannot decide: undetermined, not a pass
    assert upper.decide(0.45, None) == UNDETERMINED
    assert not Check("x", 0.45, upper).passed
    assert Limit(None, 0.5, rule="guarded_binary").decide(0.3, None) == UNDETERMINED


@pytest.mark.parametrize(
    "value, u, decision",
    [
        (0.5, 0.1, PASS),  # within the limits shrunk by U
        (0.95, 0.1, FAIL),  # inside, but within U of a limit: rejected
        (1.05, 0.1, FAIL),
        (0.9, 0.1, PASS),
        (None, 0.1, FAIL),
    ],
)
def test_binary_guarded_acceptance(value, u, decision):
    """ILAC G8 §4.2.2, w = U: accept only within the limits shrunk by U, else reject."""
    limit = Limit(0.0, 1.0, rule="guarded_binary")
    assert limit.decide(value, u) == decision
    assert Check("x", value, limit, uncertainty=u).passed is (decision == PASS)


def test_a_result_stated_as_an_interval_is_judged_by_its_interval():
    """A bound (a threshold censored at the first increment, [0, 0.0025]) under the
    guarded rules: the interval in place of value ± U; simple acceptance: the value."""
    upper = Limit(None, 0.3, rule="guarded")
    assert upper.decide(0.0025, None, (0.0, 0.0025)) == PASS
    assert upper.decide(0.25, None, (0.2, 0.35)) == CONDITIONAL_PASS
    assert upper.decide(0.4, None, (0.35, 0.45)) == FAIL
    binary = Limit(None, 0.3, rule="guarded_binary")
    assert binary.decide(0.25, None, (0.2, 0.35)) == FAIL
    d = Check("t", 0.0025, upper, interval=(0.0, 0.0025)).as_dict()
    assert d["uncertainty_interval"] == [0.0, 0.0025] and d["decision"] == PASS
    assert value_with_u(0.0025, None, 0.01, interval=(0.0, 0.0025)) == "≤ 0.0025"
    assert value_with_u(0.1, None, 0.01, interval=(0.095, 0.11)) == "[0.095, 0.110]"
    assert value_with_u(6.9259, 0.0058, 0.01, k=2.2) == "6.9259 ± 0.0058 (k = 2.20)"


def test_value_with_u_shows_u_to_two_significant_digits():
    assert value_with_u(39.9546, 0.3007, 0.01) == "39.95 ± 0.30"
    assert value_with_u(0.2232, 0.0352, 0.001) == "0.223 ± 0.035"
    assert value_with_u(6.9259, 0.0031, 0.01) == "6.9259 ± 0.0031"
    assert value_with_u(None, 0.1, 0.01) == "—"
    assert value_with_u(1.5, None, 0.1) == "1.5"


RECIPE = """\
recipe: 1
name: rules
valve: example-servo-40
{top}steps:
  - procedure: flow
    ramp_time_s: 5
    limits:
      hysteresis_pct: {{max: 0.5{own}}}
      null_bias_pct: {{min: -1, max: 1}}
"""


def write(tmp_path, top="", own=""):
    p = tmp_path / "r.yaml"
    p.write_text(RECIPE.format(top=top, own=own))
    return p


def test_a_recipes_rule_and_a_limits_own(tmp_path):
    r = load_recipe(write(tmp_path))
    assert {lim.rule for lim in r.steps[0].limits.values()} == {"simple"}
    r = load_recipe(write(tmp_path, "decision_rule: guarded\n"))
    assert {lim.rule for lim in r.steps[0].limits.values()} == {"guarded"}
    r = load_recipe(write(tmp_path, "decision_rule: guarded\n", ", decision_rule: simple"))
    limits = r.steps[0].limits
    assert limits["hysteresis_pct"].rule == "simple" and limits["null_bias_pct"].rule == "guarded"


def test_an_unknown_rule_names_file_line_and_key(tmp_path):
    with pytest.raises(SpecError) as e:
        load_recipe(write(tmp_path, "decision_rule: strict\n"))
    assert "r.yaml:4: decision_rule: 'strict' is not one of simple, guarded" in str(e.value)
    with pytest.raises(SpecError) as e:
        load_recipe(write(tmp_path, "", ", decision_rule: lenient"))
    assert "steps[0].limits.hysteresis_pct.decision_rule" in str(e.value)


def test_a_guarded_run_with_a_value_near_its_limit_is_a_conditional_pass(tmp_path):
    """The twin's hysteresis (0.2 % set, noise on) reads 0.187 ± 0.023 on this seeded run
    (corrected for the noise bias of a maximum and for the DAC's half-sample delay): a
    limit at the twin's true hysteresis, 0.20, lies inside the interval of a reading whose
    U covers the truth (the coverage campaign's claim) — here just above the reading: a
    pass under simple acceptance, a conditional pass under the guarded rule (G8's
    non-binary statement), which fails the run (exit 1) and says so on the certificate."""
    base = RECIPE.replace("hysteresis_pct: {{max: 0.5{own}}}", "hysteresis_pct: {{max: 0.20}}")
    for rule, code, decision in (("simple", 0, PASS), ("guarded", 1, CONDITIONAL_PASS)):
        p = tmp_path / f"{rule}.yaml"
        p.write_text(base.format(top=f"decision_rule: {rule}\n"))
        r = bench("run", p, "--json", "--out", tmp_path / "runs")
        assert r.returncode == code, r.stdout[-2000:] + r.stderr[-2000:]
        doc = json.loads(r.stdout)
        (check,) = [c for c in doc["procedures"][0]["checks"] if c["name"] == "hysteresis_pct"]
        assert check["value"] < 0.20 < check["value"] + check["uncertainty"], check
        assert check["decision"] == decision and check["rule"] == rule
        report = (tmp_path / "runs" / doc["run_id"] / "report.html").read_text()
        named = "simple acceptance (ILAC-G8" if rule == "simple" else "guard band w = U"
        assert named in report
        if rule == "guarded":
            assert "Conditional results</td><td>1 (not a pass" in report
            assert "CONDITIONAL PASS" in report
