"""procedures/uncertainty: the Monte Carlo against analytic uncertainties (rectangular
transducer errors, the standard error of a mean), the noise estimate, the budget, and
the bias a maximum over noise has — on synthetic recordings, no twin."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import synthetic_recording as recording

from core.sensors import Accuracy
from devices.rig import RigProfile, command_sensor
from procedures import PROCEDURES
from procedures.base import ValveInfo
from procedures.uncertainty import NOISE_BIAS, REPEATABILITY, noise_rms, step_uncertainty

INFO = ValveInfo(rated_flow_lpm=40.0, rated_dp_bar=70.0, max_pressure_bar=350.0)
RNG = np.random.default_rng(23)
flow, leakage, pressure = (PROCEDURES[n] for n in ("flow", "leakage", "pressure"))
#: trials for the analytic comparisons: the relative standard error of a standard
#: deviation from n trials is 1/√(2(n − 1)), 3.6 % at 400
TRIALS = 400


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
    k·0.5 %·q/√3 (a rectangular distribution's standard uncertainty)."""
    plan = flow.plan({"ramp_time_s": 10}, INFO, 70)
    rec = recording(plan.actions[0], flow=lambda t, u: 40.0 * u)
    value = flow.evaluate([rec], plan, INFO).characteristics
    got = step_uncertainty(
        flow,
        [rec],
        plan,
        INFO,
        value,
        sensors(flow=Accuracy(pct_reading=0.5)),
        None,
        max_trials=TRIALS,
        min_trials=TRIALS,
    )
    expected = 2 * 0.005 * 40.0 / math.sqrt(3)
    # 400 trials: 3.6 % standard error of the standard deviation; 12 % is over 3 of them
    assert got.expanded["rated_flow_pos_lpm"] == pytest.approx(expected, rel=0.12)
    assert next(iter(got.budget["rated_flow_pos_lpm"])) == "flow"
    # the flow meter's gain error does not move the input-based hysteresis or null
    assert got.expanded["null_bias_pct"] < 0.01 * expected


def test_null_bias_u_is_the_command_outputs_offset():
    """The command output ±0.05 % FS (of its ±1 span: ±0.001, 0.1 % of rated signal),
    nothing else stated, no noise: the pressure null bias's U is k·0.1 %/√3."""
    plan = pressure.plan({"ramp_time_s": 10}, INFO, 100)

    def dp(u):
        return np.clip(50.0 * (u * 100 - 0.2), -100, 100)

    rec = recording(
        plan.actions[0],
        p_p=100.0,
        p_a=lambda t, u: 50 + dp(u) / 2,
        p_b=lambda t, u: 50 - dp(u) / 2,
    )
    value = pressure.evaluate([rec], plan, INFO).characteristics
    got = step_uncertainty(
        pressure,
        [rec],
        plan,
        INFO,
        value,
        sensors(),
        command_sensor(Accuracy(pct_fs=0.05)),
        max_trials=TRIALS,
        min_trials=TRIALS,
    )
    expected = 2 * 0.1 / math.sqrt(3)
    assert got.expanded["null_bias_pct"] == pytest.approx(expected, rel=0.12)
    assert next(iter(got.budget["null_bias_pct"])) == "command"


def test_repeatability_of_a_mean_is_its_standard_error():
    """Leakage at null from the second half of a 2 s hold at 1 kHz: a mean over 1000
    samples of noise σ = 0.01 l/min, U = k·σ/√1000; nothing else stated."""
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
    got = step_uncertainty(
        leakage, recs, plan, INFO, value, sensors(), None, max_trials=TRIALS, min_trials=TRIALS
    )
    n = sum(recs[1].t >= recs[1].t[-1] / 2)
    expected = 2 * 0.01 / math.sqrt(n)
    assert got.expanded["leakage_null_lpm_p50"] == pytest.approx(expected, rel=0.12)
    assert next(iter(got.budget["leakage_null_lpm_p50"])) == REPEATABILITY


