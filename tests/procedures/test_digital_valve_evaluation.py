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
from procedures.step import LEVELS, OUT_OF_NULL

OUT_OF_NULL_UP = OUT_OF_NULL[0]  # the edge 0 → +A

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


def _play(u: np.ndarray, width: float) -> np.ndarray:
    """A play (backlash) of ``width`` on ``u``: the output follows the input only once the
    input has crossed the play since its last reversal (starting centred)."""
    y = np.empty_like(u)
    pos = float(u[0])
    for i, x in enumerate(u):
        pos = min(max(pos, x - width / 2), x + width / 2)
        y[i] = pos
    return y


def test_a_threshold_is_read_from_where_a_digital_valve_took_each_increment():
    """A valve with a play of 0.05 % of signal that takes every increment of its
    staircase 12 ms after the plan (a 10 ms SYNC and its bus) and follows its held
    setpoint with a 2 ms lag: after a reversal, the increment that moves it is the play's
    0.05 % (to the 0.01 % staircase's resolution), and each increment's change is the
    part past the play. Read from the plan instead, each 30 ms step's window (its last
    20 ms) holds up to 4 ms of the previous increment's output, which flattens the
    changes and reads the threshold an increment late. The stream's 2 ms SYNC samples
    the plan's 1 ms transitions: a level may start with a part-way setpoint, which ends
    the previous step's window (``held_until``)."""
    width, late, tau = 0.0005, 0.012, 0.002
    threshold = PROCEDURES["threshold"]
    params = {"resolution_pct": 0.01, "max_step_pct": 0.2, "sensitivity_max_pct": 0.05}
    plan = threshold.plan(params, INFO, 70)
    a = plan.actions[0]

    def held(t, u):  # the planned command, taken 12 ms late, held in 2 ms SYNC stairs
        sync = 0.002
        k = np.clip(np.searchsorted(t, np.floor((t - late) / sync) * sync), 0, t.size - 1)
        return np.where(t >= late, u[k], u[0])

    def spool(t, u):
        y = _play(held(t, u), width)
        alpha = 1 - math.exp(-(t[1] - t[0]) / tau)
        return signal.lfilter([alpha], [1, alpha - 1], y, zi=[y[0] * (1 - alpha)])[0]

    res = threshold.evaluate([_digital(rec_from(a, command=held, spool=spool))], plan, INFO)
    assert res.characteristics["threshold_pct"] == pytest.approx(100 * width)
    assert res.characteristics["response_sensitivity_pct"] == pytest.approx(0.01)
    # each increment's change past the play, to its lag's remnant 10 ms (5 τ) into the
    # window: e^-5 = 0.7 % of the 0.01 % increment
    for name in ("reversal down", "reversal up"):
        c = res.curves[name]
        expected = np.maximum(0.0, c["delta_pct"] / 100 - width)
        assert np.allclose(c["change"], expected, atol=1e-6), (name, c["change"] - expected)
    # the valve's own samples of its spool, every 2 ms, read instead of the DAQ's: the
    # same figures (the spool is settled over each window)
    sampled = _digital(rec_from(a, command=held, spool=spool))
    every = round(0.002 * a.sample_rate_hz)
    sampled.native = {"spool": (sampled.t[::every], sampled["spool"][::every])}
    own = threshold.evaluate([sampled], plan, INFO)
    for name in ("threshold_pct", "response_sensitivity_pct"):
        assert own.characteristics[name] == pytest.approx(res.characteristics[name]), name
    # the same recording read from the planned instants, as a DAC-driven valve's: one
    # increment late
    dac = threshold.evaluate([rec_from(a, command=held, spool=spool)], plan, INFO)
    assert dac.characteristics["threshold_pct"] == pytest.approx(100 * width + 0.01)


def test_the_uncertainty_reevaluates_the_valves_own_samples_with_its_channels_errors():
    """The uncertainty's re-evaluations read a channel with its transducer's error and
    fresh noise: the valve's own samples of that channel (``Recording.native``, which
    the threshold reads) get the same, or a digital valve's threshold would show no
    spool term in its budget."""
    from procedures.uncertainty import noisy, shifted

    plan = PROCEDURES["threshold"].plan({}, INFO, 70)
    rec = _digital(rec_from(plan.actions[0]))
    tn = rec.t[::4]
    rec.native = {"spool": (tn, np.full(tn.size, 0.1))}
    moved = shifted(rec, "spool", 0.01, 0.002)
    assert np.allclose(moved.native["spool"][1], 0.1 * 1.01 + 0.002)
    assert moved.native["spool"][0] is tn
    drawn = noisy(rec, {"spool": 1e-3}, np.random.default_rng(3))
    dev = drawn.native["spool"][1] - 0.1
    assert dev.size == tn.size and 0.8e-3 < float(np.std(dev)) < 1.2e-3  # fresh, of s
    assert np.array_equal(rec.native["spool"][1], np.full(tn.size, 0.1))  # not in place


