"""The bench's vocabulary of what it measures: the channels and their units, and the rig's
hydraulic circuits around the valve under test (docs/architecture.md §2, §3).

Channels, in engineering units at this boundary: ``command`` and ``spool`` relative
(−1..1; ×100 for % of rated signal / stroke), ``command_signal`` in the valve's signal
unit (V or mA), ``flow`` and ``tank_flow`` in l/min, ``p_a``, ``p_b``, ``p_p``, ``p_t`` in
bar, ``oil_temp`` in °C.
"""

from __future__ import annotations

from enum import StrEnum


class Circuit(StrEnum):
    """Which circuit the manifold connects to ports A and B.

    ``flow``: A and B joined through the flow meter. ``blocked``: A and B closed, port
    pressures measured. ``leakage``: A and B closed, tank return flow measured. ``load``:
    A and B joined through the flow meter and an adjustable load restriction (the rig's
    load valve), so the flow is measured against a load pressure drop p_A − p_B.
    """

    FLOW = "flow"
    BLOCKED = "blocked"
    LEAKAGE = "leakage"
    LOAD = "load"

    @property
    def code(self) -> int:
        """Integer code used by the compiled kernel (0 flow, 1 blocked, 2 leakage, 3 load)."""
        return list(Circuit).index(self)

    def __str__(self) -> str:
        return self.value


#: every channel a device delivers, in the order of the run record's columns
CHANNELS = (
    "command",
    "command_signal",
    "spool",
    "flow",
    "p_a",
    "p_b",
    "p_p",
    "p_t",
    "tank_flow",
    "oil_temp",
)
#: the engineering unit of every channel (``command_signal``'s is the valve's signal's)
UNITS = {
    "command": "rel",
    "spool": "rel",
    "flow": "l/min",
    "p_a": "bar",
    "p_b": "bar",
    "p_p": "bar",
    "p_t": "bar",
    "tank_flow": "l/min",
    "oil_temp": "°C",
}
#: the channels a rig's transducers measure (the rest are the bench's own outputs)
SENSED = ("spool", "flow", "p_a", "p_b", "p_p", "p_t", "tank_flow", "oil_temp")
#: the bench's channels: the command output, then what the transducers measure
BENCH_CHANNELS = ("command", *SENSED)
#: the highest sample rate any supported analogue DAQ plays hardware-timed [Hz]; a
#: device's own capabilities say what it does (devices.capabilities)
DAQ_MAX_RATE_HZ = 20_000.0
