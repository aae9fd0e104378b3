"""procedures/uncertainty: the GUM evaluation (JCGM 100) against analytic uncertainties
(rectangular transducer errors, the standard error of a mean), Welch–Satterthwaite, the
budget, the noise bias of a maximum, a censored result's interval, the noise estimate — on
synthetic recordings, no twin."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import synthetic_recording as recording

from core.sensors import Accuracy
from devices.rig import RigProfile, command_sensor
from procedures import PROCEDURES
from procedures.base import ValveInfo
from procedures.uncertainty import (
    NOISE_BIAS,
    REPEATABILITY,
    REPEATS,
    channel_errors,
    coverage_factor,
    noise_rms,
    step_uncertainty,
    type_b_inputs,
    welch_satterthwaite,
)

INFO = ValveInfo(rated_flow_lpm=40.0, rated_dp_bar=70.0, max_pressure_bar=350.0)
RNG = np.random.default_rng(23)
flow, leakage, pressure, threshold = (
    PROCEDURES[n] for n in ("flow", "leakage", "pressure", "threshold")
)


def sensors(**accuracies: Accuracy | None) -> dict:
    """The default bench's sensors with only the accuracies given (the rest: none)."""
    out = {}
    for name, s in RigProfile().sensors.items():
        out[name] = s.__class__(**{**vars(s), "accuracy": accuracies.get(name)})
    return out


def test_noise_estimate_on_ramps_sines_and_steps():
    """The record's white noise, read under a ramp, a 40 Hz sine at 1 kHz and a step:
    within 5 % (the estimate's own scatter over 20 000 samples is ~1 %)."""
    t = np.arange(20000) / 1000
    for signal in (0.5 * t, np.sin(2 * np.pi * 40 * t), np.where(t > 10, 5.0, 0.0)):
        x = signal + RNG.normal(0, 0.02, t.size)
        assert noise_rms(x) == pytest.approx(0.02, rel=0.05)
    assert noise_rms(np.full(1000, 3.0)) == pytest.approx(0.0, abs=1e-12)


def test_rated_flow_u_is_the_flow_meters_rectangular_accuracy():
    """Only the flow meter stated (±0.5 % of reading), no noise: the rated flow's U is
    k·0.5 %·q/√3 with k = 2 (a rectangular distribution's standard uncertainty, ν = ∞) —
    exactly, the model being linear in the gain error."""
    plan = flow.plan({"ramp_time_s": 10}, INFO, 70)
    rec = recording(plan.actions[0], flow=lambda t, u: 40.0 * u)
    value = flow.evaluate([rec], plan, INFO).characteristics
    got = step_uncertainty(
        flow, [rec], plan, INFO, value, sensors(flow=Accuracy(pct_reading=0.5)), None
    )
    expected = 2 * 0.005 * 40.0 / math.sqrt(3)
    assert got.expanded["rated_flow_pos_lpm"] == pytest.approx(expected, rel=1e-3)
    # no noise: the repeatability is negligible, ν_eff is all but infinite, k = 2
    assert got.coverage_factor["rated_flow_pos_lpm"] == pytest.approx(2.0, abs=1e-3)
    assert got.dof["rated_flow_pos_lpm"] > 1e4
    assert got.dominant("rated_flow_pos_lpm") == "flow gain"
    # the flow meter's gain error does not move the input-based null
    assert got.expanded["null_bias_pct"] < 0.01 * expected
    # only the channels the evaluation reads, with a stated accuracy, are inputs
    assert {"flow gain", REPEATABILITY, NOISE_BIAS} >= set(got.budget["rated_flow_pos_lpm"])


def test_null_bias_u_is_the_command_outputs_offset():
    """The command output ±0.05 % FS (of its ±1 span: ±0.001, 0.1 % of rated signal),
    nothing else stated, no noise: the pressure null bias's U is 2·0.1 %/√3."""
    plan = pressure.plan({"ramp_time_s": 10}, INFO, 100)
    rec = _pressure_record(plan)
    value = pressure.evaluate([rec], plan, INFO).characteristics
    got = step_uncertainty(
        pressure, [rec], plan, INFO, value, sensors(), command_sensor(Accuracy(pct_fs=0.05))
    )
    expected = 2 * 0.1 / math.sqrt(3)
    assert got.expanded["null_bias_pct"] == pytest.approx(expected, rel=0.01)
    assert got.dominant("null_bias_pct") == "command offset"


def _pressure_record(plan):
    def dp(u):
        return np.clip(50.0 * (u * 100 - 0.2), -100, 100)

    return recording(
        plan.actions[0],
        p_p=100.0,
        p_a=lambda t, u: 50 + dp(u) / 2,
        p_b=lambda t, u: 50 - dp(u) / 2,
    )