def _lagged_steps(lateness_s, reported_after_s=()):
    """A ±50 % step plan and the signals of a digital valve that takes level k
    ``lateness_s[k-1]`` after the plan and follows as a 4 ms first-order lag; its recorded
    command reports level k ``reported_after_s[k-1]`` later still (an answer lost at the
    edge): (plan, action, held command, spool, instants taken, τ)."""
    tau = 0.004
    plan = step.plan({"amplitudes_pct": [50]}, INFO, 70)
    a = plan.actions[0]
    hold = plan.params["hold_s"]
    levels = [0.5 * v for v in LEVELS]
    took = [k * hold + lateness_s[k - 1] for k in range(1, len(levels))]
    seen = [
        t + (reported_after_s[k] if k < len(reported_after_s) else 0.0) for k, t in enumerate(took)
    ]

    def held(t, u):
        k = np.searchsorted(np.asarray(seen), t, side="right")
        return np.asarray(levels)[k]

    def out(t, u):
        y = np.zeros_like(t)
        for k in range(1, len(levels)):
            sel = t >= took[k - 1]
            y[sel] += (levels[k] - levels[k - 1]) * (1 - np.exp(-(t[sel] - took[k - 1]) / tau))
        return y

    return plan, a, held, out, took, tau


def _late_steps(lateness_s, reported_after_s=()):
    """:func:`_lagged_steps` recorded and evaluated: (result, τ)."""
    plan, a, held, out, _, tau = _lagged_steps(lateness_s, reported_after_s)
    rec = _digital(rec_from(a, command=held, spool=out))
    return step.evaluate([rec], plan, INFO), tau


def test_a_level_a_digital_valve_took_late_ends_where_it_took_the_next():
    """Levels taken 3–15.5 ms late, each by its own amount (a stalled stream): each edge's
    new level is read up to where the valve took the next one, so the edge taken 15.5 ms
    late is not read into the next level's return (its change was read 2/3 of the step's,
    and t90 short, when the level was taken to end a hold after its own edge)."""
    res, tau = _late_steps([0.003, 0.003, 0.0155, 0.0016, 0.0034, 0.0005])
    assert res.characteristics["t90_ms_a50"] == pytest.approx(tau * math.log(10) * 1e3, abs=0.1)
    assert "t90_ms_a50" not in res.notes


def test_a_step_whose_first_answer_shows_the_spool_moving_is_left_out():
    """The answer before the one that first holds the new setpoint was lost: the valve took
    the step up to a SYNC period before that answer, whose spool has moved already (6 %
    of the step, 1 ms into a 4 ms lag). Such an edge's instant is not known: it is left
    out, the other step out of null gives t90, and the note says one of two was."""
    res, tau = _late_steps([0.00305] * 6, reported_after_s=[0, 0, 0, 0, 0.001, 0])
    assert res.characteristics["t90_ms_a50"] == pytest.approx(tau * math.log(10) * 1e3, abs=0.1)
    assert res.notes["t90_ms_a50"].startswith("1 of the 2 steps out of null left out")
    both, _ = _late_steps([0.00305] * 6, reported_after_s=[0, 0, 0.001, 0, 0.001, 0])
    assert both.characteristics["t90_ms_a50"] is None  # none known: not measured
    assert both.notes["t90_ms_a50"].startswith("2 of the 2 steps out of null left out")


def _answered(rec, times):
    """``rec`` as a digital valve's: its spool sampled at ``times`` (its answers), the
    DAQ's spool the driver's monotone cubic joining them (devices/canopen/driver.py)."""
    from devices.canopen.driver import CanopenRig

    own = np.interp(times, rec.t, rec["spool"])
    rec.native = {"spool": (times, own)}
    counts = np.round(own * 16384).astype(int)  # the TPDO's INTEGER16, 100 % = 16384
    rec.data["spool"] = CanopenRig._spool(rec.t, times, list(counts))
    return rec


