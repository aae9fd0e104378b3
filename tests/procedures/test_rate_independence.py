"""The step and frequency figures do not depend on the AO sample rate: t90 and f−90 at 1, 5
and 20 kHz agree within 0.5 %, with each other and with the analytic second-order valve.

The command is put out by a DAC that holds each sample for a period (zero-order hold): a
step planned on a sample instant is an exact step at that instant, and a sine reaches the
valve as its held staircase, whose fundamental is the sine times sin(πfT)/(πfT)·e^(−jπfT).
The step evaluation reads from the edge; the frequency evaluation divides the hold out.

References: the second-order spool ÿ = ω²(u − y) − 2ξωẏ — its step response
1 − e^(−ξωt)(cos ω_d t + ξ/√(1−ξ²) sin ω_d t) and its phase, −90° at f_n — on synthetic
recordings (fast) and on the twin device, whose spool is that system when its play, bias
and velocity limit are out of the way.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import synthetic_recording as rec_from
from scipy import signal
from scipy.optimize import brentq

from devices.rig import RigProfile
from devices.twin import TwinDevice
from procedures import PROCEDURES
from procedures import frequency as frequency_module
from procedures.base import ValveInfo, run
from procedures.step import LEVELS
from twin.catalogue import from_catalogue
from twin.params import ValveParams
from twin.valvefile import load_valve

step, frequency = PROCEDURES["step"], PROCEDURES["frequency"]
RATES_HZ = (1000.0, 5000.0, 20000.0)
#: the issue's bound on the spread across rates, and on the distance from the analytic
REL = 0.005


def second_order_step(t: np.ndarray, fn: float, xi: float) -> np.ndarray:
    """Unit step response of 1/(s²/ω² + 2ξs/ω + 1) (underdamped), 0 before t = 0."""
    w = 2 * math.pi * fn
    wd = w * math.sqrt(1 - xi * xi)
    tt = np.maximum(t, 0.0)
    y = 1 - np.exp(-xi * w * tt) * (np.cos(wd * tt) + xi / math.sqrt(1 - xi * xi) * np.sin(wd * tt))
    return np.where(t >= 0, y, 0.0)


def analytic_t90_ms(fn: float, xi: float) -> float:
    """The first time the unit step response reaches 0.9 [ms]."""
    w = 2 * math.pi * fn
    t_peak = math.pi / (w * math.sqrt(1 - xi * xi))  # rises monotonically up to its peak
    return 1e3 * brentq(lambda t: second_order_step(np.array([t]), fn, xi)[0] - 0.9, 0, t_peak)


# ---- the evaluations, on synthetic recordings ----------------------------------------------
INFO = ValveInfo(rated_flow_lpm=40.0, rated_dp_bar=70.0, max_pressure_bar=350.0)


@pytest.mark.parametrize("rate_hz", RATES_HZ)
def test_step_evaluation_reads_t90_from_the_held_edge_at_every_rate(rate_hz):
    """The held step's response sampled at 1, 5 and 20 kHz: t90 within 0.5 % of the
    analytic (here 0.1 %: the crossing is read on the cubic through the samples around
    it, whose error at 1 kHz on a 5 ms response is a few µs; a straight line between
    samples erred by up to 40 µs)."""
    fn, xi, amp = 80.0, 0.7, 0.25
    plan = step.plan({"amplitudes_pct": [25], "sample_rate_hz": rate_hz}, INFO, 70)
    hold = plan.params["hold_s"]

    def out(t, u):
        levels = [amp * v for v in LEVELS]
        y = np.zeros_like(t)
        for k in range(1, len(levels)):
            y += (levels[k] - levels[k - 1]) * second_order_step(t - k * hold, fn, xi)
        return y

    res = step.evaluate([rec_from(plan.actions[0], spool=out)], plan, INFO)
    assert res.characteristics["t90_ms_a25"] == pytest.approx(analytic_t90_ms(fn, xi), rel=0.001)


def test_a_planned_edge_between_samples_counts_from_where_the_dac_puts_it_out():
    """hold_s 0.1003 s at 1 kHz: the planned edges k·0.1003 s fall between samples, and
    the DAC puts each level out at the next sample instant (0.301 s for the edge planned
    at 0.3009 s); t90 counts from there. Counted from the planned instants, it would be
    up to 0.9 ms longer (here 0.1 and 0.5 ms: 6 % on the mean of 5.23 ms)."""
    fn, xi, rate = 80.0, 0.7, 1000.0
    hold = 0.1003
    plan = step.plan({"amplitudes_pct": [25], "sample_rate_hz": rate, "hold_s": hold}, INFO, 70)
    t_all, u_all = plan.actions[0].waveform.samples(rate)
    changes = np.flatnonzero(np.diff(u_all) != 0) + 1  # the samples where a new level starts

    def out(t, u):
        y = np.zeros_like(t)
        for j in changes:
            y += (u_all[j] - u_all[j - 1]) * second_order_step(t - t_all[j], fn, xi)
        return y

    res = step.evaluate([rec_from(plan.actions[0], spool=out)], plan, INFO)
    assert res.characteristics["t90_ms_a25"] == pytest.approx(analytic_t90_ms(fn, xi), rel=0.001)


@pytest.mark.parametrize("rate_hz", RATES_HZ)
def test_frequency_evaluation_divides_the_dac_hold_out_at_every_rate(rate_hz):
    """A second-order valve (f_n 20 Hz) driven through the DAC's hold at 1, 5 and 20 kHz:
    f−90 within 0.5 % of f_n at each rate. The sweep's middle point is f_n itself (21
    log-spaced points from f_n/2 to 2 f_n), where the phase is −90° exactly, so the grid's
    interpolation adds nothing; the hold's own lag at 1 kHz, 7.2° at 40 Hz, would move
    f−90 by about 4 % were it not divided out."""
    fn, xi = 20.0, 0.6
    T = 1 / (2 * math.pi * fn)
    tf = signal.lti([1.0], [T * T, 2 * xi * T, 1.0])
    params = {
        "amplitudes_pct": [5],
        "f_start_hz": fn / 2,
        "f_stop_hz": 2 * fn,
        "points": 21,
        "sample_rate_hz": rate_hz,
    }
    plan = frequency.plan(params, INFO, 70)
    recs = []
    for a in plan.actions:
        f = a.waveform.frequency_hz
        _, hj = signal.freqresp(tf, [2 * np.pi * f])
        held = hj[0] * frequency_module.zero_order_hold(f, rate_hz)

        def spool(t, u, held=held, f=f, amp=a.waveform.amplitude):
            return amp * abs(held) * np.sin(2 * np.pi * f * t + np.angle(held))

        recs.append(rec_from(a, spool=spool))
    res = frequency.evaluate(recs, plan, INFO)
    assert res.characteristics["f_minus90deg_hz_a5"] == pytest.approx(fn, rel=REL)


def test_the_hold_is_the_sinc_and_half_a_sample():
    """sin(πfT)/(πfT)·e^(−jπfT) against the held samples' own fundamental: the phasor of
    a sine's samples, each held for T, computed on a fine grid (1000 points a sample, at
    the middles of its 1 µs cells: a midpoint rule, exact to (1 µs)²)."""
    f, rate = 37.0, 1000.0
    fine = (np.arange(1_000_000) + 0.5) * 1e-6  # 37 whole periods
    held = np.sin(2 * np.pi * f * np.floor(fine * rate + 1e-9) / rate)
    from procedures.analysis import harmonic

    x = harmonic(fine, held, f)
    assert x == pytest.approx(frequency_module.zero_order_hold(f, rate), abs=2e-5)


# ---- on the twin device ------------------------------------------------------------------
#: a linear spool: no play or bias, v_max (1000/s) far above what a 10 % step asks
LINEAR = ValveParams(
    natural_frequency_hz=80.0,
    damping=0.7,
    stroke_time_ms=1.0,
    rated_flow_lpm=40.0,
    rated_dp_bar=70.0,
    hysteresis_pct=0.0,
    threshold_pct=0.0,
)
SERVO_INFO = ValveInfo.from_catalogue(load_valve("example-servo-40"))


def _measure(valve, proc, params):
    with TwinDevice(valve, RigProfile(noise=False)) as d:
        return run(proc, params, d, SERVO_INFO, 70).characteristics


def test_t90_on_the_twin_does_not_depend_on_the_rate():
    """The linear twin's 10 % step at 1, 5 and 20 kHz: t90 within 0.5 % of the analytic
    second-order t90 at every rate, and the procedure's truth (the twin's own) within
    0.5 % of it too. Measured: within 0.05 %; the spool transducer's 16-bit ADC and the
    fixed-step solver (at 50 µs for 20 kHz, 100 µs else) are what remains."""
    expected = analytic_t90_ms(80.0, 0.7)
    got = [
        _measure(LINEAR, step, {"amplitudes_pct": [10], "sample_rate_hz": r})["t90_ms_a10"]
        for r in RATES_HZ
    ]
    for g in got:
        assert g == pytest.approx(expected, rel=REL)
    assert step.true_value("t90_ms_a10", LINEAR, 70) == pytest.approx(expected, rel=REL)


def test_the_servovalves_t90_across_rates_is_its_truth():
    """The catalogue servovalve as it is (play, velocity limit at full stroke): t90 at
    ±25 % and ±100 % at 1, 5 and 20 kHz within 0.5 % of one another and of the truth the
    known-answer checks use (the linear join read 6.44, 6.87 and 6.95 ms at ±100 %)."""
    valve = from_catalogue("example-servo-40")
    for amp in (25, 100):
        truth = step.true_value(f"t90_ms_a{amp}", valve, 70)
        got = [
            _measure(valve, step, {"amplitudes_pct": [amp], "sample_rate_hz": r})[f"t90_ms_a{amp}"]
            for r in RATES_HZ
        ]
        assert (max(got) - min(got)) / truth < REL, got
        for g in got:
            assert g == pytest.approx(truth, rel=REL)


@pytest.mark.slow
def test_f90_on_the_twin_does_not_depend_on_the_rate():
    """A linear twin with f_n 30 Hz (so that 1 kHz carries the sweep at ≥ 20 samples a
    period): f−90 at 1, 5 and 20 kHz within 0.5 % of f_n — the second-order phase is −90°
    at f_n — and the truth too. Before the hold was divided out: 28.1, 29.6 and 29.9 Hz.
    The images of the held sine (at k·rate ± f) pass the spool attenuated by (f_n/rate)²
    and alias back onto f: at 1 kHz about 1e-3 of the response, 0.1° of phase."""
    valve = LINEAR.replace(natural_frequency_hz=30.0, stroke_time_ms=20.0)
    params = {"amplitudes_pct": [5], "f_start_hz": 3, "f_stop_hz": 50, "points": 12}
    got = [
        _measure(valve, frequency, {**params, "sample_rate_hz": r})["f_minus90deg_hz_a5"]
        for r in RATES_HZ
    ]
    for g in got:
        assert g == pytest.approx(30.0, rel=REL)
    assert frequency.true_value("f_minus90deg_hz_a5", valve, 70) == pytest.approx(30.0, rel=REL)