def test_null_pressure_sum_u_is_three_rectangular_pressure_errors():
    """p_A, p_B and p_P each ±0.4 bar (rectangular, u = 0.4/√3) at p_s = 100 bar: the null
    pressure sum (p_A + p_B)/p_s has sensitivities 1, 1 and −1 (in % of p_s per % of p_s),
    so u_c = √3·0.4/√3 = 0.4 % and U = 0.80 % with k = 2 — each input one third of u_c²."""
    plan = pressure.plan({"ramp_time_s": 10}, INFO, 100)
    rec = _pressure_record(plan)
    value = pressure.evaluate([rec], plan, INFO).characteristics
    bar = Accuracy(offset=0.4)
    got = step_uncertainty(
        pressure, [rec], plan, INFO, value, sensors(p_a=bar, p_b=bar, p_p=bar), None
    )
    name = "pressure_sum_null_pct"
    assert value[name] == pytest.approx(100.0, abs=0.01)
    assert got.expanded[name] == pytest.approx(0.80, rel=0.01)
    budget = got.budget[name]
    for c in ("p_a offset", "p_b offset", "p_p offset"):
        assert abs(budget[c]) == pytest.approx(0.4 / math.sqrt(3), rel=0.01)
    assert budget["p_p offset"] < 0 < budget["p_a offset"]  # signed c_i·u_i


def test_the_budget_gives_u_and_costs_two_evaluations_an_input():
    """k·√Σ(c_i·u_i)² = U for every characteristic, and the step took 2 evaluations per
    Type B input plus the repeatability's (and the noise bias's) re-evaluations."""
    plan = flow.plan({"ramp_time_s": 10}, INFO, 70)
    rec = recording(plan.actions[0], flow=lambda t, u: 40.0 * u + RNG.normal(0, 0.02, t.size))
    value = flow.evaluate([rec], plan, INFO).characteristics
    rig = RigProfile()
    got = step_uncertainty(flow, [rec], plan, INFO, value, rig.sensors, command_sensor())
    for n, U in got.expanded.items():
        if U is None:
            continue
        k = got.coverage_factor[n]
        total = k * math.sqrt(sum(v * v for v in got.budget[n].values()))
        assert total == pytest.approx(U, rel=1e-12)
    read = flow.channels_read(plan.params)
    inputs = type_b_inputs(channel_errors(rig.sensors, command_sensor(), read))
    assert got.trials in (2 * len(inputs) + REPEATS, 2 * len(inputs) + 2 * REPEATS)
    # only the channels flow reads are inputs
    named = {i for b in got.budget.values() for i in b} - {REPEATABILITY, NOISE_BIAS}
    assert {i.split()[0] for i in named} <= set(read)


def test_repeatability_of_a_mean_is_its_standard_error():
    """Leakage at null from the second half of a 2 s hold at 1 kHz: a mean over 1000
    samples of noise σ = 0.01 l/min, u = σ/√1000 from 10 re-evaluations with fresh noise
    (ν = 9: s within 50 %, two of its relative standard errors 1/√18), U = t₉·u."""
    plan = leakage.plan({"supply_pressures_bar": [50, 100]}, INFO, 100)
    recs = [recording(plan.actions[0], p_p=100.0, tank_flow=0.5)]
    for a in plan.actions[1:]:
        recs.append(
            recording(
                a,
                p_p=a.supply_pressure_bar,
                tank_flow=lambda t, u: 0.5 + RNG.normal(0, 0.01, t.size),
            )
        )
    value = leakage.evaluate(recs, plan, INFO).characteristics
    got = step_uncertainty(leakage, recs, plan, INFO, value, sensors(), None)
    n = sum(recs[1].t >= recs[1].t[-1] / 2)
    name = "leakage_null_lpm_p50"
    assert got.dof[name] == pytest.approx(9.0)
    assert got.coverage_factor[name] == pytest.approx(coverage_factor(9.0))
    assert got.coverage_factor[name] == pytest.approx(2.32, abs=0.01)
    u = got.expanded[name] / got.coverage_factor[name]
    assert u == pytest.approx(0.01 / math.sqrt(n), rel=0.5)
    assert got.dominant(name) == REPEATABILITY


