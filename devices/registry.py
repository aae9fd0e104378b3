"""The kinds of device a run can use, one entry each (python-can's interface table is the
model): the name ``--device`` takes and its other spellings, what the kind can take
(:class:`~devices.capabilities.Capabilities`, known without opening a bus or a card), how
its device is built, the rig-file ``daq.kind`` it reads, whether it is a real rig, what
``bench validate`` shows of it, and the HiL server that plays it with the twin.

Everything heavy is named by a ``"module:attribute"`` string and imported only when it is
used, so importing this module loads neither numba, scipy, python-can nor nidaqmx. Adding
a kind is one module (its driver, with a builder) plus one entry in :data:`KINDS`
(docs/architecture.md §2, "Adding a device kind").
"""

from __future__ import annotations

import dataclasses
import importlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar, Protocol

from core.yamlspec import Problem, SpecError

from .capabilities import Capabilities

if TYPE_CHECKING:
    from twin.params import ValveParams
    from twin.valvefile import ValveFile

    from .faults import Fault
    from .protocols import Device
    from .rig import RigProfile
    from .rigfile import RigFile

__all__ = [
    "KINDS",
    "DeviceKind",
    "DeviceOptions",
    "HilServer",
    "RunSetup",
    "kind",
    "rig_kind",
    "server",
]


class RunSetup(Protocol):
    """What a builder reads of the run (a :class:`bench.recipe.Recipe`): the valve, the
    rig profile in force, the twin's overrides and faults, and where it was read from."""

    @property
    def path(self) -> Path: ...
    @property
    def valve(self) -> ValveFile: ...
    @property
    def rig(self) -> RigProfile: ...
    @property
    def twin_overrides(self) -> dict[str, Any]: ...
    @property
    def faults(self) -> list[Fault]: ...


@dataclass(frozen=True)
class DeviceOptions:
    """How to reach and run the device, beyond what the recipe says: ``can`` the command
    line's CAN settings (python-can's ``interface``, ``channel``, bus ``options``,
    ``trace``), ``rig`` the bench's rig file, ``nidaq_grpc`` ``HOST:PORT`` of an NI gRPC
    device server, ``twin`` other twin parameters than the recipe's valve implies (a
    fitted valve's), ``realtime`` pace the twin to the wall clock."""

    can: Mapping[str, Any] = field(default_factory=dict)
    rig: RigFile | None = None
    nidaq_grpc: str | None = None
    twin: ValveParams | None = None
    realtime: bool = False
    #: the identity a digital valve must report, from the parts table's entry of the
    #: run's part (``bench.parts.Part.expected_identity``; empty: none stated)
    part_identity: Mapping[str, Any] = field(default_factory=dict)

    #: the keys of :meth:`of` that are not CAN settings
    OWN_KEYS: ClassVar[tuple[str, ...]] = (
        "rig", "nidaq_grpc", "twin", "realtime", "part_identity",
    )  # fmt: skip

    @classmethod
    def of(cls, options: Mapping[str, Any] | None = None, realtime: bool = False) -> DeviceOptions:
        """The options of a flat mapping (``bench.runner``'s ``device_options``: the CAN
        settings beside ``rig``, ``nidaq_grpc``, ``twin``)."""
        opts = dict(options or {})
        own = {k: opts.pop(k) for k in cls.OWN_KEYS if k in opts}
        own.setdefault("realtime", realtime)
        return cls(can=opts, **own)


@dataclass(frozen=True)
class HilServer:
    """The twin served behind this kind's protocol (``bench twin serve --protocol``):
    ``protocol`` its name there, ``serve`` the command's ``(args, valve_file, params) ->
    exit code`` as ``"module:function"`` (resolved by ``bench twin serve`` only: the
    device side never imports it)."""

    protocol: str
    serve: str

    def serve_function(self) -> Callable[..., int]:
        """The function that serves it (imported now)."""
        return _resolve(self.serve)  # type: ignore[no-any-return]


