"""TwinDevice: chunking, stop, safe(), pacing, faults."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from devices.base import Circuit, DeviceFault, record
from devices.faults import Fault
from devices.protocols import Device
from devices.rig import RigProfile
from devices.twin import TwinDevice
from devices.waveforms import Hold, Sine, triangle


@pytest.fixture
def device(servo):
    with TwinDevice(servo) as d:
        yield d


def test_is_a_device(device):
    assert isinstance(device, Device)


def test_chunks_are_about_50ms_and_cover_the_waveform(device):
    device.configure(Circuit.FLOW, 70)
    chunks = list(device.acquire(triangle(0.5, 1.0), 2000.0))
    sizes = [len(c) for c in chunks]
    assert all(s == 100 for s in sizes[:-1])  # 50 ms at 2 kHz
    assert sum(sizes) == 2 * 2000 + 1
    t = np.concatenate([c.t for c in chunks])
    assert np.allclose(np.diff(t), 1 / 2000)
    assert [c.index for c in chunks] == list(np.cumsum([0, *sizes[:-1]]))


def test_recording_carries_units_rate_and_device(device):
    device.configure(Circuit.FLOW, 70)
    r = record(device, Hold(0.2, 0.1), 1000.0, "flow", 70)
    assert r.complete and len(r) == 101
    assert r.units["flow"] == "l/min" and r.units["command_signal"] == "V"
    assert r.device["kind"] == "twin" and "natural_frequency_hz" in r.device["valve"]
    assert r.waveform["kind"] == "hold"


def test_flow_reading_follows_the_command(device):
    device.configure(Circuit.FLOW, 70)
    r = record(device, Hold(0.5, 0.2), 1000.0)
    # 50 % of 40 l/min rated, less the meter's small drop (< 1 %)
    assert np.mean(r["flow"][-50:]) == pytest.approx(20.0, rel=0.01)


def _stop_latency(device, rate=1000.0):
    device.configure(Circuit.FLOW, 70)
    got = []
    timer = threading.Timer(0.3, device.stop)
    t0 = time.monotonic()
    timer.start()
    for c in device.acquire(Sine(0.2, 5.0, periods=50), rate):
        got.append(c)
    return time.monotonic() - t0 - 0.3, got


def test_stop_from_another_thread_ends_within_one_chunk(servo):
    with TwinDevice(servo, pacing="realtime") as d:
        latency, chunks = _stop_latency(d)
    # one chunk is 50 ms; the stop ends the block in progress at the next 1 ms wake
    assert latency < 0.05
    assert sum(len(c) for c in chunks) < 10 * 1000


def test_safe_is_idempotent_and_safe_from_any_state(servo):
    d = TwinDevice(servo)
    d.safe()  # before open
    d.open()
    d.safe()
    d.safe()
    d.configure(Circuit.BLOCKED, 100)
    it = d.acquire(Hold(0.5, 1.0), 1000.0)
    next(it)  # mid-acquisition
    d.safe()
    assert d.health().state == "safe"
    s = d.read()
    assert abs(s["command"]) < 1e-12 and s["p_p"] < 1.0
    assert list(it) == []  # the acquisition ended
    with pytest.raises(DeviceFault, match="configure"):
        next(d.acquire(Hold(0.1, 0.1), 1000.0))
    d.close()
    d.close()


def test_configure_reports_pressures_that_never_settle(servo):
    from twin.params import RigHydraulics

    rig = RigProfile(hydraulics=RigHydraulics(manifold_volume_cm3=1e5), settle_timeout_s=0.3)
    with TwinDevice(servo, rig) as d:  # 100 l on 0.6 l/min leakage: ~1.6 bar/s
        with pytest.raises(DeviceFault, match="did not settle"):
            d.configure(Circuit.BLOCKED, 200)


@pytest.mark.realtime
def test_realtime_pacing_tracks_wall_time(servo):
    """2 s of simulated time take 2 s of wall time within 1 %."""
    with TwinDevice(servo, pacing="realtime") as d:
        d.configure(Circuit.FLOW, 70)
        t0 = time.monotonic()
        r = record(d, Sine(0.1, 10.0, periods=20), 1000.0)
        wall = time.monotonic() - t0
    assert r.duration_s == pytest.approx(2.0)
    assert wall == pytest.approx(2.0, rel=0.01)
    st = d.pacing_stats
    # one wake a millisecond at most; fewer where the loop, behind its clock after the
    # process was not run, caught up with the samples due in one block
    assert 0 < st.wakes <= 2001 and st.sim_s == pytest.approx(2.0, rel=1e-3)


# ---- faults -------------------------------------------------------------------------------
def _faulty(servo, fault):
    """A configured device with ``fault`` due ``fault.at_s`` after configuring."""
    d = TwinDevice(servo)
    d.open()
    d.configure(Circuit.FLOW, 70)
    d.inject(fault)
    return d


def test_recipe_faults_trigger_on_the_device_clock(servo):
    d = TwinDevice(servo, faults=[Fault("supply_loss", at_s=0.0)])
    d.open()
    with pytest.raises(DeviceFault, match="does not reach the setpoint"):
        d.configure(Circuit.FLOW, 70)


def test_sensor_dropout_reads_below_range(servo):
    # 4–20 mA pressure transducer: a wire break reads 0 mA, i.e. −100 bar on 0–400 bar
    d = _faulty(servo, Fault("sensor_dropout", at_s=0.5, channel="p_a"))
    r = record(d, Hold(0.3, 0.6), 1000.0)
    before = r["p_a"][r.t < 0.5 - 0.01]
    after = r["p_a"][r.t > 0.5 + 0.01]
    assert np.all(before > 20) and np.allclose(after, -100.0)


def test_stuck_sensor_freezes(servo):
    d = _faulty(servo, Fault("sensor_stuck", at_s=0.0, channel="flow"))
    r = record(d, triangle(0.5, 0.2), 1000.0)
    assert np.ptp(r["flow"]) == 0.0
    assert np.ptp(r["spool"]) > 0.5


def test_spool_stuck(servo):
    d = _faulty(servo, Fault("spool_stuck", at_s=0.0))
    r = record(d, triangle(0.5, 0.2), 1000.0)
    assert np.ptp(r["spool"]) < 0.002  # noise only
    assert np.ptp(r["command"]) == pytest.approx(1.0)


def test_cleared_faults_are_repaired_live(servo):
    """The twin console's `clear`: a stuck spool moves again (full velocity limit back),
    a frozen sensor reads again, a silent twin answers again."""
    d = _faulty(servo, Fault("spool_stuck", at_s=0.0))
    d.inject(Fault("sensor_stuck", at_s=0.0, channel="flow"))
    assert np.ptp(record(d, triangle(0.5, 0.2), 1000.0)["spool"]) < 0.002
    gone = d.clear_faults("spool_stuck")
    assert [f.kind for f in gone] == ["spool_stuck"]
    r = record(d, triangle(0.5, 0.2), 1000.0)
    assert np.ptp(r["spool"]) > 0.45 and np.ptp(r["flow"]) == 0.0  # flow still frozen
    d.clear_faults()
    assert np.ptp(record(d, triangle(0.5, 0.2), 1000.0)["flow"]) > 15.0
    d.inject(Fault("no_answer", at_s=0.0))
    assert not d.health().ok
    d.clear_faults("no_answer")
    assert d.health().ok and d.faults.active == []


def test_supply_loss_and_overpressure(servo):
    d = _faulty(servo, Fault("supply_loss", at_s=0.0))
    r = record(d, Hold(0.3, 0.5), 1000.0)
    assert r["p_p"][-1] < 1.0
    d = _faulty(servo, Fault("overpressure", at_s=0.0, value_bar=380))
    r = record(d, Hold(0.3, 1.0), 1000.0)
    assert r["p_p"][-1] == pytest.approx(380, abs=1.0)


def test_no_answer_is_a_device_fault_and_a_stale_heartbeat(servo):
    d = _faulty(servo, Fault("no_answer", at_s=0.0))
    with pytest.raises(DeviceFault, match="heartbeat stale") as e:
        record(d, Hold(0.3, 0.5), 1000.0)
    assert e.value.code == "no_answer"
    h = d.health()
    assert "no_answer" in h.faults and not h.ok
    with pytest.raises(DeviceFault):
        d.read()
    d.safe()  # never raises
    d.close()


def test_live_fault_injection_and_parameter_change(device, servo):
    device.configure(Circuit.FLOW, 70)
    device.set_valve(servo.replace(null_bias_pct=5.0))
    r = record(device, Hold(0.0, 0.3), 1000.0)
    assert np.mean(r["flow"][-50:]) < -1.0  # biased valve flows at zero command
    device.inject(Fault("sensor_dropout", at_s=0, channel="flow"))
    assert device.read()["flow"] == pytest.approx(0.0, abs=0.01)  # 0 V on ±10 V = 0 l/min


# ---- a procedure-shaped use of the protocol alone ---------------------------------------
def _procedure(device: Device) -> dict:
    """configure → acquire → (evaluate nothing) using only protocol names."""
    device.configure(Circuit.BLOCKED, 100.0)
    n = 0
    for chunk in device.acquire(triangle(0.1, 1.0), 1000.0):
        n += len(chunk)
        assert set(chunk.data) >= {"command", "spool", "p_a", "p_b", "p_p"}
    device.safe()
    return {"samples": n, "health": device.health()}


def test_procedure_shaped_use_of_the_protocol(device):
    out = _procedure(device)
    assert out["samples"] == 2001
    assert out["health"].ok
