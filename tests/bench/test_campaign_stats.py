"""The campaign's summary statistics on hand-made member tables (no Dask, no runs):
Wilson intervals, the error statistics, coverage of the stated U, the confusion matrix
with its false accept and false reject rates, and the guard band."""

from __future__ import annotations

import math

import pytest

from bench.campaign.member import CheckRef
from bench.campaign.stats import Z95, error_stats, guarded, matrix, summarise, wilson
from bench.limits import Limit

COL = "flow.hysteresis_pct"
REF = CheckRef(COL, 0, "flow", "hysteresis_pct", Limit(None, 1.0), 210.0)


def member(true, measured, u=None, status="passed", limit=1.0):
    return {
        "status": status,
        f"true.{COL}": true,
        f"measured.{COL}": measured,
        f"uncertainty.{COL}": u,
        f"truth_pass.{COL}": true is not None and true <= limit,
        f"bench_pass.{COL}": measured is not None and measured <= limit,
    }


def test_wilson_interval_known_answers():
    assert wilson(0, 0) == (None, None)
    lo, hi = wilson(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.2775, abs=1e-4)  # z²/(n+z²)
    lo, hi = wilson(10, 10)
    assert hi == 1.0 and lo == pytest.approx(1 - 0.2775, abs=1e-4)
    lo, hi = wilson(5, 10)  # symmetric about 1/2
    assert lo == pytest.approx(1 - hi) and lo == pytest.approx(0.2366, abs=1e-4)
    # the textbook formula at k = 3, n = 20
    p, n, z = 0.15, 20, Z95
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    assert wilson(3, 20) == pytest.approx((centre - half, centre + half))


def test_error_statistics_include_the_bias_in_u95():
    s = error_stats([0.1, 0.3])
    assert s["n"] == 2 and s["bias"] == pytest.approx(0.2)
    assert s["sd"] == pytest.approx(math.sqrt(0.02))
    assert s["u95"] == pytest.approx(2 * math.sqrt(0.04 + 0.02))
    assert error_stats([0.5]) == {"n": 1, "bias": 0.5, "sd": 0.0, "u95": 1.0}
    assert error_stats([])["u95"] is None


def test_the_confusion_matrix_and_its_rates():
    pairs = [(True, True)] * 6 + [(True, False)] * 2 + [(False, True)] * 1 + [(False, False)] * 3
    m = matrix(pairs)
    assert (m["true_pass_bench_pass"], m["false_reject"], m["false_accept"]) == (6, 2, 1)
    assert m["true_fail_bench_fail"] == 3
    assert m["false_accept_rate"] == pytest.approx(1 / 4)
    assert m["false_reject_rate"] == pytest.approx(2 / 8)
    assert m["false_accept_rate_ci95"] == pytest.approx(list(wilson(1, 4)))
    assert matrix([])["false_accept_rate"] is None


def test_a_guarded_limit_moves_each_bound_inward():
    g = guarded(Limit(0.0, 1.0), 0.1)
    assert (g.min, g.max) == (0.1, 0.9)
    g = guarded(Limit(None, 1.0), 0.25)
    assert (g.min, g.max) == (None, 0.75)


def test_summary_of_a_member_table():
    rows = [
        member(0.50, 0.55, u=0.1),  # good, accepted, within U
        member(0.90, 1.05, u=0.1),  # good, rejected: a false reject, outside U
        member(1.10, 0.98, u=0.2),  # bad, accepted: a false accept, within U
        member(1.20, 1.25, u=0.1),  # bad, rejected
        member(0.40, 0.45, status="error"),  # not completed: left out
        member(None, 0.5),  # no truth: in neither statistic
    ]
    s = summarise(rows, [REF])
    c = s["characteristics"][COL]
    errors = [0.05, 0.15, -0.12, 0.05]
    assert c["n"] == 4 and c["bias"] == pytest.approx(sum(errors) / 4)
    assert c["coverage"] == pytest.approx(3 / 4) and c["coverage_n"] == 4
    assert c["u_median"] == pytest.approx(0.1)
    k = s["checks"][COL]
    assert (k["false_accept"], k["false_reject"]) == (1, 1)
    assert k["false_accept_rate"] == pytest.approx(1 / 2)
    assert k["false_reject_rate"] == pytest.approx(1 / 2)
    assert k["guard_band"] == pytest.approx(c["u95"])
    assert k["guarded_limit"] == {"max": pytest.approx(1.0 - c["u95"])}
    # guarded by U95 (≈ 0.24), the bench rejects the false accept: no false accepts left
    assert k["guarded"]["false_accept"] == 0
    assert k["limit"] == str(Limit(None, 1.0))


def test_coverage_counts_results_stated_as_intervals():
    """A folded or censored result states a coverage interval, its U None: it counts in
    the coverage when its interval holds the true value (whatever its distance from the
    measured value), beside the members that state ± U."""
    rows = [
        member(0.50, 0.55, u=0.1),  # ± U holds
        member(0.90, 1.05, u=0.1),  # ± U does not
        {**member(0.02, 0.01), f"interval_low.{COL}": 0.0, f"interval_high.{COL}": 0.03},
        {**member(0.05, 0.01), f"interval_low.{COL}": 0.0, f"interval_high.{COL}": 0.03},
        # an interval that holds the truth although |measured − true| > its half-width
        {**member(0.20, 0.31), f"interval_low.{COL}": 0.19, f"interval_high.{COL}": 0.33},
        member(0.3, 0.3),  # neither U nor interval: not in the coverage
    ]
    c = summarise(rows, [REF])["characteristics"][COL]
    assert c["coverage_n"] == 5 and c["coverage_intervals"] == 3
    assert c["coverage"] == pytest.approx(3 / 5)
    assert c["u_median"] == pytest.approx(0.1)  # of the stated U only
    only = summarise(rows[2:4], [REF])["characteristics"][COL]
    assert only["coverage"] == pytest.approx(1 / 2) and only["u_median"] is None


def test_transducer_errors_are_drawn_by_the_campaigns_own_code():
    """The members' errors are uniform within each stated bound, from the campaign's own
    function (not the uncertainty code's Accuracy.draw): bounds held, and spread over them."""
    import inspect

    import numpy as np

    from bench.campaign import spec
    from bench.campaign.spec import transducer_error

    rng = np.random.default_rng(7)
    draws = np.array([transducer_error(0.2, 0.5, 0.01, 100.0, rng) for _ in range(4000)])
    assert np.all(np.abs(draws[:, 0]) <= 0.002) and np.all(np.abs(draws[:, 1]) <= 0.51)
    # uniform: the standard deviations of the rectangles, a/√3 (offset: two summed)
    assert draws[:, 0].std() == pytest.approx(0.002 / math.sqrt(3), rel=0.05)
    assert draws[:, 1].std() == pytest.approx(math.hypot(0.5, 0.01) / math.sqrt(3), rel=0.05)
    assert ".draw(s.span" not in inspect.getsource(spec)
