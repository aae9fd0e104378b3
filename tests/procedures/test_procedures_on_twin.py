"""The bench measures what the twin is: twins with known parameters (docs/architecture.md §5
overrides), sensor noise on, measured back through the device protocol."""

from __future__ import annotations

import math

import pytest

from devices.rig import RigProfile
from devices.twin import TwinDevice
from procedures import PROCEDURES
from procedures.base import ValveInfo, run
from twin.valvefile import list_valves, load_valve

flow, frequency, leakage, pressure, step, threshold = (
    PROCEDURES[n] for n in ("flow", "frequency", "leakage", "pressure", "step", "threshold")
)

INFO = ValveInfo.from_catalogue(load_valve("example-servo-40"))


def measure(valve, proc, params=None, supply=70.0):
    with TwinDevice(valve, RigProfile(noise=True, seed=3)) as d:
        return run(proc, params or {}, d, INFO, supply)


# A slow ramp (100 s a sweep, 2 %/s) keeps the dynamic lag's share of the loop width at
# 2·2 %/s·3.5 ms ≈ 0.014 %; at the default 20 s it would be ≈ 0.07 % (see the note in
# procedures/flow.py): the test is about the evaluation, not the ramp rate.
SLOW = {"ramp_time_s": 100}


@pytest.mark.parametrize(
    "over",
    [
        {"hysteresis_pct": 0.6, "threshold_pct": 0.2, "null_bias_pct": 0.4},
        {"hysteresis_pct": 1.5, "threshold_pct": 0.5, "null_bias_pct": -0.7, "overlap_pct": 2.0},
        {"hysteresis_pct": 0.3, "threshold_pct": 0.1, "overlap_pct": -0.5},
    ],
)
def test_flow_measures_hysteresis_bias_and_lap(servo, over):
    c = measure(servo.replace(**over), flow, SLOW).characteristics
    assert c["hysteresis_pct"] == pytest.approx(over["hysteresis_pct"], abs=0.1)
    assert c["null_bias_pct"] == pytest.approx(over.get("null_bias_pct", 0.0), abs=0.05)
    assert c["overlap_pct"] == pytest.approx(over.get("overlap_pct", 0.0), abs=0.3)
    assert c["polarity"] == 1.0


@pytest.mark.parametrize("rated", [12.0, 40.0, 90.0])
def test_flow_measures_rated_flow(servo, rated):
    c = measure(
        servo.replace(rated_flow_lpm=rated, hysteresis_pct=0, threshold_pct=0), flow, SLOW
    ).characteristics
    assert c["rated_flow_pos_lpm"] == pytest.approx(rated, rel=0.005)
    assert c["rated_flow_neg_lpm"] == pytest.approx(rated, rel=0.005)
    assert c["flow_gain_pos_lpm_per_pct"] == pytest.approx(rated / 100, rel=0.01)


def test_weaker_b_edges_lower_both_directions_alike(servo):
    """flow_ratio_b = 0.9: each direction passes one A and one B edge in series
    (P→A, B→T or P→B, A→T), so the loop stays symmetric and the flow falls by
    √2/√(1 + 0.9⁻²) — two orifices in series with the same total drop."""
    v = servo.replace(flow_ratio_b=0.9, hysteresis_pct=0, threshold_pct=0)
    c = measure(v, flow, SLOW).characteristics
    expected = 40.0 * math.sqrt(2) / math.sqrt(1 + 0.9**-2)
    assert c["rated_flow_pos_lpm"] == pytest.approx(expected, rel=0.005)
    assert c["rated_flow_neg_lpm"] == pytest.approx(expected, rel=0.005)
    assert c["symmetry_pct"] < 0.5


@pytest.mark.parametrize("xi", [0.5, 0.7, 1.0])
def test_small_amplitude_bode_against_analytic(servo, xi):
    """No input-side nonlinearities: f_−90 within 2 % of f_n and f_−3dB within 3 % of
    the second-order value r·f_n with r² = 1 − 2ξ² + √((1−2ξ²)² + 1)."""
    fn = 120.0
    v = servo.replace(
        natural_frequency_hz=fn, damping=xi, hysteresis_pct=0, threshold_pct=0, stroke_time_ms=5.0
    )
    res = measure(v, frequency, {"amplitudes_pct": [5], "f_start_hz": 5, "f_stop_hz": 400})
    r = math.sqrt(1 - 2 * xi**2 + math.sqrt((1 - 2 * xi**2) ** 2 + 1))
    assert res.characteristics["f_minus90deg_hz_a5"] == pytest.approx(fn, rel=0.02)
    assert res.characteristics["f_minus3db_hz_a5"] == pytest.approx(r * fn, rel=0.03)


def test_frequency_output_flow_is_available(servo):
    res = measure(
        servo,
        frequency,
        {"amplitudes_pct": [5], "f_start_hz": 5, "f_stop_hz": 300, "output": "flow", "points": 12},
    )
    # the meter's 1 ms lag adds phase: flow's f_−90 lies below the spool's 110 Hz
    assert 60 < res.characteristics["f_minus90deg_hz_a5"] < 110


def test_pressure_measures_bias_and_null_pressures(servo):
    c = measure(servo.replace(null_bias_pct=0.4), pressure, supply=100.0).characteristics
    assert c["null_bias_pct"] == pytest.approx(0.4, abs=0.05)
    assert c["null_pressure_a_bar"] == pytest.approx(50.0, abs=1.0)
    assert c["pressure_sum_null_pct"] == pytest.approx(100.0, abs=1.0)
    assert c["pressure_gain_pct_per_pct"] > 10


