"""A DAC holds its sample: the twin device — and the served NI twin, which hands the device
its AO samples as :func:`devices.hil.nidaq.tasks.ao_waveform` — puts each command sample
out at its instant and holds it for a sample period (zero-order hold), exactly, whether
or not the period is a multiple of the twin's 100 µs step.

The reference is independent of the twin's solver: a linear spool (no play, no bias, a
velocity limit far beyond what the staircase asks) is the second-order system
ÿ = ω²(u − y) − 2ξωẏ, whose response to a held staircase at its sample instants is the
exact zero-order-hold discretisation x[k+1] = Φx[k] + Γu[k] (``scipy.signal.cont2discrete``,
matrix exponential). A first-order hold (samples joined linearly, as before) is the
``foh`` discretisation; the test shows it is told apart.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal

from core.channels import Circuit
from core.sensors import Sensor
from devices.hil.nidaq.tasks import ao_waveform
from devices.rig import V_10, RigProfile, default_sensors
from devices.twin import TwinDevice
from devices.waveforms import Arbitrary
from twin.params import ValveParams

FN_HZ, XI = 80.0, 0.6
#: a linear spool: no input-side nonlinearities; v_max = 1000/s (stroke 1 ms) stays far
#: above the staircase's fastest spool (≈ 0.2·ω ≈ 100/s), so the limit never acts
LINEAR = ValveParams(
    natural_frequency_hz=FN_HZ,
    damping=XI,
    stroke_time_ms=1.0,
    rated_flow_lpm=40.0,
    rated_dp_bar=70.0,
    hysteresis_pct=0.0,
    threshold_pct=0.0,
)


def exact_rig() -> RigProfile:
    """No noise, and a spool transducer without an ADC's quantisation: the reading is the
    twin's spool position itself (up to the V ↔ relative scaling's rounding)."""
    sensors = default_sensors()
    sensors["spool"] = Sensor("spool", "rel", -1.25, 1.25, V_10, 0.0, adc_bits=None)
    return RigProfile(noise=False, sensors=sensors)


def discretised(u: np.ndarray, rate_hz: float, method: str) -> np.ndarray:
    """The linear spool's position at the sample instants 0 … len(u)−1 from rest at 0,
    for the samples u put out at those instants and held (``zoh``) or joined linearly
    (``foh``)."""
    w = 2 * math.pi * FN_HZ
    a = np.array([[0.0, 1.0], [-w * w, -2 * XI * w]])
    b = np.array([[0.0], [w * w]])
    c, d = np.array([[1.0, 0.0]]), np.array([[0.0]])
    ad, bd, cd, dd, _ = signal.cont2discrete((a, b, c, d), 1.0 / rate_hz, method=method)
    _, y, _ = signal.dlsim((ad, bd, cd, dd, 1.0 / rate_hz), u[:, None])
    return np.asarray(y[:, 0], dtype=float)


def play(waveform, rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """(command, spool) the device records for ``waveform`` at ``rate_hz``."""
    with TwinDevice(LINEAR, exact_rig()) as dev:
        dev.configure(Circuit.FLOW, 70.0)
        chunks = list(dev.acquire(waveform, rate_hz))
    return (
        np.concatenate([c.data["command"] for c in chunks]),
        np.concatenate([c.data["spool"] for c in chunks]),
    )


#: 20 kHz: 50 µs, half the twin's 100 µs step; 3 kHz: 333.3 µs, no whole number of steps
#: (four of 83.3 µs); 1 kHz: ten steps
RATES_HZ = (20_000.0, 3_000.0, 1_000.0)


@pytest.mark.parametrize("rate_hz", RATES_HZ)
@pytest.mark.parametrize("served", [False, True], ids=["embedded", "served"])
def test_a_staircase_is_held_sample_by_sample(rate_hz, served):
    """A new random level every sample (the hardest staircase): the command channel
    reads the samples back exactly, and the spool follows the zero-order-hold response
    within 1e-7 of stroke. Tolerance: RK4 at ω·h ≤ 0.05 has a local error of order
    (ωh)⁵/120 ≈ 3e-9 of the state (measured: at most 1e-8 over the run); the linear
    join's response differs from the held one by more than 1e-4 at every rate (5e-4 at
    20 kHz, 3e-2 at 1 kHz), a thousand times the tolerance: the test tells them apart."""
    rng = np.random.default_rng(31)
    n = 400
    u = np.concatenate([[0.0], rng.uniform(-0.2, 0.2, n - 1)])
    wave = ao_waveform(u, rate_hz) if served else Arbitrary(u, rate_hz)
    command, spool = play(wave, rate_hz)
    assert command.size == n
    np.testing.assert_array_equal(command, u)
    held = discretised(u, rate_hz, "zoh")
    assert np.max(np.abs(spool - held)) < 1e-7
    joined = discretised(u, rate_hz, "foh")
    assert np.max(np.abs(joined - held)) > 1e-4


def test_a_command_changes_at_its_sample_instant_not_before():
    """A single step at sample 10 of a 1 kHz output: up to and including the sample at the
    edge, the spool has not moved (the DAC changes at the edge, the ADC samples the state
    at that instant); after it, it follows the held step's response. A linear join would
    have moved the spool before the edge."""
    rate = 1000.0
    u = np.where(np.arange(40) >= 10, 0.1, 0.0)
    _, spool = play(Arbitrary(u, rate), rate)
    assert np.all(spool[:11] == 0.0)
    assert spool[11] > 0.0
    assert np.max(np.abs(spool - discretised(u, rate, "zoh"))) < 1e-7
