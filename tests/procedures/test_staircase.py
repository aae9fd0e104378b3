"""A digital valve's frequency response (procedures/staircase.py) on synthetic valves
whose answers come from an independent reference: a second-order spool discretised
exactly for a held input by scipy (cont2discrete, ZOH) on a 20 µs grid, driven by the
staircase a CiA 408 valve holds (each setpoint from its SYNC, the bench's stream as
devices/canopen/valve.py sends it: paused, then caught up at 1.25 periods a SYNC) and
read at its SYNCs."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import synthetic_recording as rec_from
from scipy import signal

from procedures import PROCEDURES
from procedures import staircase as st
from procedures.analysis import crossing_log
from procedures.base import ValveInfo

frequency = PROCEDURES["frequency"]
FN, XI = 100.0, 0.6  # the synthetic valve's f_n [Hz] and damping
SYNC = 0.002  # the SYNC period [s]
INFO = ValveInfo(
    rated_flow_lpm=40.0,
    rated_dp_bar=70.0,
    max_pressure_bar=350.0,
    figures={"frequency_response": [{"amplitude_pct": 5, "f_minus90deg_hz": FN}]},
)
WN = 2 * math.pi * FN
VALVE = signal.lti([WN**2], [1, 2 * XI * WN, WN**2])
#: f_−3dB of the second order: |H|² = 1/2 at x² = 1 − 2ξ² + √((1 − 2ξ²)² + 1)
F3 = FN * math.sqrt(1 - 2 * XI**2 + math.sqrt((1 - 2 * XI**2) ** 2 + 1))


#: the synthetic stream's clock tick and the reference's grid [s]: every instant on it
#: (SYNCs, pauses), so the reference's hold is exact at any tick
TICK = 20e-6


def _reference(u: np.ndarray, tick: float) -> np.ndarray:
    """The valve's output at each tick for the input ``u`` held over each tick from
    rest: the second order discretised exactly for a held input (scipy's ZOH
    discretisation), filtered; y[k] is the state at tick k, before u[k] acts."""
    num, den, _ = signal.cont2discrete((VALVE.num, VALVE.den), tick, method="zoh")
    out: np.ndarray = signal.lfilter(np.ravel(num), den, u)
    return out


def _stream(duration_s: float, f: float, amp: float, pauses: tuple[float, ...] = ()):
    """The SYNC instants (in ticks), the setpoints held from them and their lags
    (instant less the waveform time each was computed for) of a stream that stops for
    6 ms at each of ``pauses`` [s] and catches up at 1.25 periods a SYNC
    (devices/canopen/valve.py)."""
    sync, stop = round(SYNC / TICK), round(0.006 / TICK)
    at = [round(p / TICK) for p in pauses]
    k, w, ticks, held, lags = 0, -SYNC, [], [], []
    while k * TICK < duration_s:
        k += sum(stop for p in at if p <= k < p + sync)
        t = k * TICK
        w = max(0.0, min(t, w + 1.25 * SYNC))
        ticks.append(k)
        held.append(amp * math.sin(2 * math.pi * f * w))
        lags.append(t - w)
        k += sync
    return np.array(ticks), np.array(held), np.array(lags)


def _recording(action, pauses=()):
    """The action's recording as a digital valve gives it: command and spool on the
    DAQ's grid (held, and joined linearly), its own samples at its SYNCs."""
    wf = action.waveform
    ticks, un, lag = _stream(wf.duration_s, wf.frequency_hz, wf.amplitude, pauses)
    n = ticks[-1] + round(0.01 / TICK)
    k = np.searchsorted(ticks, np.arange(n), side="right") - 1
    ug = np.where(k >= 0, un[np.clip(k, 0, None)], 0.0)
    yg = _reference(ug, TICK)
    tn, yn = ticks * TICK, yg[ticks]  # at each SYNC: before its setpoint acts
    rec = rec_from(action)
    rec.data["command"] = ug[np.clip(np.round(rec.t / TICK).astype(int), 0, n - 1)]
    rec.data["spool"] = np.interp(rec.t, tn, yn)
    rec.native = {"spool": (tn, yn), "command": (tn, un), "command_lag": (tn, lag)}
    rec.device = {"kind": "canopen", "command_dac": False}
    return rec


