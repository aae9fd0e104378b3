"""The rig's hydraulic circuits around the valve under test (docs/architecture.md §2, §3)."""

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