def test_a_crossing_across_a_gap_in_the_valves_samples_is_left_out():
    """The valve's answers every 2 ms, but none for 6 ms across the 90 % crossing of the
    step 0 → +A (its bench's SYNC stream paused): the cubic joining the samples either
    side does not know that crossing to its stated 0.17 ms, so the edge's t90 is left
    out, named in a note, and t90 is the other step's, which the 2 ms answers give to
    0.1 ms of τ·ln 10."""
    plan, a, held, out, took, tau = _lagged_steps([0.0] * (len(LEVELS) - 1))
    hold = plan.params["hold_s"]

    # every 2 ms, and at each instant the valve took a level: the answer to the SYNC
    # after a setpoint is dated where the valve applied it (docs/canopen.md, "Timing")
    times = np.union1d(np.arange(0.0, len(LEVELS) * hold, 0.002) + 0.0007, took)
    t90 = tau * math.log(10)
    up = OUT_OF_NULL_UP * hold + t90  # the crossing of the step 0 → +A
    gap = (times > up - 0.003) & (times < up + 0.001)  # two answers lost
    rec = _answered(_digital(rec_from(a, command=held, spool=out)), times[~gap])
    res = step.evaluate([rec], plan, INFO)
    assert res.characteristics["t90_ms_a50"] == pytest.approx(t90 * 1e3, abs=0.1)
    note = res.notes["t90_ms_a50"]
    assert note.startswith("1 of the 2 steps out of null left out") and "6.0 ms apart" in note
    edges = res.curves["a50"]["edges"]
    assert np.isnan(edges[OUT_OF_NULL_UP - 1]["t90_ms"])
    # the other step's crossing in a gap too: t90 not measured, and the note says why
    # (what the CANopen agreement test skips on)
    down = OUT_OF_NULL[1] * hold + t90
    lost = gap | ((times > down - 0.003) & (times < down + 0.001))
    rec = _answered(_digital(rec_from(a, command=held, spool=out)), times[~lost])
    none = step.evaluate([rec], plan, INFO)
    assert none.characteristics["t90_ms_a50"] is None
    assert none.notes["t90_ms_a50"].startswith("2 of the 2 steps out of null left out")
    assert "median spacing" in none.notes["t90_ms_a50"]
    # the same answers without the gap: both steps, no note (how far off a crossing
    # read across a gap can be: the next test's figures)
    whole = step.evaluate(
        [_answered(_digital(rec_from(a, command=held, spool=out)), times)], plan, INFO
    )
    assert whole.characteristics["t90_ms_a50"] == pytest.approx(t90 * 1e3, abs=0.1)
    assert "t90_ms_a50" not in whole.notes


def test_the_gap_factor_bounds_the_joined_crossings_error():
    """The premise of ``GAP_FACTOR``: the twin's own 100 % step response (its full model,
    tests' catalogue valve), sampled as a stream of answers 0.6–4.2 ms apart (2 ms
    nominal, with the gaps of an uneven SYNC stream), joined by the driver's monotone
    cubic, with an answer at the edge (the node dates the answer after a setpoint where
    it took it): wherever the samples either side of the 90 % crossing are at most 1.25
    × their median spacing apart, t90 is read within 0.18 ms of the continuous
    response's (the largest of 9000 such draws was 0.171 ms)."""
    from scipy.interpolate import PchipInterpolator

    from procedures.step import (
        GAP_FACTOR,
        OUT_OF_NULL,
        TRUTH_HORIZON_S,
        edge_figures,
        realised_steps,
    )
    from twin.catalogue import from_catalogue

    t, y = realised_steps(from_catalogue("example-servo-40"), 1.0, 210.0)[:2]
    t_edge = OUT_OF_NULL[0] * TRUTH_HORIZON_S
    sel = (t >= t_edge - 0.05) & (t < t_edge + 0.1)
    t, y = t[sel] - t_edge, y[sel]
    true = edge_figures(t, y, 0.0, 0.1)["t90_ms"]
    grid = np.arange(-0.02, 0.1, 1e-4)  # a 10 kHz DAQ's instants
    rng = np.random.default_rng(7)
    errors, kept = [], 0
    for _ in range(400):
        gaps = rng.choice([1.0, 1.0, 1.0, 0.5, 1.5, 2.0], 120)  # in SYNC periods
        spacing = 0.002 * gaps * rng.uniform(0.6, 1.4, 120)
        ts = -0.05 + rng.uniform(0, 0.002) + np.cumsum(spacing)
        ts = np.union1d(ts[ts < 0.1], [0.0])
        joined = PchipInterpolator(ts, np.interp(ts, t, y), extrapolate=False)(grid)
        ok = np.isfinite(joined)
        got = edge_figures(grid[ok], joined[ok], 0.0, 0.1)["t90_ms"]
        j = int(np.searchsorted(ts, got * 1e-3))
        if ts[j] - ts[j - 1] <= GAP_FACTOR * float(np.median(np.diff(ts))):
            kept += 1
            errors.append(got - true)
    assert kept > 100  # the bound is tested on enough crossings
    assert np.abs(errors).max() < 0.18