def test_welch_satterthwaite_on_a_hand_example():
    """ν_eff = u_c⁴/Σ u_i⁴/ν_i: contributions 3 (ν = 4) and 4 (ν = ∞): u_c = 5,
    ν_eff = 625/(81/4) = 30.86; all infinite: ∞; and k: 2 at ∞, t₃₀.₈₆(97.725 %)."""
    assert welch_satterthwaite([3.0, 4.0], [4.0, math.inf]) == pytest.approx(625 / 20.25)
    assert welch_satterthwaite([1.0, -2.0], [9.0, 9.0]) == pytest.approx(25 / (17 / 9))
    assert math.isinf(welch_satterthwaite([1.0, 2.0], [math.inf, math.inf]))
    assert coverage_factor(math.inf) == 2.0
    assert coverage_factor(625 / 20.25) == pytest.approx(2.09, abs=0.01)
    assert coverage_factor(1e9) == pytest.approx(2.0, abs=1e-4)


def test_the_noise_bias_of_a_maximum_is_corrected_and_its_u_enters():
    """A uniform loop of 0.5 % with noise on the flow: the hysteresis (the largest width)
    reads high by the noise; the correction brings it nearer the truth, u(b) enters u_c,
    and the corrected value ± U holds the true width. The loop is the valve's, on the
    command as it got it: the DAC's held samples, half a sample late."""
    plan = flow.plan({"ramp_time_s": 10}, INFO, 70)

    def q(t, u):
        u = np.interp(t - 0.5 * (t[1] - t[0]), t, u)
        up = np.gradient(u) >= 0
        return 0.4 * (u * 100 - np.where(up, 0.25, -0.25)) + RNG.normal(0, 0.05, u.size)

    rec = recording(plan.actions[0], flow=q)
    value = flow.evaluate([rec], plan, INFO).characteristics
    got = step_uncertainty(flow, [rec], plan, INFO, value, sensors(), None)
    h = value["hysteresis_pct"]
    corrected = h + got.corrections["hysteresis_pct"]
    assert h > 0.5  # biased high by the noise ...
    assert abs(corrected - 0.5) < abs(h - 0.5)  # ... corrected nearer the truth ...
    assert NOISE_BIAS in got.budget["hysteresis_pct"]
    assert abs(corrected - 0.5) <= got.expanded["hysteresis_pct"]  # ... held by U
    # a quantity not known to be noise-biased is never corrected
    assert set(got.corrections) <= {"hysteresis_pct", "linearity_pct"}


def test_a_threshold_at_the_first_increment_is_a_bound():
    """An output that follows the command from the first increment: the threshold is the
    smallest increment tested, censored — stated as the interval [0, increment], no U."""
    plan = threshold.plan({}, INFO, 70)
    rec = recording(plan.actions[0], flow=lambda t, u: 40.0 * u)
    value = threshold.evaluate([rec], plan, INFO).characteristics
    first = plan.params["resolution_pct"]
    assert value["threshold_pct"] == pytest.approx(first)
    got = step_uncertainty(threshold, [rec], plan, INFO, value, RigProfile().sensors, None)
    assert got.expanded["threshold_pct"] is None
    assert got.interval["threshold_pct"] == pytest.approx((0.0, first))


def test_no_uncertainty_for_a_sign_or_a_location_and_none_without_values():
    plan = flow.plan({"ramp_time_s": 10}, INFO, 70)
    rec = recording(plan.actions[0], flow=lambda t, u: 40.0 * u)
    value = flow.evaluate([rec], plan, INFO).characteristics
    got = step_uncertainty(flow, [rec], plan, INFO, value, sensors(), None)
    assert "polarity" not in got.expanded and "hysteresis_at_flow_pct" not in got.expanded
    empty = step_uncertainty(flow, [rec], plan, INFO, {"rated_flow_pos_lpm": None}, {}, None)
    assert empty.expanded == {} and empty.trials == 0


def test_the_same_record_gives_the_same_u_here_and_on_an_executor():
    """Fixed seeds: the same record and seed give the same U, in this process and on a
    caller's pool of two worker processes."""
    from concurrent.futures import ProcessPoolExecutor

    plan = flow.plan({"ramp_time_s": 10}, INFO, 70)
    rec = recording(plan.actions[0], flow=lambda t, u: 40.0 * u + RNG.normal(0, 0.02, t.size))
    value = flow.evaluate([rec], plan, INFO).characteristics
    args = (flow, [rec], plan, INFO, value, RigProfile().sensors, command_sensor())
    a = step_uncertainty(*args, seed=3)
    b = step_uncertainty(*args, seed=3)
    assert a.as_dict() == b.as_dict()
    with ProcessPoolExecutor(2) as pool:
        c = step_uncertainty(*args, seed=3, executor=pool)
    assert c.as_dict() == a.as_dict()
