"""Each characteristic as the standards and data sheets define it, on synthetic recordings
the twin cannot make: loops whose width varies along the curve, a lapped valve's flat zone,
a curved null, an inflected flow curve, a spool whose gain differs from 1, staircases
against a known play, and the tests a rig adds (leakage at several supplies, flow
saturation, frequency presets, entered electrical values)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import synthetic_recording as recording

from devices.rig import RigProfile
from procedures import PROCEDURES
from procedures.analysis import smooth
from procedures.base import ValveInfo
from procedures.flow import nominal_commands

flow, threshold, spool, leakage = (PROCEDURES[n] for n in ("flow", "threshold", "spool", "leakage"))
frequency, flow_load, electrical = (PROCEDURES[n] for n in ("frequency", "flow_load", "electrical"))

#: no Bode figures: the flow evaluation's lag correction is 0, as the synthetic loops have
#: no lag to correct
INFO = ValveInfo(rated_flow_lpm=40.0, rated_dp_bar=70.0, max_pressure_bar=350.0)
RNG = np.random.default_rng(24)
G = 0.4  # l/min per % of signal: 40 l/min at 100 %


def play_loop(normal, width, q_range=(-45.0, 45.0), noise=0.01):
    """An output with play whose width depends on the output: the branches are
    ``u = normal(q) ± width(q)/2`` (% of signal), ``normal`` rising; between them the
    output holds (a reversal crosses the loop horizontally). Returns ``f(t, u) → q``."""
    qg = np.linspace(*q_range, 20001)
    up, down = normal(qg) + width(qg) / 2, normal(qg) - width(qg) / 2
    assert np.all(np.diff(up) > 0) and np.all(np.diff(down) > 0), "branches must rise"

    def f(t, u):
        u = u * 100
        q_up, q_down = np.interp(u, up, qg), np.interp(u, down, qg)
        q = np.empty_like(u)
        state = float(q_up[0])
        for i in range(u.size):  # the output holds inside the loop
            state = min(max(state, float(q_up[i])), float(q_down[i]))
            q[i] = state
        return q + RNG.normal(0, noise, u.size)

    return f


def reference_hysteresis(width, q_pos, q_neg):
    """The definition on the exact branches: the widths at the flow levels up to 97 % of
    the flows at full signal (``q_pos``, ``q_neg``; beyond, the branches meet at the
    reversals), averaged over 5 % of rated flow as the evaluation does; (largest, its flow
    level)."""
    levels = np.linspace(-0.97 * q_neg, 0.97 * q_pos, 500)
    window = max(3, round(0.05 * 0.5 * (q_pos + q_neg) / (levels[1] - levels[0])))
    w = smooth(width(levels), window)
    k = int(np.argmax(w))
    return float(w[k]), float(levels[k])


# ---- hysteresis over the whole cycle ------------------------------------------------------
@pytest.mark.parametrize(
    "where, width",
    [
        ("widest near null", lambda q: 0.3 + 0.9 * np.exp(-((q / 6.0) ** 2))),
        ("widest at the P→A end", lambda q: 0.3 + 0.9 * (q / 40.0) ** 4 * (1 + 0.1 * q / 40)),
        ("widest on one side", lambda q: 0.4 + 0.5 * np.clip(q / 40.0, 0, None)),
    ],
)
def test_hysteresis_is_the_largest_width_anywhere_in_the_cycle(where, width):
    """A loop whose width varies along the curve reads its largest width, where it is —
    not an average, and not only between 5 % and 95 % of flow."""
    plan = flow.plan({"ramp_time_s": 40}, INFO, 70)
    q = play_loop(lambda q: q / G, width)
    c = flow.evaluate([recording(plan.actions[0], flow=q)], plan, INFO).characteristics
    expected, at_flow = reference_hysteresis(
        width, c["rated_flow_pos_lpm"], c["rated_flow_neg_lpm"]
    )
    # against the definition on the exact branches, averaged as the evaluation averages
    # (the averaging itself lowers the peak by at most 0.01 % here): noise 0.01 l/min is
    # 0.025 % of signal per sample, averaged over ~100 samples a level, so 0.01 % is > 4 σ
    assert c["hysteresis_pct"] == pytest.approx(expected, abs=0.01), where
    # where: within one averaging window (2 l/min = 5 % of rated flow) of the reference
    assert c["hysteresis_at_flow_pct"] == pytest.approx(at_flow / 40 * 100, abs=5.0), where


def test_a_lapped_valves_flat_zone_is_named_and_left_out():
    """A valve lapped 3 % per edge with a uniform loop of 0.5 %: inside the lap the flow is
    0 (only noise), so the branches' widths there are noise; the zone is named, left out,
    the null is the midpoint of the gain lines' intercepts, and the zone's centre is kept
    as a diagnostic."""
    plan = flow.plan({"ramp_time_s": 40}, INFO, 70)
    b, lap, h = 0.4, 3.0, 0.5

    def q(t, u):
        up = np.gradient(u) >= 0
        s = u * 100 - b - np.where(up, h / 2, -h / 2)
        out = np.where(s > lap, G * (s - lap), np.where(s < -lap, G * (s + lap), 0.0))
        return out + RNG.normal(0, 0.01, u.size)

    res = flow.evaluate([recording(plan.actions[0], flow=q)], plan, INFO)
    c = res.characteristics
    assert "flat zone" in res.notes["hysteresis_pct"]
    # the loop's width outside the flat zone; 0.02 % for the noise at the lap's edges
    assert c["hysteresis_pct"] == pytest.approx(h, abs=0.02)
    assert "zero-flow intercepts" in res.notes["null_bias_pct"]
    assert c["null_bias_pct"] == pytest.approx(b, abs=0.02)
    assert c["null_flat_centre_pct"] == pytest.approx(b, abs=0.02)  # the diagnostic
    assert c["lap_pct"] == pytest.approx(2 * lap, abs=0.02)  # total, ARP490
    assert c["overlap_pct"] == pytest.approx(lap, abs=0.01)  # per edge


def test_lap_in_percent_of_stroke_comes_from_the_spool_channel():
    """A spool that moves 0.8 % of stroke per % of signal, lapped 2 % of signal per edge:
    the lap per edge is 2 % of signal and 1.6 % of stroke."""
    plan = flow.plan({"ramp_time_s": 40}, INFO, 70)
    lap = 2.0

    def q(t, u):
        s = u * 100
        return np.where(s > lap, G * (s - lap), np.where(s < -lap, G * (s + lap), 0.0))

    rec = recording(plan.actions[0], flow=q, spool=lambda t, u: 0.8 * u)
    c = flow.evaluate([rec], plan, INFO).characteristics
    assert c["overlap_pct"] == pytest.approx(lap, abs=0.01)
    assert c["lap_pct"] == pytest.approx(2 * lap, abs=0.02)
    assert c["overlap_stroke_pct"] == pytest.approx(0.8 * lap, abs=0.01)
    rec.data.pop("spool")
    res = flow.evaluate([rec], plan, INFO)
    assert res.characteristics["overlap_stroke_pct"] is None
    assert "no spool position channel" in res.notes["overlap_stroke_pct"]


def test_null_bias_is_the_zero_crossing_where_the_null_is_curved():
    """A curved, asymmetric null: q = g·(s − f(s)/2) with f(s) = w·ln(1 + e^{s/w}) − w·ln 2,
    w = 2 %: three quarters of the gain at null, the full gain far on the P→B side and half
    of it far on the P→A side. The signal that brings the valve to null is s = 0 (u = b);
    the gain lines' intercepts lie near s = −0.69 and s = −1.39, their midpoint ~1 % off."""
    plan = flow.plan({"ramp_time_s": 40}, INFO, 70)
    b, w = -0.3, 2.0
    s = np.linspace(-120, 220, 200001)
    q_of_s = G * (s - 0.5 * (w * np.logaddexp(0, s / w) - w * math.log(2)))

    def normal(q):  # the command at each flow
        return b + np.interp(q, q_of_s, s)

    q = play_loop(normal, lambda q: np.full_like(q, 0.2), q_range=(-45, 40), noise=0.005)
    res = flow.evaluate([recording(plan.actions[0], flow=q)], plan, INFO)
    assert res.notes["null_bias_pct"] == "zero crossing of the normal flow curve"
    # the zero crossing to 0.01 %: noise 0.005 l/min over ~20 samples a 0.1 %-bin, on a
    # gain of 0.3 l/min per % at null, is ~0.004 % of signal a bin
    assert res.characteristics["null_bias_pct"] == pytest.approx(b, abs=0.01)
    assert res.curves["intercepts_null_pct"] < b - 0.8  # what the old definition read


