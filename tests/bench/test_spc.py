"""``bench spc``: capability statistics across runs on the twin, checked against figures
computed here by hand (numpy) from the runs' own results.json."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT, bench, short_flow_recipe
from scipy.stats import chi2, norm

from bench.spc import capability

#: (serial, twin null bias %): SN-A fails first (1.2 > 1 %) and passes after a repair
RUNS = (("SN-A", 1.2), ("SN-A", 0.3), ("SN-B", 0.5), ("SN-C", 0.1), ("SN-D", -0.4))


#: one worker builds the five runs (runs, a module fixture of about 25 s) once; spread
#: over two workers, each built it
pytestmark = pytest.mark.xdist_group("spc")


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("spc")
    recipe, out = (
        short_flow_recipe(tmp, str(ROOT / "recipes/valves/example-servo-40.yaml")),
        tmp / "runs",
    )
    ids = []
    for serial, bias in RUNS:
        r = bench(
            "run", recipe, "--no-ui", "--json", "--out", out, "--serial", serial,
            "--twin-set", f"null_bias_pct={bias}",
        )  # fmt: skip
        assert r.returncode in (0, 1), r.stdout[-2000:] + r.stderr[-2000:]
        ids.append(json.loads(r.stdout)["run_id"])
    return out, ids


def checks_of(out: Path, run_id: str) -> dict:
    doc = json.loads((out / run_id / "results.json").read_text())
    return {c["name"]: c for p in doc["procedures"] for c in p["checks"]}


@pytest.mark.slow  # five runs of the twin: the full suite's
def test_spc_matches_figures_computed_by_hand(runs):
    out, ids = runs
    r = bench("spc", "null_bias_pct", "--out", out, "--json")
    assert r.returncode == 0, r.stdout + r.stderr
    got = json.loads(r.stdout)
    rows = [checks_of(out, i)["null_bias_pct"] for i in ids]
    x = np.array([c["value"] for c in rows])
    lsl, usl = rows[-1]["min"], rows[-1]["max"]
    n, xbar, s = len(x), x.mean(), x.std(ddof=1)
    cp = (usl - lsl) / (6 * s)
    cpk = min(usl - xbar, xbar - lsl) / (3 * s)
    assert got["n"] == n == len(RUNS)
    assert got["mean"] == pytest.approx(xbar, rel=1e-12)
    assert got["s"] == pytest.approx(s, rel=1e-12)
    assert (got["lsl"], got["usl"]) == (lsl, usl)
    assert got["cp"] == pytest.approx(cp, rel=1e-12)
    assert got["cpk"] == pytest.approx(cpk, rel=1e-12)
    lo, hi = chi2.ppf([0.025, 0.975], n - 1)
    assert got["cp_ci"] == pytest.approx(
        [cp * math.sqrt(lo / (n - 1)), cp * math.sqrt(hi / (n - 1))]
    )
    half = norm.ppf(0.975) * math.sqrt(1 / (9 * n) + cpk**2 / (2 * (n - 1)))
    assert got["cpk_ci"] == pytest.approx([cpk - half, cpk + half])
    mr = np.abs(np.diff(x)).mean()
    assert got["chart"]["ucl"] == pytest.approx(xbar + 2.66 * mr)
    assert got["chart"]["lcl"] == pytest.approx(xbar - 2.66 * mr)
    beyond = [i for i, v in enumerate(x) if v > xbar + 2.66 * mr or v < xbar - 2.66 * mr]
    assert [p["index"] for p in got["chart"]["rule1"]] == beyond
    # first pass: SN-A's first run failed (null bias 1.2 %), the other three passed
    assert got["first_pass_yield"]["serials"] == 4
    assert got["first_pass_yield"]["fpy"] == pytest.approx(3 / 4)
    failing = [(k, c) for i in ids for k, c in checks_of(out, i).items() if not c["passed"]]
    assert got["pareto"][0]["characteristic"] == "null_bias_pct"
    assert sum(p["failures"] for p in got["pareto"]) == len(failing)
    u = np.mean([c["uncertainty"] for c in rows])
    assert got["uncertainty"]["mean_u"] == pytest.approx(u)
    assert got["uncertainty"]["share"] == pytest.approx(u / (usl - lsl))
    text = bench("spc", "null_bias_pct", "--out", out)
    assert text.returncode == 0 and "Cpk" in text.stdout


@pytest.mark.slow  # five runs of the twin: the full suite's
def test_spc_filters_and_unknown_names(runs):
    out, _ = runs
    r = bench("spc", "null_bias_pct", "--out", out, "--serial", "SN-A", "--json")
    assert json.loads(r.stdout)["n"] == 2
    r = bench("spc", "null_bias_pc", "--out", out, "--json")
    assert r.returncode == 2 and "null_bias_pct" in json.loads(r.stdout)["reason"]


def test_a_large_uncertainty_gives_a_second_figure_without_it():
    rng = np.random.default_rng(1)
    x = rng.normal(0.2, 0.2, 30)
    rows = [
        {"run_id": f"r{i}", "value": float(v), "min": -1.0, "max": 1.0, "uncertainty": 0.3}
        for i, v in enumerate(x)
    ]
    got = capability("null_bias_pct", rows).as_dict()
    s, xbar = x.std(ddof=1), x.mean()
    s_corr = math.sqrt(max(0.0, s**2 - (0.3 / 2) ** 2))
    assert got["uncertainty"]["large"] and got["uncertainty"]["share"] == pytest.approx(0.15)
    assert got["uncertainty"]["s_corr"] == pytest.approx(s_corr)
    assert s_corr > 0
    assert got["uncertainty"]["cp_corr"] == pytest.approx(2 / (6 * s_corr))
    assert got["uncertainty"]["cpk_corr"] == pytest.approx((1 - xbar) / (3 * s_corr))
    small = capability("null_bias_pct", [{**r, "uncertainty": 0.05} for r in rows]).as_dict()
    assert not small["uncertainty"]["large"] and "cp_corr" not in small["uncertainty"]


# ---- run rules on the individuals chart: hand-constructed series -----------------------
# Centre 0, σ̂ = 1, control limits ±3: each series is built so that one rule fires at the
# points listed (worked out by hand in the comments) and no other rule fires at all.
from bench.spc import individuals_chart, run_rules  # noqa: E402

NONE = [0.5, -0.5] * 6  # inside 1σ, alternating sides: nothing
RULE1 = [0.5, 3.5, -0.5, 0.5, -3.2, 0.5]  # #1 above +3, #4 below −3
# #0/#1 beyond 2σ on opposite sides: not rule 2; #4 #6 above 2σ (window 4–6: flags 6;
# the window ending at 4 holds one); #8 #10 below −2σ (window 8–10: flags 10)
RULE2 = [2.5, -2.5, 0.5, 0.5, 2.2, -0.5, 2.4, 0.5, -2.5, 0.5, -2.1]
# #0 #1 #3 #4 above +1σ (window 0–4: flags 4); #6 #7 #9 #10 below −1σ (window 6–10:
# flags 10); the windows ending at 5 and 9 hold only three
RULE3 = [1.5, 1.2, -0.5, 1.8, 1.1, -0.5, -1.5, -1.5, 0.5, -1.5, -1.5, 0.5]
# #1–#9 above (nine: the 8th and 9th flagged); #10 on the centre line breaks the run;
# #11–#17 above (seven: none); #18 below
RULE4 = [-0.2, *[0.3] * 9, 0.0, *[0.3] * 7, -0.3]


@pytest.mark.parametrize(
    ("series", "expected"),
    [
        (NONE, {}),
        (RULE1, {1: [1, 4]}),
        (RULE2, {2: [6, 10]}),
        (RULE3, {3: [4, 10]}),
        (RULE4, {4: [8, 9]}),
    ],
    ids=["none", "rule1", "rule2", "rule3", "rule4"],
)
def test_each_run_rule_fires_exactly_where_the_series_has_its_pattern(series, expected):
    got = run_rules(series, center=0.0, sigma=1.0, ucl=3.0, lcl=-3.0)
    assert got == {r: expected.get(r, []) for r in (1, 2, 3, 4)}


def test_the_chart_estimates_sigma_from_the_moving_range_and_names_each_flags_rule():
    """Ten alternating values ±1 and one at 12: x̄ = 12/21, MR̄ = (19·2 + 13)/20 = 2.55,
    σ̂ = MR̄/1.128; only the 12 is beyond x̄ ± 2.66·MR̄ (rule 1) — beyond 1σ̂ and 2σ̂ it is
    alone, and the others alternate sides —; its moving range 13 is above 3.267·MR̄."""
    x = [1.0, -1.0] * 10 + [12.0]
    ids = [f"r{i}" for i in range(len(x))]
    c = individuals_chart(x, ids)
    mean, mr_bar = 12 / 21, (19 * 2 + 13) / 20
    assert c["center"] == pytest.approx(mean) and c["mr_bar"] == pytest.approx(mr_bar)
    assert c["sigma"] == pytest.approx(mr_bar / 1.128) and c["sigma_estimate"] == "MR̄/1.128"
    assert (c["ucl"], c["lcl"]) == pytest.approx((mean + 2.66 * mr_bar, mean - 2.66 * mr_bar))
    assert c["violations"] == [
        {"index": 20, "run_id": "r20", "value": 12.0, "side": "above", "rules": [1]}
    ]
    assert [p["index"] for p in c["rule1"]] == [20]  # the key of before, kept
    assert [(r["rule"], r["indices"]) for r in c["rules"]] == [(1, [20]), (2, []), (3, []), (4, [])]
    mr = c["moving_range"]
    assert mr["ucl"] == pytest.approx(3.267 * mr_bar) and mr["lcl"] == 0.0
    assert mr["values"] == pytest.approx([2.0] * 19 + [13.0])
    assert mr["beyond"] == [20]  # the range between value 19 and value 20


def test_a_point_flagged_by_several_rules_names_them_all_in_the_json_text_and_chart():
    """Eight values between 2σ̂ and 3σ̂ above the centre after a calm start (±0.1
    alternating, inside 1σ̂): rules 2, 3 and 4 on the same points; the text table and the
    dashboard's chart say which."""
    from bench.cli.spc import text
    from bench.web.shop import spc_page

    calm = [0.1, -0.1] * 50
    x = calm + [0.45] * 8
    rows = [
        {"run_id": f"r{i:02d}", "value": v, "min": -1.0, "max": 1.0, "time": 1.7e9 + i}
        for i, v in enumerate(x)
    ]
    cap = capability("null_bias_pct", rows)
    c = cap.chart
    # reference: σ̂ and the zones from numpy, the patterns counted here
    xa = np.array(x)
    sigma = np.abs(np.diff(xa)).mean() / 1.128
    z = (xa - xa.mean()) / sigma
    assert c["sigma"] == pytest.approx(sigma)
    assert 2 < z[-1] < 3  # beyond 2σ̂, inside the limits (2.66·MR̄ = 2.9925σ̂)
    assert all(abs(v) < 1 for v in z[:100])  # the calm ones inside 1σ̂, alternating
    last = len(x) - 1
    want = {
        2: list(range(101, last + 1)),  # from the 2nd of the eight
        3: list(range(103, last + 1)),  # from the 4th
        4: [last],  # the 8th
    }
    got = {r["rule"]: r["indices"] for r in c["rules"]}
    assert got == {1: [], **want}
    assert next(p for p in c["violations"] if p["index"] == last)["rules"] == [2, 3, 4]
    doc = {**cap.as_dict()}
    assert json.loads(json.dumps(doc))["chart"]["violations"][-1]["rules"] == [2, 3, 4]
    t = text(doc)
    assert f"value #{last + 1} r{last}: 0.45 (above the centre) — rules 2, 3, 4" in t
    assert "σ̂ = MR̄/1.128" in t and "UCL 3.267·MR̄" in t
    page = spc_page(cap, {}, [])
    import re

    circles = re.findall(r"<circle class='(\w+)' data-run='(r\d+)'[^>]*data-rules='([^']*)'", page)
    assert len(circles) == len(x)
    marks = {run: (cls, rules) for cls, run, rules in circles}
    assert marks[f"r{last}"] == ("rule2", "2 3 4")  # the most serious rule's mark
    assert marks["r101"] == ("rule2", "2") and marks["r00"] == ("point", "")
    assert "id='mr-chart'" in page and "data-line='mr_ucl'" in page