def test_leakage_measures_internal_plus_pilot_flow(servo):
    v = servo.replace(leakage_lpm=0.8, leakage_at_bar=150, pilot_flow_lpm=0.3)
    c = measure(v, leakage, supply=150.0).characteristics
    assert c["leakage_null_lpm"] == pytest.approx(1.1, rel=0.02)
    assert c["leakage_max_signal_pct"] == pytest.approx(0.0, abs=0.3)


def test_step_matches_the_twins_own_spool_response(servo):
    from core.channels import Circuit
    from twin import model as m
    from twin.response import step_time

    res = measure(servo, step, {"amplitudes_pct": [100]})
    P = m.pack(servo, Circuit.FLOW)
    # the spool-only kernel at 10 µs; the procedure sees the full rig at 100 µs through
    # the sensors, relative to the measured (not commanded) change: 2 %
    assert res.characteristics["t90_ms_a100"] == pytest.approx(
        step_time(P, 1.0, 0.9) * 1e3, rel=0.02
    )


#: the grid, without a threshold wider than its loop (no such valve: the twin refuses it)
GRID = [(t, h) for t in (0.05, 0.1, 0.2, 0.3, 0.5) for h in (0.2, 0.6, 1.0) if t <= h]


@pytest.mark.parametrize(("t", "h"), GRID)
def test_threshold_within_a_hundredth_over_the_grid(servo, t, h):
    """Thresholds 0.05–0.5 % at hysteresis 0.2–1.0 % (noise on): the reading is the
    smallest tested increment at or above the onset, within ±0.01 % of the twin's
    threshold. The default resolution is 0.0025 %, so the rounding up is at most that;
    the rest is the onset's fit on noisy staircases (worst seen over this grid: 0.006).
    Before, a line through the first detected increments read 0.078 for 0.1 at
    hysteresis 0.6: the twin's smooth play starts at a third of its gain, and a straight
    line through a curving start lands early."""
    v = servo.replace(hysteresis_pct=h, threshold_pct=t, null_bias_pct=0.0)
    with TwinDevice(v, RigProfile(noise=True, seed=int(t * 1000 + h * 10))) as d:
        res = run(threshold, {}, d, INFO, 70.0)
    c = res.characteristics
    assert c["threshold_pct"] == pytest.approx(t, abs=0.01)
    assert c["threshold_pct"] >= c["threshold_onset_pct"] - 1e-9  # a tested increment
    assert "at 10 % signal, resolution 0.0025 %" == res.notes["threshold_pct"]


def test_plans_know_their_exact_duration(servo):
    for name, proc in PROCEDURES.items():
        plan = proc.plan({}, INFO, 70.0)
        with TwinDevice(servo) as d:
            if name in ("frequency",):
                continue  # long; covered by the sequence benchmark
            res_n = 0
            for a in plan.actions:
                d.configure(a.circuit, a.supply_pressure_bar)
                res_n += sum(len(c) for c in d.acquire(a.waveform, a.sample_rate_hz))
        expected = sum(math.floor(a.duration_s * a.sample_rate_hz + 1e-9) + 1 for a in plan.actions)
        assert res_n == expected, name


@pytest.mark.parametrize("valve", [p.stem for p in list_valves()])
def test_characterize_every_catalogue_valve_within_5_percent(valve):
    from bench.characterize import characterize

    result = characterize(load_valve(valve))
    assert result["rows"]
    for row in result["rows"]:
        assert row["error_pct"] is not None, row
        assert abs(row["error_pct"]) < 5.0, row


#: every procedure, shortened (the part evaluated is what matters, not the length)
SHORT_PARAMS = {
    "flow": {"ramp_time_s": 2},
    "pressure": {"ramp_time_s": 2},
    "leakage": {"ramp_time_s": 2, "supply_pressures_bar": [70, 100], "hold_s": 0.5},
    "spool": {"ramp_time_s": 2},
    "step": {"amplitudes_pct": [50]},
    "frequency": {"amplitudes_pct": [5], "points": 4, "f_start_hz": 20},
    "threshold": {},
    "flow_load": {"amplitudes_pct": [50], "sweep_time_s": 2},
    "null_shift": {"supply_pressures_bar": [60, 80], "ramp_time_s": 2},
}


@pytest.mark.parametrize("name", sorted(SHORT_PARAMS))
def test_the_evaluated_part_of_a_record_evaluates_as_the_whole(servo, name):
    """What the uncertainty analysis perturbs (Procedure.evaluated: the channels read,
    over the samples used) gives every characteristic the whole record gives, exactly —
    else re-evaluating it would measure something else."""
    from procedures.base import acquire, with_defaults

    proc = PROCEDURES[name]
    plan = proc.plan(with_defaults(SHORT_PARAMS[name], proc.params), INFO, 70.0)
    with TwinDevice(servo, RigProfile(noise=True, seed=5)) as d:
        recs = acquire(plan, d)
    whole = proc.evaluate(recs, plan, INFO).characteristics
    part = proc.evaluated(recs, plan.params)
    assert sum(len(r.data) for r in part) < sum(len(r.data) for r in recs)  # it is a part
    assert proc.evaluate(part, plan, INFO).characteristics == whole
    assert any(v is not None for v in whole.values())
