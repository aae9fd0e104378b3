"""A recipe on a bench described by a rig file (``--rig FILE`` / ``$BENCH_RIG``), and the
checks of ``--device nidaq`` against its NI-DAQmx device (docs/nidaq.md).

The rig file supplies the bench's sensors, hydraulics and settling; the recipe's own
``rig:`` block (test conditions: supply, oil temperature; and any override) is applied on
top, so the sequencer's interlocks and the evaluations see this bench's ranges.
"""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path
from typing import TYPE_CHECKING, Any

from core.yamlspec import Problem, SpecError
from devices.rigfile import RigFile, load_rig

from .recipe import Recipe

if TYPE_CHECKING:
    from devices.nidaq.planning import DeviceLimits

log = logging.getLogger(__name__)


def with_rig(recipe: Recipe, rig: RigFile) -> Recipe:
    """``recipe`` on the bench of ``rig``: its rig profile is the rig file's with the
    recipe's ``rig:`` block (validated when the recipe was loaded) on top."""
    return dataclasses.replace(recipe, rig=rig.profile(recipe.rig_block))


def rig_for(recipe: Recipe, path: str | Path | None) -> tuple[Recipe, RigFile | None]:
    """The recipe and the rig file at ``path`` (None: no rig file, the recipe as it is)."""
    if not path:
        return recipe, None
    rig = load_rig(path)
    return with_rig(recipe, rig), rig


def check_on_device(rig: RigFile, grpc_address: str | None) -> DeviceLimits:
    """The device's timing limits, after checking the rig file against the device (its
    physical channels, ranges, terminal configurations); SpecError naming the rig file's
    keys when it does not fit. Opens no task: nothing moves."""
    import nidaqmx
    import nidaqmx.system

    from devices.base import DeviceFault, FaultCode
    from devices.nidaq.driver import NidaqDevice
    from devices.nidaq.planning import device_limits, device_problems

    probe = NidaqDevice(rig, grpc_address=grpc_address)
    kw: dict[str, Any] = {}
    channel = None
    if grpc_address:
        import grpc

        channel = grpc.insecure_channel(grpc_address)
        kw = {"grpc_options": nidaqmx.GrpcSessionOptions(channel, "")}
    try:
        with probe._daq(f"asking {rig.device} what it has"):
            dev = nidaqmx.system.Device(rig.device, **kw)
            problems = device_problems(rig, dev)
            limits = device_limits(dev)
    except DeviceFault as e:
        if e.code is FaultCode.DAQMX and e.daqmx_code == -200220:  # no such device
            raise SpecError(
                [Problem(rig.path, None, "daq.device", f"{rig.device}: {e.reason}")]
            ) from None
        raise
    finally:
        if channel is not None:
            channel.close()
    if problems:
        raise SpecError(problems)
    return limits


def nidaq_plan(
    recipe: Recipe, rig: RigFile, limits: DeviceLimits | None = None
) -> list[dict[str, Any]]:
    """What each step's acquisitions take on this rig: the channels sampled, the physical
    AI, counter and outputs, the highest rate (``bench validate --device nidaq``; what
    the rig cannot take is the capabilities' to say, :func:`bench.budget.device_problems`)."""
    from devices.nidaq.planning import acquisition_needs

    rows = []
    for step, plan in zip(recipe.steps, recipe.plans(), strict=True):
        needs = [
            acquisition_needs(
                rig, a.circuit, a.sample_rate_hz, a.load is not None, a.channels, limits
            )
            for a in plan.actions
        ]
        sampled = sorted({c for n in needs for c in n.sampled})
        rows.append(
            {
                "procedure": step.procedure,
                "circuits": sorted({str(a.circuit) for a in plan.actions}),
                "max_rate_hz": max(a.sample_rate_hz for a in plan.actions),
                "sampled": sampled,
                "ai": sorted({p for n in needs for p in n.ai}),
                "counter": next((n.counter for n in needs if n.counter), None),
                "ao": sorted({p for n in needs for p in n.ao}),
            }
        )
    return rows