def _plan():
    return frequency.plan(
        {"amplitudes_pct": [5], "f_start_hz": 5, "f_stop_hz": 200, "points": 25}, INFO, 70
    )


def test_the_replay_is_the_second_orders_exact_response_to_the_staircase():
    """:meth:`SecondOrder.held` against scipy's exact discretisation of the same
    staircase on a 1 µs grid (both exact: to 1e-5 of the amplitude, rounding), and
    against scipy.signal.lsim of it."""
    model = st.SecondOrder(FN, XI, 0.0003, 1.0)
    rng = np.random.default_rng(1)
    ticks = np.cumsum(rng.integers(1500, 3000, 300))  # µs: stairs 1.5–3 ms
    us = 0.05 * np.sin(2 * np.pi * 60 * ticks * 1e-6)
    grid = np.arange(ticks[-1] + 2000)
    k = np.searchsorted(ticks + 300, grid, side="right") - 1  # the delay: 300 µs
    ug = np.where(k >= 0, us[np.clip(k, 0, None)], 0.0)
    got = model.held(ticks * 1e-6, us, ticks * 1e-6)
    assert np.max(np.abs(got - _reference(ug, 1e-6)[ticks])) < 1e-5 * 0.05
    few = slice(0, 20000)  # lsim's Python loop: the first 20 ms of it
    _, yl, _ = signal.lsim(VALVE, ug[few], grid[few] * 1e-6, interp=False)
    inside = ticks[ticks < 20000]
    assert np.max(np.abs(got[: inside.size] - yl[inside])) < 1e-5 * 0.05


def _exact(f: np.ndarray) -> tuple[float | None, float | None]:
    """(f_−3dB, f_−90) the evaluation reads of the valve's exact curve at ``f``: the
    grid's interpolation included, which is no part of what is tested here."""
    _, h = signal.freqresp(VALVE, 2 * np.pi * f)
    phase = np.degrees(np.unwrap(np.angle(h)))
    return crossing_log(f, 20 * np.log10(np.abs(h)), -3.0), crossing_log(f, phase, -90.0)


@pytest.mark.parametrize("pauses", [(), tuple(0.013 + 0.1 * i for i in range(12))])
def test_a_digital_valves_bode_figures_are_its_own(pauses):
    """With the replayed bias of the staircase's images divided out, f_−3dB and f_−90
    are the valve's (as its exact curve reads on the same grid) to 1e-3 — with or
    without pauses of the stream every 0.1 s (their catch-ups left out): the replay of
    a second-order valve is exact, what is left is the fit's convergence (1e-4)."""
    plan = _plan()
    recs = [_recording(a, pauses) for a in plan.actions]
    res = frequency.evaluate(recs, plan, INFO)
    got = res.characteristics
    f3, f90 = _exact(np.array([a.waveform.frequency_hz for a in plan.actions]))
    assert got["f_minus90deg_hz_a5"] == pytest.approx(f90, rel=1e-3), res.notes
    assert got["f_minus3db_hz_a5"] == pytest.approx(f3, rel=1e-3), res.notes
    assert f90 == pytest.approx(FN, rel=0.01) and f3 == pytest.approx(F3, rel=0.01)
    assert "second-order fit (f_n 100 Hz, ξ 0.6)" in res.notes["f_minus90deg_hz_a5"]