# ---- linearity of an inflected valve ------------------------------------------------------
CURVE = [[60, 40], [100, 100]]  # signal 60 % gives 40 % flow: the 4WRPEH's knee


def inflected(bump_pct: float):
    """The catalogue's inflected curve (rated 40 l/min) with a bump of ``bump_pct`` % of
    signal at 30 % of flow on the P→A side: u = nominal(q) + bump·exp(−((q − 12)/3)²)."""

    def normal(q):
        frac = np.abs(q) / 40 * 100
        # the catalogue's points, its last segment continued past rated flow
        sig = np.interp(frac, [0, 40, 100, 120], [0, 60, 100, 100 + 20 * 40 / 60])
        return np.sign(q) * sig + bump_pct * np.exp(-(((q - 12.0) / 3.0) ** 2))

    return normal


def test_linearity_of_an_inflected_valve_is_against_its_catalogue_curve():
    info = ValveInfo(40.0, 70.0, 350.0, {"flow_curve": CURVE})
    plan = flow.plan({"ramp_time_s": 40}, info, 70)
    q = play_loop(inflected(0.5), lambda q: np.full_like(q, 0.2), noise=0.005)
    rec = recording(plan.actions[0], flow=q)
    res = flow.evaluate([rec], plan, info)
    assert res.notes["linearity_pct"] == "against the catalogue's inflected flow curve"
    # the definition on the exact normal curve: the catalogue's curve scaled to the
    # measured flows at full signal (the loop's branch there: 0.06 l/min short of 40, which
    # shifts the nominal ~0.07 % near the bump) and laid through the measured null
    c = res.characteristics
    levels = np.linspace(-0.97 * c["rated_flow_neg_lpm"], 0.97 * c["rated_flow_pos_lpm"], 500)
    band = (np.abs(levels) > 0.05 * 40) & (np.abs(levels) < 0.95 * 40)
    nominal = nominal_commands(
        levels, CURVE, c["rated_flow_pos_lpm"], c["rated_flow_neg_lpm"], c["null_bias_pct"]
    )
    expected = float(np.max(np.abs(inflected(0.5)(levels) - nominal)[band]))
    assert 0.4 < expected < 0.5
    # levels 0.16 l/min apart sample the bump's top to 0.1 % of its height; noise 0.005
    # l/min is ~0.01 % of signal on the steep part of the curve (3.75 % per l/min)
    assert c["linearity_pct"] == pytest.approx(expected, abs=0.01)
    # the same loop judged as a linear valve: the knee alone is many % off a straight line
    assert flow.evaluate([rec], plan, INFO).characteristics["linearity_pct"] > 5


