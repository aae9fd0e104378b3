"""The kinds of device, as :mod:`devices.registry` has them (kept for its callers):
:data:`KINDS` by name, and :func:`capabilities`."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from .registry import KINDS, DeviceKind, kind

if TYPE_CHECKING:
    from .capabilities import Capabilities
    from .rigfile import RigFile

__all__ = ["KINDS", "DeviceKind", "capabilities", "kind"]


def capabilities(name: str, rig: RigFile | None = None, limits: Any = None) -> Capabilities:
    """What a device of kind ``name`` can take (:meth:`DeviceKind.capabilities_of`);
    ValueError naming the kinds for an unknown one, or one that needs a rig without it."""
    return kind(name).capabilities_of(rig, limits)