def test_the_images_bias_is_within_the_bound_alias_share_states():
    """Read without the replay, the even stream's f_−90 is off by the images' alias
    (1.3 % on a 2 ms SYNC, where the corrected one is exact), and within
    :func:`alias_bounds` of the valve's exact curve; so is each point's phase, within
    asin of :func:`alias_share` (the curve extrapolated past its last point at its last
    slope: a bound for a second order)."""
    plan = _plan()
    recs = [_recording(a) for a in plan.actions]
    pts = [st.sampled(r, "spool", st.settling_s(INFO)) for r in recs]
    assert all(isinstance(p, st.Sampled) for p in pts)
    f = np.array([p.f_hz for p in pts])
    read = np.array([p.ratio() for p in pts])
    _, h = signal.freqresp(VALVE, 2 * np.pi * f)
    mag_db, phase = 20 * np.log10(np.abs(h)), np.degrees(np.unwrap(np.angle(h)))
    share = st.alias_share(f, mag_db, 1 / SYNC)
    assert np.all(np.abs(np.degrees(np.angle(read / h))) <= np.degrees(np.arcsin(share)))
    uncorrected = crossing_log(f, np.degrees(np.unwrap(np.angle(read))), -90.0)
    lo, hi = st.alias_bounds(f, mag_db, phase, 1 / SYNC)["f_minus90deg_hz"]
    _, f90 = _exact(f)
    assert lo <= uncorrected <= hi and abs(uncorrected / f90 - 1) > 0.01


def test_a_pause_and_its_settling_are_left_out_a_steady_delay_is_not():
    """A pause of 6 ms: the samples of its catch-up (lag above the median by more than
    the sine moves in 0.2 ms) and those within the settling after them are out, the
    rest in; the same stream 1 ms late throughout loses the same samples, and none
    without the pause (a steady delay is no disturbance)."""
    f, amp = 31.0, 0.05
    ticks, un, lag = _stream(0.4, f, amp, pauses=(0.2,))
    tn = ticks * TICK
    wf = {"frequency_hz": f, "amplitude": amp}
    settle = st.settling_s(INFO)
    keep = st.undisturbed(tn, un, wf, settle, lag)
    caught_up = tn[np.flatnonzero(lag > 1e-4)]
    assert caught_up.size >= 10  # 6 ms caught up at 0.25 SYNC a SYNC: 12 stairs
    out = tn[~keep]
    assert out.min() == caught_up.min()
    assert out.max() <= caught_up.max() + settle and out.max() > caught_up.max() + settle - SYNC
    assert keep[tn < 0.2].all() and keep[tn > caught_up.max() + settle].all()
    # the same stream held 1 ms late throughout (each setpoint taken 1 ms after its
    # waveform time), pause and all: only the catch-up is out, as above
    late = st.undisturbed(tn + 1e-3, un, wf, settle, lag + 1e-3)
    assert (late == keep).all()
    # and with no pause, all in — by its lags; by its values a steady delay shows
    ticks, un, lag = _stream(0.4, f, amp)
    tn = ticks * TICK
    assert st.undisturbed(tn + 1e-3, un, wf, settle, lag + 1e-3).all()
    assert not st.undisturbed(tn + 1e-3, un, wf, settle).all()


def test_a_point_the_valves_samples_cannot_carry_is_not_measured_nor_a_figure_past_it():
    """Above half the valve's sample rate (250 Hz on 2 ms), or a sine whose stream was
    disturbed at most of its samples: the point is not measured, the curve stops before
    it and a figure beyond it says why."""
    plan = frequency.plan(
        {"amplitudes_pct": [5], "f_start_hz": 5, "f_stop_hz": 400, "points": 12}, INFO, 70
    )
    recs = [_recording(a) for a in plan.actions]
    top = next(r for r in recs if r.waveform["frequency_hz"] >= 250)
    assert "above half the valve's sample rate" in st.sampled(top, "spool", 0.01)
    res = frequency.evaluate(recs, plan, INFO)
    assert max(res.curves["a5"]["f_hz"]) < 250
    assert res.characteristics["f_minus90deg_hz_a5"] == pytest.approx(FN, rel=0.02)
    # a stream paused every 20 ms from 30 Hz up: nothing left of those sines
    recs = [
        _recording(a, tuple(np.arange(0.0, 2.0, 0.02)) if a.waveform.frequency_hz > 30 else ())
        for a in plan.actions
    ]
    res = frequency.evaluate(recs, plan, INFO)
    assert res.characteristics["f_minus90deg_hz_a5"] is None
    assert "not measured: the valve held the sine undisturbed" in res.notes["f_minus90deg_hz_a5"]