# ---- threshold ----------------------------------------------------------------------------
def backlash(u_pct, half_width):
    """A play of total width 2·half_width [%]: the output follows only once the command
    has taken up the play."""
    x = np.empty_like(u_pct)
    state = float(u_pct[0])
    for i, u in enumerate(u_pct):
        state = min(max(state, u - half_width), u + half_width)
        x[i] = state
    return x


@pytest.mark.parametrize("play, expected", [(0.123, 0.13), (0.05, 0.05), (0.2, 0.2)])
def test_threshold_is_the_smallest_tested_increment_that_moved_the_output(play, expected):
    """After a reversal the output moves once the increment exceeds the play (2·half
    width); the threshold is the first tested increment at or above that — never less
    than an increment that moved the valve — and the onset is kept as a diagnostic.
    Onward, the play is already taken up: the response sensitivity is the first
    increment (the test's resolution)."""
    params = {"resolution_pct": 0.01, "max_step_pct": 0.5, "sensitivity_max_pct": 0.1}
    plan = threshold.plan(params, INFO, 70)
    a = plan.actions[0]
    rec = recording(
        a,
        spool=lambda t, u: backlash(u * 100, play / 2) / 100 + RNG.normal(0, 1e-5, t.size),
    )
    res = threshold.evaluate([rec], plan, INFO)
    c = res.characteristics
    assert c["threshold_pct"] == pytest.approx(expected, abs=1e-9)
    # the kink of the fit, within a tenth of the resolution (its search grid) and noise
    assert c["threshold_onset_pct"] == pytest.approx(play, abs=0.003)
    assert c["response_sensitivity_pct"] == pytest.approx(0.01, abs=1e-9)
    assert res.notes["threshold_pct"] == "at 10 % signal, resolution 0.01 %"


