"""The served NI twin holds its AO samples as a DAC does: the step procedure through the
bench's NI driver (nidaqmx over gRPC) against the served twin reads the same t90 at 1, 5
and 20 kHz, and the embedded twin's. Before the hold (samples joined linearly) it read
6.44, 6.87 and 6.95 ms at ±100 % for this 7 ms valve."""

from __future__ import annotations

from pathlib import Path

import pytest

from core.signals import SignalRange
from devices.hil.nidaq.server import NidaqHilServer
from devices.nidaq.driver import NidaqDevice
from devices.rig import RigProfile
from devices.rigfile import load_rig
from devices.twin import TwinDevice
from procedures import PROCEDURES
from procedures.base import ValveInfo, run
from twin.catalogue import from_catalogue
from twin.valvefile import load_valve

RIG = Path(__file__).resolve().parents[2] / "rigs" / "ni-example.yaml"
INFO = ValveInfo.from_catalogue(load_valve("example-servo-40"))
step = PROCEDURES["step"]

pytestmark = pytest.mark.realtime


def test_t90_through_nidaqmx_does_not_depend_on_the_ao_rate(realtime_process):
    """±100 % steps at 1, 5 and 20 kHz through nidaqmx: t90 within 0.5 % of one another and
    of the embedded twin's at 10 kHz (the issue's bound). The served twin's sensors are
    noisy (the rig file's): the spool's noise, 2e-4 of stroke, moves a 90 % crossing on a
    slope of about 1/(7 ms) by 0.03 µs, nothing against the 35 µs the bound allows."""
    rig = load_rig(RIG)
    srv = NidaqHilServer(from_catalogue("example-servo-40"), SignalRange(), rig)
    port = srv.start()
    got = {}
    try:
        for rate in (1000.0, 5000.0, 20000.0):
            with NidaqDevice(rig, grpc_address=f"127.0.0.1:{port}") as dev:
                res = run(step, {"amplitudes_pct": [100], "sample_rate_hz": rate}, dev, INFO, 70)
            got[rate] = res.characteristics["t90_ms_a100"]
    finally:
        srv.close()
    with TwinDevice(from_catalogue("example-servo-40"), RigProfile(noise=False)) as d:
        embedded = run(step, {"amplitudes_pct": [100]}, d, INFO, 70).characteristics["t90_ms_a100"]
    values = list(got.values())
    assert (max(values) - min(values)) / embedded < 0.005, got
    for v in values:
        assert v == pytest.approx(embedded, rel=0.005), (got, embedded)
