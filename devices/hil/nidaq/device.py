"""The NI device the twin plays: its name, product, physical channels and ranges, as the
rig file wires them."""

from __future__ import annotations

import logging
import re
import zlib
from dataclasses import dataclass

from core.channels import DAQ_MAX_RATE_HZ

from .status import (
    E_PHYSICAL_CHAN_DOES_NOT_EXIST,
    E_TOO_MANY_CHANS,
    MAX_CHANNELS,
    MAX_LIST_CHARS,
    DaqmxStatus,
)

log = logging.getLogger(__name__)


# ---- the served device -----------------------------------------------------------------------
@dataclass(frozen=True)
class ServedDevice:
    """What the twin's device says of itself: an X-series card's channels and ranges
    (PCIe-6363), with the rates the twin really serves (20 kHz a channel)."""

    name: str
    product: str = "PCIe-6363 (ValveBench twin)"
    ai: int = 32
    ao: int = 4
    ctr: int = 4
    ports: tuple[int, ...] = (32, 8, 8)
    ai_voltage_rngs: tuple[float, ...] = (-0.1, 0.1, -0.2, 0.2, -0.5, 0.5, -1, 1, -2, 2, -5, 5)
    ai_voltage_max: float = 10.0
    ao_voltage_rngs: tuple[float, ...] = (-5.0, 5.0, -10.0, 10.0)
    #: an X-series card measures current through an external shunt only, outputs none
    ai_current_rngs: tuple[float, ...] = ()
    ao_current_rngs: tuple[float, ...] = ()
    ai_max_single_chan_rate: float = DAQ_MAX_RATE_HZ
    ai_max_multi_chan_rate: float = 10 * DAQ_MAX_RATE_HZ
    ao_max_rate: float = DAQ_MAX_RATE_HZ

    @property
    def serial(self) -> int:
        """A serial number of its own, stable for the device's name (CRC-32 of it)."""
        return zlib.crc32(self.name.encode()) & 0x7FFFFFFF

    @property
    def all_ai_voltage_rngs(self) -> tuple[float, ...]:
        return (*self.ai_voltage_rngs, -self.ai_voltage_max, self.ai_voltage_max)

    def physical(self, kind: str) -> list[str]:
        """Physical channel names of ``kind``: ai, ao, ctr, line, port."""
        n = self.name
        if kind == "ai":
            return [f"{n}/ai{i}" for i in range(self.ai)]
        if kind == "ao":
            return [f"{n}/ao{i}" for i in range(self.ao)]
        if kind == "ctr":
            return [f"{n}/ctr{i}" for i in range(self.ctr)]
        if kind == "port":
            return [f"{n}/port{p}" for p in range(len(self.ports))]
        return [f"{n}/port{p}/line{i}" for p, k in enumerate(self.ports) for i in range(k)]

    def max_ai_rate(self, channels: int) -> float:
        return min(self.ai_max_single_chan_rate, self.ai_max_multi_chan_rate / max(1, channels))


def expand(names: str, *, required: bool = False) -> list[str]:
    """A DAQmx channel list (``Dev1/ai0:3, Dev1/ai5``) as single names — bounded before
    anything is expanded: at most ``MAX_LIST_CHARS`` characters and ``MAX_CHANNELS``
    names in all (DAQmx's −200168 beyond). ``required``: an empty list is −200170."""
    if len(names) > MAX_LIST_CHARS:
        raise DaqmxStatus(
            E_TOO_MANY_CHANS,
            f"a channel list of {len(names):,} characters; the twin takes {MAX_LIST_CHARS:,}",
        )
    parts: list[tuple[str, int, int] | str] = []
    count = 0
    for part in (p.strip() for p in names.split(",")):
        if not part:
            continue
        m = re.match(r"^(.*?)(\d+):(\d+)$", part)
        if m:
            a, b = int(m.group(2)), int(m.group(3))
            parts.append((m.group(1), a, b))
            count += abs(b - a) + 1
        else:
            parts.append(part.lstrip("/"))
            count += 1
        if count > MAX_CHANNELS:
            raise DaqmxStatus(
                E_TOO_MANY_CHANS,
                f"more than {MAX_CHANNELS} channels in one channel list",
            )
    if required and not parts:
        raise DaqmxStatus(
            E_PHYSICAL_CHAN_DOES_NOT_EXIST,
            "Physical channel specified does not exist on this device: no channel given",
        )
    out: list[str] = []
    for p in parts:
        if isinstance(p, str):
            out.append(p)
            continue
        stem, a, b = p
        step = 1 if b >= a else -1
        out += [f"{stem.lstrip('/')}{i}" for i in range(a, b + step, step)]
    return out