def test_threshold_reports_missing_when_no_increment_moved_the_output():
    plan = threshold.plan({"resolution_pct": 0.02, "max_step_pct": 0.3}, INFO, 70)
    rec = recording(plan.actions[0], spool=lambda t, u: backlash(u * 100, 0.5) / 100)
    res = threshold.evaluate([rec], plan, INFO)
    assert res.characteristics["threshold_pct"] is None
    assert "increments up to 0.3 % after a reversal (at 10 % signal" in res.notes["threshold_pct"]


# ---- spool position -----------------------------------------------------------------------
def test_spool_hysteresis_linearity_gain_and_null_from_the_spool_channel():
    """A spool at 0.9 % of stroke per % of signal, null at +0.25 % signal, a play of
    0.6 % and a bow of 0.4 % signal at mid-stroke on the positive side."""
    plan = spool.plan({"ramp_time_s": 20}, INFO, 70)

    def normal(y):  # command at each spool position [%]
        return 0.25 + y / 0.9 + 0.4 * np.sin(np.pi * np.clip(y, 0, None) / 90.0) ** 2

    y = play_loop(normal, lambda y: np.full_like(y, 0.6), q_range=(-95, 95), noise=0.002)
    rec = recording(plan.actions[0], spool=lambda t, u: y(t, u) / 100)
    c = spool.evaluate([rec], plan, INFO).characteristics
    assert c["spool_hysteresis_pct"] == pytest.approx(0.6, abs=0.01)
    assert c["spool_null_pct"] == pytest.approx(0.25, abs=0.01)
    # the line fitted 10–90 % of stroke tilts a little toward the bow: gain within 2 %,
    # and the bow's largest distance from that line between 0.3 % and 0.45 %
    assert c["spool_gain"] == pytest.approx(0.9, rel=0.02)
    assert 0.3 < c["spool_linearity_pct"] < 0.45


# ---- leakage at several supplies ----------------------------------------------------------
@pytest.mark.parametrize("n", [0.5, 1.0])
def test_leakage_at_several_supplies_gives_its_pressure_exponent(n):
    plan = leakage.plan({"supply_pressures_bar": [50, 100, 200], "hold_s": 1}, INFO, 100)
    recs = [recording(plan.actions[0], p_p=100.0, tank_flow=0.3)]
    for a in plan.actions[1:]:
        ps = a.supply_pressure_bar
        recs.append(recording(a, p_p=ps, tank_flow=lambda t, u, ps=ps: 0.03 * ps**n))
    c = leakage.evaluate(recs, plan, INFO).characteristics
    assert c["leakage_null_lpm_p200"] == pytest.approx(0.03 * 200**n, rel=1e-9)
    assert c["leakage_exponent"] == pytest.approx(n, abs=1e-9)


# ---- flow saturation ----------------------------------------------------------------------
def test_flow_saturation_against_the_turbulent_law():
    """At full signal the flow follows Q = k·√Δp up to 40 bar, then saturates as
    Q = k·√Δp / (1 + ((Δp − 40)/200)): at the sweep's largest drop it falls short of the
    law by 1 − 1/(1 + (Δp − 40)/200)."""
    plan = flow_load.plan({"amplitudes_pct": [100]}, INFO, 140)
    rec = recording(plan.actions[0], p_p=140.0)
    dp = np.linspace(1.0, 130.0, rec.t.size)  # the valve's drop rises over the sweep
    k = 4.0
    q = k * np.sqrt(dp) / (1 + np.clip(dp - 40, 0, None) / 200)
    # the load takes the rest of the supply: |p_A − p_B| = p_P − Δp_valve
    rec.data.update(p_a=np.full(dp.size, 140.0), p_b=dp, flow=q)
    res = flow_load.evaluate([rec], plan, INFO)
    c = res.characteristics
    top = float(np.mean(dp[dp >= np.percentile(dp, 98)]))
    expected = (1 - 1 / (1 + (top - 40) / 200)) * 100
    assert c["flow_max_lpm_a100"] == pytest.approx(q.max(), rel=1e-9)
    assert c["flow_saturation_pct_a100"] == pytest.approx(expected, abs=0.5)


