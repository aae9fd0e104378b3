"""Each device kind's capabilities, read without opening a bus or a card, and the one
template (devices.base.BaseDevice) that asks them before a device's own acquire."""

from __future__ import annotations

import pytest

from core.channels import Circuit
from devices.base import DeviceFault
from devices.can.blocks import DAQ_BUFFER_WORDS
from devices.can.planning import CAN
from devices.capabilities import TWIN, Capabilities
from devices.protocols import Device, Traced, Tunable
from devices.registry import KINDS, kind
from devices.rig import RigProfile
from devices.waveforms import Hold


def test_every_kind_has_capabilities_without_opening_anything(tmp_path):
    from conftest import ROOT

    from devices.rigfile import load_rig

    rig = load_rig(ROOT / "rigs" / "ni-example.yaml")
    for entry in KINDS.values():
        caps = entry.capabilities_of(rig if entry.needs_rig else None)
        assert isinstance(caps, Capabilities) and caps.kind == entry.name
    assert kind("nidaq").capabilities_of(rig).load_valve  # the example rig has a load valve
    with pytest.raises(ValueError, match="rig file"):
        kind("nidaq").capabilities_of()
    with pytest.raises(ValueError, match="devices: twin, can, nidaq"):
        kind("pxi")


def test_the_can_daq_limits_rate_circuits_load_and_buffer():
    assert CAN.circuits == {Circuit.FLOW, Circuit.BLOCKED, Circuit.LEAKAGE}
    assert CAN.circuit_problem(Circuit.LOAD).code == "circuit"
    assert CAN.take_problem(1.0, 25_000.0).code == "rate"
    assert CAN.take_problem(1.0, 1000.0, load=object()).code == "circuit"
    # buffered above 1 kHz: 20 kHz of 6 channels for longer than the buffer holds
    seconds = DAQ_BUFFER_WORDS / 6 / 20_000 * 1.1
    assert CAN.take_problem(seconds, 20_000.0).code == "buffer"
    assert CAN.take_problem(seconds, 1000.0) is None  # streamed: no buffer

    class Sine:
        duration_s, sample_rate_hz, load, channels = 2.0, 20_000.0, None, ("command", "spool")

    assert CAN.transfer_time_s(Sine()) > 0  # a buffered acquisition's block transfer
    Sine.sample_rate_hz = 1000.0
    assert CAN.transfer_time_s(Sine()) == 0.0


def test_the_template_refuses_what_the_capabilities_refuse_before_anything_moves(ideal_valve):
    from devices.twin import TwinDevice

    dev = TwinDevice(ideal_valve, RigProfile(noise=False))
    assert isinstance(dev, Device) and isinstance(dev, Tunable) and not isinstance(dev, Traced)
    assert dev.capabilities is TWIN
    with dev:
        with pytest.raises(DeviceFault, match="before configure") as e:
            dev.acquire(Hold(0.0, 0.1), 1000.0)
        assert e.value.code == "not_configured"
        dev.configure(Circuit.FLOW, 70.0)
        with pytest.raises(DeviceFault, match="outside the twin DAQ's") as e:
            dev.acquire(Hold(0.0, 0.1), 50_000.0)  # refused at the call, not mid-run
        assert e.value.code == "rate"
        assert sum(len(c) for c in dev.acquire(Hold(0.0, 0.1), 1000.0)) == 101


def test_a_can_daq_is_traced_and_refuses_a_circuit_it_has_not():
    from devices.can.driver import CanDaq

    daq = CanDaq("virtual", "caps-test")
    assert isinstance(daq, Device) and isinstance(daq, Traced)
    with pytest.raises(DeviceFault, match="no load circuit"):
        daq.configure(Circuit.LOAD, 70.0)  # before any bus is touched
