"""Evaluations of a digital valve's recordings (``device["command_dac"]`` false: the
recorded command is the setpoint the valve held, from the instant it held it, not a
DAC's output): synthetic recordings with known answers. The step's edge is where the
valve took it, the frequency response has no DAC hold to divide out, and a jump of the
setpoint (a valve that took its stream late, then at once) is no point of the static
flow curve."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import synthetic_recording as rec_from
from scipy import signal

from procedures import PROCEDURES
from procedures.base import ValveInfo, chain_lag_s, quasi_static
from procedures.step import LEVELS

flow, frequency, step = (PROCEDURES[n] for n in ("flow", "frequency", "step"))
INFO = ValveInfo(
    rated_flow_lpm=40.0,
    rated_dp_bar=70.0,
    max_pressure_bar=350.0,
    figures={"frequency_response": [{"amplitude_pct": 5, "f_minus90deg_hz": 100}]},
)
DIGITAL = {"kind": "canopen", "command_dac": False}


def _digital(rec):
    rec.device = dict(DIGITAL)
    return rec


def test_a_step_counts_from_when_the_valve_took_it():
    """The valve takes each step 7.3 ms after the plan (its SYNC grid and the bus) and
    answers it as a first-order lag of 4 ms: t90 = τ·ln 10 from the taken edge, to the
    10 kHz sampling's 0.1 ms; counted from the plan instead it would read 7.3 ms more."""
    tau, late = 0.004, 0.0073
    plan = step.plan({"amplitudes_pct": [50]}, INFO, 70)
    a = plan.actions[0]
    hold = plan.params["hold_s"]
    levels = [0.5 * v for v in LEVELS]

    def held(t, u):
        k = np.clip(np.floor((t - late) / hold).astype(int), 0, len(levels) - 1)
        return np.asarray(levels)[np.where(t >= late, k, 0)]

    def out(t, u):
        y = np.zeros_like(t)
        for k in range(1, len(levels)):
            sel = t >= k * hold + late
            y[sel] += (levels[k] - levels[k - 1]) * (1 - np.exp(-(t[sel] - k * hold - late) / tau))
        return y

    res = step.evaluate([_digital(rec_from(a, command=held, spool=out))], plan, INFO)
    assert res.characteristics["t90_ms_a50"] == pytest.approx(tau * math.log(10) * 1e3, abs=0.1)
    # the same recording as a DAC's: the edge at the plan, the valve's lateness in t90
    dac = step.evaluate([rec_from(a, command=held, spool=out)], plan, INFO)
    assert dac.characteristics["t90_ms_a50"] == pytest.approx(
        (tau * math.log(10) + late) * 1e3, abs=0.1
    )


def test_a_digital_valves_frequency_response_has_no_dac_hold_divided_out():
    """A second-order valve (f_n 100 Hz, ξ 0.6) answering the recorded command itself
    (no DAC between): its f−90 is f_n, to the 25-point grid's 1 %."""
    fn, xi = 100.0, 0.6
    T = 1 / (2 * np.pi * fn)
    tf = signal.lti([1.0], [T * T, 2 * xi * T, 1.0])
    plan = frequency.plan({"amplitudes_pct": [5], "f_start_hz": 5, "f_stop_hz": 400}, INFO, 70)
    recs = []
    for a in plan.actions:
        f = a.waveform.frequency_hz
        _, hj = signal.freqresp(tf, [2 * np.pi * f])
        amp = a.waveform.amplitude

        def out(t, u, hj=hj[0], f=f, amp=amp):
            return amp * abs(hj) * np.sin(2 * np.pi * f * t + np.angle(hj))

        recs.append(_digital(rec_from(a, spool=out)))
    res = frequency.evaluate(recs, plan, INFO)
    assert res.characteristics["f_minus90deg_hz_a5"] == pytest.approx(fn, rel=0.01)


def _sweep(stalls_s: tuple[float, ...], stall_s: float = 0.12):
    """A flow sweep's recording whose command is a 10 ms staircase of a ±100 % triangle
    (4 s per ramp), held over each stall and caught up at once after it; the flow
    follows the held command through the spool's lag with 0.2 % of signal hysteresis."""
    plan = flow.plan({"amplitude_pct": 100, "ramp_time_s": 4}, INFO, 70)
    a = plan.actions[0]
    t, u = a.waveform.samples(a.sample_rate_hz)
    period = 0.01
    k = np.floor(t / period) * period
    for s in stalls_s:
        k = np.where((k >= s) & (k < s + stall_s), s, k)
    held = np.interp(k, t, u)
    rec = _digital(rec_from(a, command=held, p_a=35.0, p_b=35.0))
    # the valve's flow: behind the held command by the lag the evaluation corrects (the
    # spool's, from INFO's Bode figure), ±0.1 % of signal backlash on the sweep
    lag = chain_lag_s(rec, INFO)
    a_ = math.exp(-(t[1] - t[0]) / lag)  # the first-order lag, exact for held samples
    x = signal.lfilter([0.0, 1 - a_], [1, -a_], held)
    rec.data["flow"] = 40.0 * np.clip(x - 0.001 * np.sign(np.gradient(u)), -1, 1)
    return plan, rec


def test_the_stalls_jumps_are_left_out_of_the_static_curve():
    """Ten stalls of 120 ms on a 50 %/s sweep: each catch-up is a jump of 6 % that the
    mask finds (and nothing else: a stall-free staircase has none), and the hysteresis
    read with them left out is the one read without stalls, to 0.05 % of signal (the
    10 ms staircase's 0.5 % stairs are resolved in the 0.1 % bins the evaluation
    uses, and the stalls take 15 % of the samples out)."""
    plan, clean = _sweep(())
    # the slow cycles the evaluation reads (the approach and the return left out)
    assert quasi_static(flow.slow_cycles(clean, plan.params), 0.04).all()
    t0 = flow.approach_s(plan.params)
    stalls = tuple(t0 + 0.3 + 0.8 * i for i in range(10))
    _, stalled = _sweep(stalls)
    static = quasi_static(flow.slow_cycles(stalled, plan.params), 0.04)
    runs = np.flatnonzero(np.diff(np.concatenate([[1], static.astype(int)])) == -1)
    assert len(runs) == len(stalls)
    ref = flow.evaluate([clean], plan, INFO).characteristics["hysteresis_pct"]
    res = flow.evaluate([stalled], plan, INFO)
    assert "left out (not quasi-static)" in res.notes["hysteresis_pct"]
    assert res.characteristics["hysteresis_pct"] == pytest.approx(ref, abs=0.05)
