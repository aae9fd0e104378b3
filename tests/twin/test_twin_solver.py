"""Fixed-step solver against the variable-step reference; stability in the stiffest case."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import BAR, LPM

from core.channels import Circuit
from twin import model as m
from twin.catalogue import from_catalogue
from twin.params import RigHydraulics
from twin.solver import Twin, reference
from twin.valvefile import list_valves
from twin.verify import run_scenario, scenarios, verify


def test_every_verify_scenario_within_half_a_percent_at_100us(servo):
    result = verify(servo, step_s=100e-6)
    assert {s["name"] for s in result["scenarios"]} == {sc.name for sc in scenarios(servo)}
    for s in result["scenarios"]:
        assert s["max_error_pct_fs"] < 0.5, s
        assert s["rms_error_pct_fs"] <= s["max_error_pct_fs"]


def test_reference_agrees_with_itself_across_methods(servo):
    """The reference is only a reference if its answer does not depend on the method:
    Radau and LSODA at tight tolerances agree to 1e-4 % FS on a blocked-port ramp."""
    tw = Twin(servo, Circuit.BLOCKED)
    tw.reset(-0.05, 100 * BAR)
    t = (np.arange(500) + 1) * tw.step_s
    u = -0.05 + 0.1 * t / t[-1]
    a = reference(tw, t, u, 100 * BAR, method="Radau")
    b = reference(tw, t, u, 100 * BAR, method="LSODA")
    assert np.max(np.abs(a["p_a"] - b["p_a"])) / (100 * BAR) < 1e-6


STIFF = RigHydraulics(manifold_volume_cm3=1.0, bulk_modulus_mpa=1600.0)


@pytest.mark.parametrize("step_us", [10, 30, 100, 300, 1000])
def test_stable_in_the_stiffest_circuit_at_every_step(servo, step_us):
    """Blocked ports on 1 cm³ with E = 1.6 GPa (E/V = 1.6e15 Pa/m³): no NaN, pressures
    within [p_t, p_s], and the end state of a command staircase equals that of a 10 µs run
    — stable, not merely bounded."""
    dt = step_us * 1e-6
    levels = [0.0, 0.02, -0.01, 0.005, 0.5, -1.0, 0.001]

    def staircase(step_s):
        tw = Twin(servo, Circuit.BLOCKED, rig=STIFF, step_s=step_s)
        tw.reset(0.0, 210 * BAR)
        rows = [tw.advance(np.full(round(0.04 / step_s), lv), 210 * BAR) for lv in levels]
        return np.vstack(rows)

    out = staircase(dt)
    assert np.all(np.isfinite(out))
    assert np.all((out[:, 2] >= 0) & (out[:, 2] <= 210 * BAR))
    assert np.all((out[:, 3] >= 0) & (out[:, 3] <= 210 * BAR))
    fine = staircase(10e-6)
    # steady state after the last level: pressures agree to 0.5 % of supply
    assert out[-1, 2] == pytest.approx(fine[-1, 2], abs=0.005 * 210 * BAR)
    assert out[-1, 3] == pytest.approx(fine[-1, 3], abs=0.005 * 210 * BAR)


def test_bounded_at_1ms_in_every_verify_scenario(servo):
    result = verify(servo, step_s=1e-3)
    for s in result["scenarios"]:
        assert np.isfinite(s["max_error_pct_fs"]), s


def test_state_carries_over_circuit_and_parameter_changes(servo):
    tw = Twin(servo, Circuit.FLOW)
    tw.reset(0.3, 70 * BAR)
    y = tw.S[m.Y]
    tw.set_circuit(Circuit.BLOCKED)
    tw.set_valve(servo.replace(hysteresis_pct=1.0))
    assert tw.S[m.Y] == y
    tw.hold(0.05, 0.3, 70 * BAR)
    assert tw.S[m.PA] > 0.95 * 70 * BAR  # A pressurised once the meter path is closed


def test_step_size_is_validated(servo):
    with pytest.raises(ValueError, match="step_s"):
        Twin(servo, step_s=0.5)


#: the catalogue valves the default tier verifies (a proportional valve with an inflected
#: curve, a lapped one); the full suite verifies every one (the servovalve's scenarios:
#: test_every_verify_scenario_within_half_a_percent_at_100us)
FAST_VALVES = {"example-prop-24", "rexroth-4wrpeh6-24"}


@pytest.mark.parametrize(
    "valve_id",
    [
        pytest.param(v, marks=() if v in FAST_VALVES else pytest.mark.slow)
        for v in (p.stem for p in list_valves())
    ],
)
def test_every_catalogue_valve_verifies_within_half_a_percent(valve_id):
    """Lapped, underlapped, inflected, two-stage, direct-operated: the fixed-step solver
    within 0.5 % FS of the reference in every scenario at 100 µs (the issue's bound)."""
    result = verify(from_catalogue(valve_id), step_s=100e-6)
    worst = max(result["scenarios"], key=lambda s: s["max_error_pct_fs"])
    assert worst["max_error_pct_fs"] < 0.5, worst


def test_a_spool_resting_on_its_stop_does_not_stall_the_reference(servo):
    """Reset at −100 %: spool on the stop, v = 0, no force. Every switching function is
    exactly zero there; the reference must still advance (it once looped on enter/exit at
    t = 0 forever) and agree with the fixed-step run."""
    tw = Twin(servo.replace(hysteresis_pct=0.0, threshold_pct=0.0), Circuit.FLOW)
    tw.reset(-1.0, 70 * BAR)
    t = (np.arange(2000) + 1) * tw.step_s
    u = np.full_like(t, -1.0)
    u[1000:] = -1.0 + (t[1000:] - t[999]) * 4.0  # rest on the stop, then ramp off it
    ref = reference(tw, t, u, 70 * BAR)
    fixed = tw.simulate(t, u, 70 * BAR)
    assert np.max(np.abs(ref["y"] - fixed["y"])) < 5e-3


EXTREMES = {
    # the fastest spool the twin accepts: sub-stepped RK4 (ω·h <= 0.1) keeps it accurate
    "f_n 1 kHz": dict(natural_frequency_hz=1000.0, stroke_time_ms=1.0, damping=0.5),
    "f_n 2 Hz": dict(natural_frequency_hz=2.0, stroke_time_ms=1000.0),
    "lap 20 %": dict(overlap_pct=20.0),
    "underlap 10 %": dict(overlap_pct=-10.0),
    "loop 20 %": dict(hysteresis_pct=20.0, threshold_pct=10.0),
}


@pytest.mark.parametrize(
    "name",
    # a 1 kHz spool takes 40 s of reference solving: the full suite's
    [pytest.param(n, marks=pytest.mark.slow) if n == "f_n 1 kHz" else n for n in EXTREMES],
)
def test_valves_at_the_ends_of_the_parameter_ranges_verify(servo, name):
    valve = servo.replace(**EXTREMES[name])
    for sc in scenarios(valve):
        r, _ = run_scenario(valve, sc)
        assert r.max_error_pct_fs < 0.5, (sc.name, r)


@pytest.mark.parametrize(
    ("rate_hz", "step_us"), [(1000.0, 100.0), (5000.0, 100.0), (20000.0, 50.0), (3000.0, 83.3)]
)
def test_a_held_command_verifies_against_the_held_reference(servo, rate_hz, step_us):
    """The twin holding its command (``hold=True``, as the twin device and the FMU run it):
    a ±90 % sine at f_n sampled at the DAC's rate and held, in equal steps that divide the
    sample period (20 kHz: 50 µs; 3 kHz: 83.3 µs), against the reference integrating the
    same staircase piece by piece. Within 0.5 % FS on every channel, the fixed-step
    solver's own limit; measured at most 0.07 % (the spool at 5 kHz: the velocity limit,
    which the ±90 % sine meets, switches inside a step, where the reference restarts on it)."""
    period = 1.0 / rate_hz
    sub = max(1, math.ceil(period / (step_us * 1e-6) - 1e-6))
    tw = Twin(servo, Circuit.FLOW, step_s=period / sub, hold=True)
    tw.reset(0.0, 70 * BAR)
    n = round(0.02 / period)
    samples = 0.9 * np.sin(2 * np.pi * servo.natural_frequency_hz * np.arange(n) * period)
    u = np.repeat(samples, sub)
    t = (np.arange(u.size) + 1) * tw.step_s
    ref = reference(tw, t, u, 70 * BAR)
    fixed = tw.simulate(t, u, 70 * BAR)
    scale = {"y": 1.0, "p_a": 70 * BAR, "p_b": 70 * BAR, "q_meter": servo.rated_flow_lpm * LPM}
    for ch, fs in scale.items():
        assert np.max(np.abs(fixed[ch] - ref[ch])) / fs * 100 < 0.5, ch