# ---- frequency response -------------------------------------------------------------------
def test_frequency_amplitude_presets():
    p = frequency.resolve({"amplitudes_pct": "servovalve"}, 70)
    assert p["amplitudes_pct"] == [40, 100]
    names = frequency.characteristic_names({"amplitudes_pct": "servovalve"})
    assert "f_minus3db_hz_a40" in names and "f_minus90deg_hz_a100" in names
    assert frequency.resolve({"amplitudes_pct": "proportional"}, 70)["amplitudes_pct"] == [
        5,
        25,
        90,
    ]


def test_a_flow_based_bode_beyond_the_meters_bandwidth_is_refused():
    """A 1 ms flow meter lags 10° at tan 10°/(2π·1 ms) = 28.1 Hz: a flow output above that
    is refused, the spool output never."""
    rig = RigProfile().with_overrides({"hydraulics": {"meter_lag_ms": 1.0}})
    assert frequency.rig_problems({"output": "spool"}, rig) == []
    (problem,) = frequency.rig_problems({"output": "flow", "f_stop_hz": 100}, rig)
    assert problem[0] == "output" and "follows up to 28.1 Hz" in problem[1]
    assert frequency.rig_problems({"output": "flow", "f_stop_hz": 25}, rig) == []
    assert math.isclose(
        frequency.rig_problems({"output": "flow"}, rig)[0][1].count("auto"), 1
    )  # auto: 3× f_−90 — far beyond any flow meter


# ---- entered electrical values ------------------------------------------------------------
def test_electrical_values_are_as_entered():
    plan = electrical.plan({"coil_resistance_ohm": 80.5}, INFO, 70)
    assert plan.actions == []  # nothing moves
    assert electrical.missing_entries(plan.params) == ["insulation_resistance_mohm"]
    res = electrical.evaluate([], plan, INFO)
    assert res.characteristics["coil_resistance_ohm"] == 80.5
    assert res.notes["coil_resistance_ohm"] == "entered by the operator"
    assert res.characteristics["insulation_resistance_mohm"] is None


# ---- every definition, its source and the clause cited ------------------------------------
def test_every_characteristic_states_its_definition_source_and_clause():
    """Each quantity of each procedure states its definition and the source it follows
    (a public one, or ValveBench's own); procedures cite ISO 10770-1 only as far as its
    public table of contents confirms: clause 7 (electrical tests, valves without integrated
    electronics) or clause 8
    (performance tests), never a subclause."""
    from pathlib import Path

    from procedures.base import ISO_ELECTRICAL, ISO_PERFORMANCE, OURS

    for name, proc in PROCEDURES.items():
        assert proc.clause in (ISO_ELECTRICAL, ISO_PERFORMANCE), name
        for q in proc.quantities():
            assert q.definition.strip() and q.source, (name, q.key)
            assert not (q.source == OURS and q.departs), (name, q.key)
    root = Path(__file__).resolve().parents[2]
    for folder in ("procedures", "bench", "docs"):
        for f in (root / folder).rglob("*.*"):
            if f.suffix in (".py", ".md"):
                assert "10770-1 §" not in f.read_text(encoding="utf-8"), f


# ---- the step response time's percentage, a stated choice -----------------------------------
def first_order(tau_s):
    """A spool that follows the command as a first-order lag of ``tau_s``, the command
    held by the DAC from each sample's instant: exact recurrence per sample, the sample
    at i seeing the samples before it (its p % time is −τ·ln(1 − p/100))."""

    def f(t, u):
        a = 1 - math.exp(-(t[1] - t[0]) / tau_s)
        y = np.empty_like(u)
        state = float(u[0])
        for i in range(u.size):
            y[i] = state
            state += a * (float(u[i]) - state)
        return y * 100

    return f