def test_the_bias_of_a_maximum_over_noise_is_within_u():
    """A uniform loop of 0.5 % with noise on the flow: the hysteresis (the largest width)
    reads high by the noise; U names that bias and holds the true width."""
    plan = flow.plan({"ramp_time_s": 10}, INFO, 70)

    def q(t, u):
        up = np.gradient(u) >= 0
        return 0.4 * (u * 100 - np.where(up, 0.25, -0.25)) + RNG.normal(0, 0.05, u.size)

    rec = recording(plan.actions[0], flow=q)
    value = flow.evaluate([rec], plan, INFO).characteristics
    got = step_uncertainty(flow, [rec], plan, INFO, value, sensors(), None)
    h, u = value["hysteresis_pct"], got.expanded["hysteresis_pct"]
    assert h > 0.5  # biased high by the noise ...
    assert NOISE_BIAS in got.budget["hysteresis_pct"]
    assert abs(h - 0.5) <= u  # ... and U holds the truth


def test_no_uncertainty_for_a_sign_or_a_location_and_none_without_values():
    plan = flow.plan({"ramp_time_s": 10}, INFO, 70)
    rec = recording(plan.actions[0], flow=lambda t, u: 40.0 * u)
    value = flow.evaluate([rec], plan, INFO).characteristics
    got = step_uncertainty(flow, [rec], plan, INFO, value, sensors(), None)
    assert "polarity" not in got.expanded and "hysteresis_at_flow_pct" not in got.expanded
    empty = step_uncertainty(flow, [rec], plan, INFO, {"rated_flow_pos_lpm": None}, {}, None)
    assert empty.expanded == {} and empty.trials == 0


def test_the_same_record_and_seed_give_the_same_u():
    plan = flow.plan({"ramp_time_s": 10}, INFO, 70)
    rec = recording(plan.actions[0], flow=lambda t, u: 40.0 * u + RNG.normal(0, 0.02, t.size))
    value = flow.evaluate([rec], plan, INFO).characteristics
    a = step_uncertainty(flow, [rec], plan, INFO, value, RigProfile().sensors, None, seed=3)
    b = step_uncertainty(flow, [rec], plan, INFO, value, RigProfile().sensors, None, seed=3)
    assert a.expanded == b.expanded and a.trials == b.trials


@pytest.mark.slow
def test_the_worker_pool_gives_the_same_u_and_a_killed_pool_changes_nothing():
    """The trials on the worker processes give exactly this process's U (each trial has
    its own seed); with the workers killed (SIGKILL) the trials go on here and U is the
    same again. The test owns its executor, as every caller does."""
    import os
    import signal

    from procedures import uncertainty

    pool = uncertainty.worker_pool(2)
    if pool is None:
        pytest.skip("one core: no worker pool")
    plan = flow.plan({"ramp_time_s": 10}, INFO, 70)
    rec = recording(plan.actions[0], flow=lambda t, u: 40.0 * u + RNG.normal(0, 0.02, t.size))
    value = flow.evaluate([rec], plan, INFO).characteristics
    args = (flow, [rec], plan, INFO, value, RigProfile().sensors, command_sensor())
    try:
        here = step_uncertainty(*args, seed=4)
        pooled = step_uncertainty(*args, seed=4, executor=pool)
        assert pooled.as_dict() == here.as_dict()
        assert pool._processes  # the workers ran them
        for p in list(pool._processes.values()):
            os.kill(p.pid, signal.SIGKILL)
        for p in list(pool._processes.values()):
            p.join(10)
        again = step_uncertainty(*args, seed=4, executor=pool)
        assert again.as_dict() == here.as_dict()
    finally:
        pool.shutdown(wait=False, cancel_futures=True)


def test_the_module_keeps_no_pool_of_its_own():
    """The executor is the caller's: the module holds no pool between calls."""
    from concurrent.futures import Executor

    from procedures import uncertainty

    assert not [n for n, v in vars(uncertainty).items() if isinstance(v, Executor)]
