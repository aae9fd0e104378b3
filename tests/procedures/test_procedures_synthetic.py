"""Evaluations on synthetic recordings with known answers (no twin involved)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import synthetic_recording as rec_from
from scipy import signal

from procedures import PROCEDURES
from procedures import frequency as frequency_module
from procedures.analysis import harmonic
from procedures.base import ValveInfo
from procedures.step import LEVELS

flow, frequency, leakage, pressure, step, threshold = (
    PROCEDURES[n] for n in ("flow", "frequency", "leakage", "pressure", "step", "threshold")
)

INFO = ValveInfo(
    rated_flow_lpm=40.0,
    rated_dp_bar=70.0,
    max_pressure_bar=350.0,
    figures={"frequency_response": [{"amplitude_pct": 5, "f_minus90deg_hz": 100}]},
)
RNG = np.random.default_rng(1)


def test_harmonic_recovers_amplitude_and_phase_despite_offset_drift_and_noise():
    f = 13.0
    t = np.arange(0, 10 / f, 1e-4)
    x = 0.7 * np.sin(2 * np.pi * f * t - 0.9) + 3.0 + 0.5 * t + RNG.normal(0, 0.01, t.size)
    h = harmonic(t, x, f)
    # noise 0.01 over 7700 samples: amplitude standard error ~1.6e-4 → 0.1 % is > 5 σ
    assert abs(h) == pytest.approx(0.7, rel=1e-3)
    assert math.degrees(np.angle(h)) == pytest.approx(math.degrees(-0.9), abs=0.05)


def _loop_flow(h, b, o, g, noise=0.02, lsb=0.0):
    """A piecewise-linear valve: input play of width h, null bias b, lap o (all in %),
    gain g l/min per %: q = g·(s − o) beyond the lap, s = u_eff − b."""

    def q(t, u):
        up = np.gradient(u) >= 0
        ue = u * 100 - np.where(up, h / 2, -h / 2) - b
        out = np.where(ue > o, g * (ue - o), np.where(ue < -o, g * (ue + o), 0.0))
        out = out + RNG.normal(0, noise, out.size)
        return np.round(out / lsb) * lsb if lsb else out

    return q


@pytest.mark.parametrize("h, b, o", [(0.5, 0.3, 0.0), (1.2, -0.4, 2.0), (0.2, 0.0, -0.5)])
def test_flow_evaluation_finds_known_hysteresis_bias_and_lap(h, b, o):
    plan = flow.plan({"ramp_time_s": 40}, INFO, 70)
    g = 0.4
    if o < 0:  # underlap: doubled gain within ±|o|, as both edge pairs pass flow there
        base = _loop_flow(h, b, 0.0, g)

        def qfun(t, u):
            q = base(t, u)
            ue = u * 100 - np.where(np.gradient(u) >= 0, h / 2, -h / 2) - b
            inner = np.abs(ue) < -o
            return np.where(inner, 2 * g * ue, q + np.sign(ue) * g * (-o))
    else:
        qfun = _loop_flow(h, b, o, g)
    res = flow.evaluate([rec_from(plan.actions[0], flow=qfun)], plan, INFO)
    c = res.characteristics
    assert c["hysteresis_pct"] == pytest.approx(h, abs=0.05)
    assert c["null_bias_pct"] == pytest.approx(b, abs=0.02)
    assert c["overlap_pct"] == pytest.approx(o, abs=0.05)
    assert c["flow_gain_pos_lpm_per_pct"] == pytest.approx(g, rel=0.005)
    assert c["polarity"] == 1.0
    assert c["symmetry_pct"] < 0.5


def test_flow_evaluation_survives_quantisation_and_reversed_polarity():
    plan = flow.plan({"ramp_time_s": 40}, INFO, 70)
    q = _loop_flow(0.4, 0.1, 0.0, 0.4, lsb=0.05)
    res = flow.evaluate([rec_from(plan.actions[0], flow=lambda t, u: -q(t, u))], plan, INFO)
    assert res.characteristics["polarity"] == -1.0
    assert res.characteristics["hysteresis_pct"] == pytest.approx(0.4, abs=0.05)


def test_flow_normalises_to_rated_pressure_drop():
    """At half the rated drop the √ law scales the measured flow by √2."""
    plan = flow.plan({"ramp_time_s": 10}, INFO, 35)
    q = _loop_flow(0.0, 0.0, 0.0, 0.4 / math.sqrt(2), noise=0.0)
    res = flow.evaluate(
        [rec_from(plan.actions[0], flow=q, p_p=np.full(1, 35.0), p_a=17.5, p_b=17.5)], plan, INFO
    )
    assert res.characteristics["rated_flow_pos_lpm"] == pytest.approx(40.0, rel=1e-3)


def test_dead_valve_gives_missing_characteristics_not_exceptions():
    plan = flow.plan({}, INFO, 70)
    dead = lambda t, u: RNG.normal(0, 0.02, t.size)  # noqa: E731
    res = flow.evaluate([rec_from(plan.actions[0], flow=dead)], plan, INFO)
    assert all(v is None for v in res.characteristics.values())
    assert "no flow response" in res.notes["hysteresis_pct"]
    p_plan = pressure.plan({}, INFO, 70)
    res = pressure.evaluate([rec_from(p_plan.actions[0])], p_plan, INFO)
    assert res.characteristics["pressure_gain_pct_per_pct"] is None
    s_plan = step.plan({}, INFO, 70)
    recs = [rec_from(a, spool=lambda t, u: RNG.normal(0, 1e-4, t.size)) for a in s_plan.actions]
    res = step.evaluate(recs, s_plan, INFO)
    assert res.characteristics["t90_ms_a100"] is None
    th_plan = threshold.plan({}, INFO, 70)
    res = threshold.evaluate([rec_from(th_plan.actions[0], spool=np.zeros(1) + 0.1)], th_plan, INFO)
    assert res.characteristics["threshold_pct"] is None


def _bode_recs(plan, tf, noise=1e-4):
    """The steady response of ``tf`` to each sine as a DAC puts it out: its samples held
    for a sample period (sinc amplitude, half a sample's delay), the evaluation's model of
    the command the valve gets."""
    recs = []
    for a in plan.actions:
        f = a.waveform.frequency_hz
        _, hj = signal.freqresp(tf, [2 * np.pi * f])
        hj = hj * frequency_module.zero_order_hold(f, a.sample_rate_hz)
        amp = a.waveform.amplitude

        def out(t, u, hj=hj[0], f=f, amp=amp):
            y = amp * abs(hj) * np.sin(2 * np.pi * f * t + np.angle(hj))
            return y + RNG.normal(0, noise, t.size)

        recs.append(rec_from(a, spool=out))
    return recs


def test_frequency_evaluation_against_an_analytic_second_order_system():
    fn, xi = 100.0, 0.6
    T = 1 / (2 * np.pi * fn)
    tf = signal.lti([1.0], [T * T, 2 * xi * T, 1.0])
    plan = frequency.plan({"amplitudes_pct": [5], "f_start_hz": 5, "f_stop_hz": 400}, INFO, 70)
    res = frequency.evaluate(_bode_recs(plan, tf), plan, INFO)
    r2 = 1 - 2 * xi**2 + math.sqrt((1 - 2 * xi**2) ** 2 + 1)
    # linear interpolation on a 25-point log grid (steps of 19 %): 1 % tolerance
    assert res.characteristics["f_minus90deg_hz_a5"] == pytest.approx(fn, rel=0.01)
    assert res.characteristics["f_minus3db_hz_a5"] == pytest.approx(fn * math.sqrt(r2), rel=0.01)


def test_frequency_not_reached_is_reported_not_invented():
    tf = signal.lti([1.0], [1 / (2 * np.pi * 20.0), 1.0])  # first order: never −90°
    plan = frequency.plan({"amplitudes_pct": [5], "f_start_hz": 1, "f_stop_hz": 200}, INFO, 70)
    res = frequency.evaluate(_bode_recs(plan, tf), plan, INFO)
    assert res.characteristics["f_minus90deg_hz_a5"] is None
    assert "not reached in 1–200 Hz" in res.notes["f_minus90deg_hz_a5"]
    assert res.characteristics["f_minus3db_hz_a5"] == pytest.approx(20.0, rel=0.01)


def test_step_evaluation_on_a_first_order_response():
    tau = 0.004
    plan = step.plan({"amplitudes_pct": [50]}, INFO, 70)
    a = plan.actions[0]
    hold = plan.params["hold_s"]

    def out(t, u):
        y = np.zeros_like(t)
        levels = [0.5 * v for v in LEVELS]  # 0 → −A → 0 → +A → 0 → −A → 0
        for k in range(1, len(levels)):
            sel = t >= k * hold
            y[sel] += (levels[k] - levels[k - 1]) * (1 - np.exp(-(t[sel] - k * hold) / tau))
        return y

    res = step.evaluate([rec_from(a, spool=out)], plan, INFO)
    # first order: t90 = τ·ln 10, t99 = τ·ln 100; sampling at 10 kHz: 0.05 ms resolution
    assert res.characteristics["t90_ms_a50"] == pytest.approx(tau * math.log(10) * 1e3, abs=0.05)
    assert res.characteristics["t100_ms_a50"] == pytest.approx(tau * math.log(100) * 1e3, abs=0.05)
    # no overshoot; 1e-4 % allows for the final value being a mean over the tail
    assert res.characteristics["overshoot_pct_a50"] == pytest.approx(0.0, abs=1e-4)
    assert res.characteristics["settling_ms_a50"] == pytest.approx(
        tau * math.log(20) * 1e3, abs=0.15
    )


def test_leakage_and_pressure_on_known_curves():
    plan = leakage.plan({}, INFO, 100)
    peak = lambda t, u: 0.2 + 0.8 / (1 + ((u * 100 - 0.5) / 2) ** 2)  # noqa: E731
    res = leakage.evaluate([rec_from(plan.actions[0], tank_flow=peak, p_p=100.0)], plan, INFO)
    assert res.characteristics["leakage_max_signal_pct"] == pytest.approx(0.5, abs=0.1)
    assert res.characteristics["leakage_max_lpm"] == pytest.approx(1.0, rel=0.01)
    # at the valve's null (the peak's command, 0.5 %), the default; at zero command, at: zero
    assert res.characteristics["leakage_null_lpm"] == pytest.approx(peak(0, 0.005), rel=0.01)
    assert res.curves["null_pct"] == pytest.approx(0.5, abs=0.05)
    z_plan = leakage.plan({"at": "zero"}, INFO, 100)
    z = leakage.evaluate([rec_from(z_plan.actions[0], tank_flow=peak, p_p=100.0)], z_plan, INFO)
    assert z.characteristics["leakage_null_lpm"] == pytest.approx(peak(0, 0.0), rel=0.01)

    p_plan = pressure.plan({}, INFO, 100)
    k, b = 50.0, 0.2  # % of p_s per % signal, bias %

    def dp(u):
        return np.clip(k * (u * 100 - b), -100, 100)

    res = pressure.evaluate(
        [
            rec_from(
                p_plan.actions[0],
                p_p=100.0,
                p_a=lambda t, u: 50 + dp(u) / 2,
                p_b=lambda t, u: 50 - dp(u) / 2,
            )
        ],
        p_plan,
        INFO,
    )
    assert res.characteristics["pressure_gain_pct_per_pct"] == pytest.approx(k, rel=0.01)
    assert res.characteristics["null_bias_pct"] == pytest.approx(b, abs=0.005)
    assert res.characteristics["pressure_sum_null_pct"] == pytest.approx(100.0, abs=0.1)