@pytest.mark.parametrize("pct", [90, 75])
def test_the_step_response_time_is_read_at_the_stated_percentage(pct):
    """IEC 60050-351 leaves the response time's percentage to be stated: ``response_pct``
    (default 90) names the characteristic ``t<p>_ms`` and its definition; a first-order
    lag of 5 ms reads −τ·ln(1 − p/100) within one sample (0.1 ms at 10 kHz)."""
    step = PROCEDURES["step"]
    params = (
        {"amplitudes_pct": [100]} if pct == 90 else {"amplitudes_pct": [100], "response_pct": pct}
    )
    plan = step.plan(params, INFO, 70)
    res = step.evaluate([recording(plan.actions[0], spool=first_order(0.005))], plan, INFO)
    key = f"t{pct}_ms_a100"
    assert res.characteristics[key] == pytest.approx(-5 * math.log(1 - pct / 100), abs=0.1)
    (c,) = [c for c in step.characteristics(params) if c.name == key]
    assert f"{pct} % of the output's change" in c.definition
    assert "leaves it open" in c.departs and c.source == "IEC 60050-351 (IEV)"
    if pct != 90:
        assert "t90_ms_a100" not in res.characteristics


# ---- leakage at the valve's null, not at zero command ---------------------------------------
def test_leakage_is_read_at_the_valves_null_not_at_zero_command():
    """A servovalve biased 1.5 % (the twin, noise on): the step finds the null itself (the
    command of each branch's largest tank flow, averaged) to within 0.05 % of signal (one
    bin of the leakage curve), and the leakage there is the twin's at its null within
    0.5 % (half a bin of the cusp, ≈ 6 % of the flow per % of signal, is 0.15 %; the rest
    noise); at zero command (``at: zero``) it reads about 11 % low, as the twin's own
    zero-command truth says."""
    from devices.twin import TwinDevice
    from procedures.base import run
    from twin.catalogue import from_catalogue
    from twin.truth import zero_command_leakage
    from twin.valvefile import load_valve

    info = ValveInfo.from_catalogue(load_valve("example-servo-40"))
    valve = from_catalogue("example-servo-40").replace(null_bias_pct=1.5)
    truth = leakage.true_value("leakage_null_lpm", valve, 70.0)
    out = {}
    for at in ("null", "zero"):
        with TwinDevice(valve, RigProfile(noise=True, seed=3)) as d:
            out[at] = run(leakage, {"at": at}, d, info, 70.0)
    null = out["null"]
    assert null.curves["null_pct"] == pytest.approx(1.5, abs=0.05)
    assert null.characteristics["leakage_null_lpm"] == pytest.approx(truth, rel=0.005)
    assert "at the valve's null" in null.notes["leakage_null_lpm"]
    zero = out["zero"].characteristics["leakage_null_lpm"]
    assert zero == pytest.approx(zero_command_leakage(valve, 70.0), rel=0.005)
    assert zero < 0.92 * truth
    (c,) = [c for c in leakage.characteristics({"at": "zero"}) if c.name == "leakage_null_lpm"]
    assert "at zero command" in c.definition


# ---- a lapped valve's null bias from the lap's own construction -----------------------------
def test_a_lapped_valves_null_bias_is_the_gain_lines_intercepts_midpoint():
    """``rexroth-4ws2em10-45c`` (lapped 4 % per edge, play 0.5 %) biased 0.8 % on the twin
    (noise on): the null bias, the midpoint of the gain lines' zero-flow intercepts, is
    within its U (k = 2 on the evaluation's own standard uncertainty of that midpoint) of
    the twin's 0.8 %; the flat zone's centre, kept as ``null_flat_centre_pct`` with no
    limit, lies off by about 0.01 % (the zone's edges sit where the covered lands' leakage
    and the play bend the curve, not on the lines)."""
    from devices.twin import TwinDevice
    from procedures.base import run
    from twin.catalogue import from_catalogue
    from twin.valvefile import load_valve

    name = "rexroth-4ws2em10-45c"
    info = ValveInfo.from_catalogue(load_valve(name))
    valve = from_catalogue(name).replace(null_bias_pct=0.8)
    with TwinDevice(valve, RigProfile(noise=True, seed=3)) as d:
        res = run(flow, {"ramp_time_s": 40}, d, info, 70.0)
    c = res.characteristics
    big_u = 2 * res.curves["uncertainty"]["null_bias_pct"]
    assert "zero-flow intercepts" in res.notes["null_bias_pct"]
    assert abs(c["null_bias_pct"] - 0.8) <= big_u
    assert c["null_flat_centre_pct"] == pytest.approx(0.8, abs=0.05)
    assert flow.true_value("null_bias_pct", valve, 70.0) == pytest.approx(0.8, abs=1e-9)
    assert flow.describe("null_flat_centre_pct") is not None