@dataclass(frozen=True)
class DeviceKind:
    """One kind of device.

    ``name`` is what ``--device`` takes and records carry; ``aliases`` other accepted
    spellings (any case); ``summary`` one line for help. ``capabilities`` names a
    :class:`Capabilities` value or a ``(rig, limits) -> Capabilities`` function;
    ``builder`` a ``(setup: RunSetup, options: DeviceOptions) -> Device`` function.
    ``rig_kind`` is the rig file's ``daq.kind`` for this kind (None: it reads none);
    ``wired`` whether such a rig file wires the DAQ's channels itself (and ``bench
    validate`` prints that wiring), ``needs_rig`` whether a run needs the rig file.
    ``real_rig``: a rig that moves oil (the operator confirms the pressure first).
    ``transfer_column``: the title of ``bench validate``'s column of each step's block
    transfer time, for a kind that buffers and transfers after. ``server``: its HiL
    server, if the twin can play it. ``valve_bus``: the valve is on its own fieldbus (the
    rig file's ``valve_bus:``) and the sensors on the rig file's DAQ, of any kind.
    ``paced_here``: the bench paces the device from a thread of its own process (a
    fieldbus valve's setpoint stream and SYNC), so a run takes the real-time process
    settings (:func:`devices.hil.process.realtime_process`)."""

    name: str
    summary: str
    capabilities: str
    builder: str
    aliases: tuple[str, ...] = ()
    rig_kind: str | None = None
    wired: bool = False
    needs_rig: bool = False
    real_rig: bool = True
    transfer_column: str | None = None
    server: HilServer | None = None
    valve_bus: bool = False
    paced_here: bool = False

    @property
    def names(self) -> tuple[str, ...]:
        """Every spelling this kind answers to, its name first."""
        return (self.name, *self.aliases)

    def capabilities_of(self, rig: RigFile | None = None, limits: Any = None) -> Capabilities:
        """What a device of this kind can take — for a kind that needs a rig file, that
        file's wiring (and the device's own ``limits`` once asked); opens nothing."""
        if self.needs_rig and rig is None:
            raise ValueError(f"the capabilities of a {self.name} rig are in its rig file (--rig)")
        caps = _resolve(self.capabilities)
        return caps if isinstance(caps, Capabilities) else caps(rig, limits)

    def rig_file(self, where: str | Path, rig: RigFile | None) -> RigFile | None:
        """The rig file of a run on this kind: SpecError (at ``where``, the recipe) when
        the kind needs one and none is given, or it is for another DAQ."""
        if not self.needs_rig:
            return rig
        if rig is None:
            raise SpecError(
                [
                    Problem(
                        str(where), None, "--rig", f"--device {self.name} needs a rig file (--rig)"
                    )
                ]
            )
        if self.valve_bus:
            if not rig.valve_bus:
                raise SpecError(
                    [
                        Problem(
                            rig.path,
                            None,
                            "valve_bus",
                            f"missing: --device {self.name} needs the valve's bus in the rig file",
                        )
                    ]
                )
            return rig
        if rig.daq_kind != self.rig_kind:
            raise SpecError(
                [
                    Problem(
                        rig.path,
                        None,
                        "daq.kind",
                        f"{rig.daq_kind}: --device {self.name} needs {self.rig_kind}",
                    )
                ]
            )
        return rig

    def build(self, setup: RunSetup, options: DeviceOptions | None = None) -> Device:
        """The device of a run of ``setup`` (nothing is opened yet)."""
        options = options or DeviceOptions()
        rig = self.rig_file(setup.path, options.rig)
        if rig is not options.rig:
            options = dataclasses.replace(options, rig=rig)
        return _resolve(self.builder)(setup, options)  # type: ignore[no-any-return]


def _resolve(ref: str) -> Any:
    """``"package.module:attr.attr"`` → that object, the module imported now."""
    module, _, attr = ref.partition(":")
    obj: Any = importlib.import_module(module)
    for part in attr.split("."):
        obj = getattr(obj, part)
    return obj


#: every kind, by name (the order of help texts and choices)
KINDS: dict[str, DeviceKind] = {
    k.name: k
    for k in (
        DeviceKind(
            "twin",
            "the embedded digital twin of the valve and the rig",
            capabilities="devices.capabilities:TWIN",
            builder="devices.twin:build",
            real_rig=False,
        ),
        DeviceKind(
            "can",
            "the rig's CAN DAQ (devices/can/rig.dbc): a real rig, or the twin's HiL server",
            capabilities="devices.can.planning:CAN",
            builder="devices.can.driver:build",
            rig_kind="can",
            transfer_column="CAN transfer",
            server=HilServer("socketcand", "bench.cli.twin:serve_socketcand"),
        ),
        DeviceKind(
            "nidaq",
            "an NI-DAQmx card or chassis wired as a rig file says (local driver or gRPC)",
            aliases=("nidaqmx",),
            capabilities="devices.nidaq.planning:NidaqCapabilities.of",
            builder="devices.nidaq.driver:build",
            rig_kind="nidaqmx",
            wired=True,
            needs_rig=True,
            server=HilServer("nidaqmx", "bench.cli.nidaq_serve:serve_nidaqmx"),
        ),
        DeviceKind(
            "canopen",
            "a CiA 408 digital valve over CANopen (the rig file's valve_bus), the hydraulic "
            "sensors on the rig file's DAQ (nidaqmx or can)",
            aliases=("cia408",),
            capabilities="devices.canopen.driver:capabilities",
            builder="devices.canopen.driver:build",
            needs_rig=True,
            valve_bus=True,
            paced_here=True,
            server=HilServer("canopen", "bench.cli.canopen_serve:serve_canopen"),
        ),
    )
}

_BY_NAME = {n.lower(): k for k in KINDS.values() for n in k.names}


def kind(name: str) -> DeviceKind:
    """The kind named ``name`` or one of its aliases (any case); ValueError naming the
    kinds otherwise."""
    try:
        return _BY_NAME[name.strip().lower()]
    except (KeyError, AttributeError):
        raise ValueError(f"unknown device {name!r}; devices: {', '.join(KINDS)}") from None


def rig_kind(name: str) -> DeviceKind:
    """The kind of a rig file's ``daq.kind`` (its ``rig_kind``, or the kind's name or an
    alias, any case); ValueError naming the rig files' kinds otherwise."""
    key = name.strip().lower() if isinstance(name, str) else ""
    for k in KINDS.values():
        if k.rig_kind and key in (k.rig_kind, *(n.lower() for n in k.names)):
            return k
    kinds = ", ".join(k.rig_kind for k in KINDS.values() if k.rig_kind)
    raise ValueError(f"{name!r} is not a DAQ kind; kinds: {kinds}")


def server(protocol: str) -> DeviceKind:
    """The kind whose HiL server ``bench twin serve --protocol`` names (its protocol, or
    the kind's name or an alias, any case); ValueError naming the protocols otherwise."""
    served = [k for k in KINDS.values() if k.server]
    key = protocol.strip().lower()
    for k in served:
        assert k.server is not None
        if key == k.server.protocol.lower() or key in (n.lower() for n in k.names):
            return k
    names = ", ".join(k.server.protocol for k in served if k.server)
    raise ValueError(f"unknown protocol {protocol!r}; protocols: {names}")
