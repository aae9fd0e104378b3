"""The device template (devices/base.py): a driver missing a method the protocol needs
fails at construction, and fault codes are one enumeration (DAQmx numbers beside it)."""

from __future__ import annotations

from typing import Any

import pytest

from devices.base import BaseDevice, DeviceFault, FaultCode, Health, Sample


class _Complete(BaseDevice):
    kind = "test"

    def open(self) -> None: ...
    def close(self) -> None: ...
    def read(self) -> Sample:
        return Sample(0.0, {})

    def stop(self) -> None: ...
    def safe(self) -> None: ...
    def health(self) -> Health:
        return Health(0.0)

    def describe(self) -> dict[str, Any]:
        return {"kind": self.kind}

    def _configure(self, circuit: Any, supply_pressure_bar: float) -> None: ...
    def _acquire(self, waveform: Any, sample_rate_hz: float, load: Any, channels: Any) -> Any:
        return iter(())


def test_a_driver_with_every_method_is_constructed():
    assert _Complete().describe() == {"kind": "test"}


@pytest.mark.parametrize(
    "missing",
    ["open", "close", "read", "stop", "safe", "health", "describe", "_configure", "_acquire"],
)
def test_a_driver_missing_a_method_fails_at_construction(missing):
    body = {k: v for k, v in vars(_Complete).items() if k != missing}
    incomplete = type("Incomplete", (BaseDevice,), body)
    with pytest.raises(TypeError, match=missing):
        incomplete()


def test_fault_codes_are_members_and_keep_their_text():
    e = DeviceFault("silent", FaultCode.NO_ANSWER)
    assert e.code is FaultCode.NO_ANSWER and e.code == "no_answer" and e.tag == "no_answer"
    assert DeviceFault("why").code is FaultCode.FAULT
    daqmx = DeviceFault("NI-DAQmx error -200284", FaultCode.DAQMX, daqmx_code=-200284)
    assert daqmx.code is FaultCode.DAQMX and daqmx.daqmx_code == -200284
    assert daqmx.tag == "daqmx-200284"
