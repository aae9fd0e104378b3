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
