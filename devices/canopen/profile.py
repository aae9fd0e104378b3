"""The CiA 408 (fluid power) device profile as the bench and the twin's node both use it:
the objects (index, subindex, type, access, default), the control and status word's
bits, the device states, the setpoint scaling (16384 = 100 % of stroke), the identity a
valve file implies, and the EDS text generated from it (docs/canopen.md).

Nothing here imports ``canopen``: the object table is plain data, written out as an EDS
(CiA 306) by :func:`eds_text` and read back by :mod:`devices.canopen.eds`.
"""

from __future__ import annotations

import enum
import math
import zlib
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from twin.valvefile import ValveFile

# ---- CiA 301 data types (DataType in an EDS) ---------------------------------------------
INTEGER8, INTEGER16, UNSIGNED8, UNSIGNED16, UNSIGNED32 = 0x2, 0x3, 0x5, 0x6, 0x7
VISIBLE_STRING = 0x9
#: the data types an EDS of ours may name, with their sizes [bits] (None: variable)
DATA_TYPES: dict[int, int | None] = {
    0x1: 1,  # BOOLEAN
    INTEGER8: 8,
    INTEGER16: 16,
    0x4: 32,  # INTEGER32
    UNSIGNED8: 8,
    UNSIGNED16: 16,
    UNSIGNED32: 32,
    0x8: 32,  # REAL32
    VISIBLE_STRING: None,
    0xA: None,  # OCTET_STRING
    0xF: None,  # DOMAIN
}
ACCESS = ("ro", "wo", "rw", "rwr", "rww", "const")

# ---- the device profile ------------------------------------------------------------------
#: 0x1000's low 16 bits: the device profile number
PROFILE = 408
#: the setpoint and actual value of 100 % of stroke (INTEGER16)
FULL_SCALE = 16384

DEVICE_TYPE = 0x1000
ERROR_REGISTER = 0x1001
ERROR_HISTORY = 0x1003
COB_ID_SYNC = 0x1005
DEVICE_NAME = 0x1008
SOFTWARE_VERSION = 0x100A
#: node guarding (CiA 301): the guard time [ms] and the life time factor; the node's life
#: time is their product, and a node guarded once that hears no guard request for it
#: signals a life guarding event
GUARD_TIME = 0x100C
LIFE_TIME_FACTOR = 0x100D
STORE = 0x1010
RESTORE = 0x1011
#: the node's high-resolution time stamp (CiA 301, UNSIGNED32 µs, wraps every 71.6 min):
#: mapped into the actual-value TPDO, it dates each sample on the valve's own clock
TIME_STAMP = 0x1013
COB_ID_EMCY = 0x1014
HEARTBEAT = 0x1017
IDENTITY = 0x1018
RPDO1_COMM, RPDO1_MAP = 0x1400, 0x1600
TPDO1_COMM, TPDO1_MAP = 0x1800, 0x1A00
TPDO2_COMM, TPDO2_MAP = 0x1801, 0x1A01
CONTROL_WORD = 0x6040
STATUS_WORD = 0x6041
DEVICE_MODE = 0x6042
CONTROL_MODE = 0x6043
SETPOINT = 0x6300
ACTUAL = 0x6301
#: the valve's load pressure p_A − p_B from its own transducer (sub 1, INTEGER16 in
#: units of :data:`PRESSURE_UNIT_BAR`; our reading of CiA 408's pressure actual value)
PRESSURE_ACTUAL = 0x6381
PRESSURE_UNIT_BAR = 0.1
#: the customer's setpoint scaling: numerator (sub 1) / denominator (sub 2)
GAIN = 0x6322
#: the customer's zero correction: an offset added to the scaled setpoint (sub 1)
ZERO_OFFSET = 0x6324

#: ``"save"`` written to 0x1010:01 stores the parameters; ``"load"`` to 0x1011:01 restores
#: the defaults (CiA 301, the ASCII signatures little-endian)
SAVE_SIGNATURE = int.from_bytes(b"save", "little")
LOAD_SIGNATURE = int.from_bytes(b"load", "little")

#: the control word's and status word's bits (CiA 408): D disable (device enabled), H
#: hold, M device mode active, R reset fault; the status word mirrors D/H/M in bits 0–2
BIT_D, BIT_H, BIT_M, BIT_R = 0x1, 0x2, 0x4, 0x8
#: the status word's fault bit (our reading of CiA 408's "device fault"), and "ready"
STATUS_FAULT = 0x8
STATUS_READY = 0x10

#: device modes (0x6042) and control modes (0x6043) the twin's node supports
DEVICE_MODE_BUS = 1  # setpoint input via the bus
CONTROL_MODE_SPOOL_CLOSED = 2  # spool position, closed loop
DEVICE_MODES = {DEVICE_MODE_BUS: "setpoint via the bus"}
CONTROL_MODES = {CONTROL_MODE_SPOOL_CLOSED: "spool position, closed loop"}

#: heartbeat producer time the node starts with [ms]
HEARTBEAT_MS = 50

#: emergency codes (CiA 301 classes) the twin's node emits, by the twin fault behind them
EMCY_CODES = {
    "spool_stuck": 0x8611,  # monitoring: control deviation (spool does not follow)
    "overpressure": 0x8000,  # monitoring: generic (pressure beyond the valve's rating)
    "supply_loss": 0x8000,
}
EMCY_GENERIC = 0x1000
#: an RPDO's deadline (its event timer, 0x1400:05) passed without one (CiA 301)
EMCY_RPDO_TIMEOUT = 0x8250
#: a life guarding event: guarded, no guard request within the node's life time (CiA 301)
EMCY_LIFE_GUARD = 0x8130
#: abort codes (CiA 301)
ABORT_NOT_IN_OD = 0x06020000
ABORT_VALUE_RANGE = 0x06090030
ABORT_READ_ONLY = 0x06010002
ABORT_STATE = 0x08000022  # data cannot be stored because of the present device state


class State(enum.StrEnum):
    """The device control states (CiA 408): ``INIT`` until the node is operational,
    ``DISABLED`` (electronics on, valve not powered), ``HOLD`` (holds the hold setpoint:
    spool at null), ``ACTIVE`` (follows the setpoint), ``FAULT`` (a fault: spool to
    null, reset by the control word's R bit)."""

    INIT = "init"
    DISABLED = "disabled"
    HOLD = "hold"
    ACTIVE = "active"
    FAULT = "fault"


#: the control word bits that select each normal state
STATE_BITS = {State.DISABLED: BIT_D, State.HOLD: BIT_D | BIT_H, State.ACTIVE: BIT_D | BIT_H | BIT_M}


def state_of(status_word: int) -> State:
    """The device state a status word reports."""
    if status_word & STATUS_FAULT:
        return State.FAULT
    for state, bits in sorted(STATE_BITS.items(), key=lambda kv: -kv[1]):
        if status_word & 0x7 == bits:
            return state
    return State.INIT


def to_counts(relative: float) -> int:
    """A relative spool value (−1 … 1 is ±100 % of stroke) as INTEGER16 counts."""
    if not math.isfinite(relative):
        raise ValueError(f"setpoint {relative!r} is not a finite number")
    return max(-32768, min(32767, round(relative * FULL_SCALE)))


def pressure_counts(bar: float) -> int:
    """A load pressure [bar] as 0x6381:01's INTEGER16 counts (saturating)."""
    if not math.isfinite(bar):
        return 0
    return max(-32768, min(32767, round(bar / PRESSURE_UNIT_BAR)))


def from_counts(counts: int) -> float:
    """INTEGER16 counts as a relative spool value."""
    return counts / FULL_SCALE


# ---- identity ------------------------------------------------------------------------------
@dataclass(frozen=True)
class Identity:
    """0x1018 and 0x1008 of a valve: vendor id, product code, revision, serial number,
    device name. The twin's are derived from its valve file (:meth:`of`): vendor id the
    CRC-32 of the manufacturer, product code the CRC-32 of the valve id, revision the
    first 31 bits of the file's SHA-256, the device name the valve id."""

    vendor_id: int
    product_code: int
    revision: int
    serial: int
    name: str

    @classmethod
    def of(cls, valve: ValveFile, serial: int = 1) -> Identity:
        return cls(
            vendor_id=zlib.crc32(valve.manufacturer.encode()),
            product_code=zlib.crc32(valve.id.encode()),
            revision=int(valve.text_hash[:8] or "0", 16) & 0x7FFFFFFF,
            serial=serial,
            name=valve.id,
        )

    def mismatch(self, valve: ValveFile) -> str | None:
        """Why this identity is not the recipe's ``valve`` (vendor or product differs),
        or None. The revision and serial are not compared: they are the unit's."""
        want = Identity.of(valve)
        wrong = []
        if self.vendor_id != want.vendor_id:
            wrong.append(
                f"vendor id 0x{self.vendor_id:08X}, {valve.manufacturer!r} is "
                f"0x{want.vendor_id:08X}"
            )
        if self.product_code != want.product_code:
            wrong.append(
                f"product code 0x{self.product_code:08X} (device name {self.name!r}), "
                f"{valve.id} is 0x{want.product_code:08X}"
            )
        return "; ".join(wrong) or None


# ---- the object table ----------------------------------------------------------------------
@dataclass(frozen=True)
class Entry:
    """One object or sub-object: ``sub`` None for a plain variable; ``default`` its value
    (int, or str for a string; ``$NODEID+n`` allowed in a COB-ID); ``pdo`` mappable."""

    index: int
    sub: int | None
    name: str
    data_type: int
    access: str
    default: int | str
    pdo: bool = False


@dataclass(frozen=True)
class Group:
    """A record or array (ObjectType 9 / 8) and its sub-objects (sub 0 first)."""

    index: int
    name: str
    object_type: int
    entries: tuple[Entry, ...]


def _u8(index: int, n: int, access: str = "ro") -> Entry:
    return Entry(index, 0, "Highest sub-index supported", UNSIGNED8, access, n)


def objects(identity: Identity, node_id_relative: bool = True) -> list[Entry | Group]:
    """The node's object dictionary: communication (CiA 301) and device profile (CiA 408)
    objects, with the valve's identity."""
    nid = "$NODEID+" if node_id_relative else ""
    history = tuple(
        Entry(ERROR_HISTORY, k, f"Standard error field {k}", UNSIGNED32, "ro", 0)
        for k in range(1, 9)
    )
    return [
        Entry(DEVICE_TYPE, None, "Device type", UNSIGNED32, "ro", PROFILE),
        Entry(ERROR_REGISTER, None, "Error register", UNSIGNED8, "ro", 0),
        Group(
            ERROR_HISTORY,
            "Pre-defined error field",
            8,
            (_u8(ERROR_HISTORY, 0, "rw"), *history),
        ),
        Entry(COB_ID_SYNC, None, "COB-ID SYNC", UNSIGNED32, "rw", 0x80),
        Entry(DEVICE_NAME, None, "Manufacturer device name", VISIBLE_STRING, "const",
              identity.name),
        Entry(SOFTWARE_VERSION, None, "Manufacturer software version", VISIBLE_STRING, "const",
              "ValveBench twin node"),
        Entry(GUARD_TIME, None, "Guard time", UNSIGNED16, "rw", 0),
        Entry(LIFE_TIME_FACTOR, None, "Life time factor", UNSIGNED8, "rw", 0),
        Group(STORE, "Store parameters", 8,
              (_u8(STORE, 1), Entry(STORE, 1, "Save all parameters", UNSIGNED32, "rw", 1))),
        Group(RESTORE, "Restore default parameters", 8,
              (_u8(RESTORE, 1),
               Entry(RESTORE, 1, "Restore all default parameters", UNSIGNED32, "rw", 1))),
        Entry(TIME_STAMP, None, "High resolution time stamp", UNSIGNED32, "rw", 0, pdo=True),
        Entry(COB_ID_EMCY, None, "COB-ID EMCY", UNSIGNED32, "ro", f"{nid}0x80"),
        Entry(HEARTBEAT, None, "Producer heartbeat time", UNSIGNED16, "rw", HEARTBEAT_MS),
        Group(IDENTITY, "Identity object", 9, (
            _u8(IDENTITY, 4),
            Entry(IDENTITY, 1, "Vendor-ID", UNSIGNED32, "ro", identity.vendor_id),
            Entry(IDENTITY, 2, "Product code", UNSIGNED32, "ro", identity.product_code),
            Entry(IDENTITY, 3, "Revision number", UNSIGNED32, "ro", identity.revision),
            Entry(IDENTITY, 4, "Serial number", UNSIGNED32, "ro", identity.serial),
        )),
        Group(RPDO1_COMM, "RPDO1 communication parameter", 9, (
            _u8(RPDO1_COMM, 5),
            Entry(RPDO1_COMM, 1, "COB-ID used by RPDO", UNSIGNED32, "rw", f"{nid}0x200"),
            Entry(RPDO1_COMM, 2, "Transmission type", UNSIGNED8, "rw", 255),
            Entry(RPDO1_COMM, 5, "Event timer (deadline)", UNSIGNED16, "rw", 0),
        )),
        Group(RPDO1_MAP, "RPDO1 mapping parameter", 9, (
            _u8(RPDO1_MAP, 1, "rw"),
            Entry(RPDO1_MAP, 1, "Mapped object 1", UNSIGNED32, "rw", (SETPOINT << 16) | 0x0110),
            # the master's time stamp of the setpoint (0x1013), where it sends one
            Entry(RPDO1_MAP, 2, "Mapped object 2", UNSIGNED32, "rw", 0),
        )),
        Group(TPDO1_COMM, "TPDO1 communication parameter", 9, (
            _u8(TPDO1_COMM, 5),
            Entry(TPDO1_COMM, 1, "COB-ID used by TPDO", UNSIGNED32, "rw", f"{nid}0x180"),
            Entry(TPDO1_COMM, 2, "Transmission type", UNSIGNED8, "rw", 1),
            Entry(TPDO1_COMM, 3, "Inhibit time", UNSIGNED16, "rw", 0),
            Entry(TPDO1_COMM, 5, "Event timer", UNSIGNED16, "rw", 0),
        )),
        Group(TPDO1_MAP, "TPDO1 mapping parameter", 9, (
            _u8(TPDO1_MAP, 3, "rw"),
            Entry(TPDO1_MAP, 1, "Mapped object 1", UNSIGNED32, "rw", (ACTUAL << 16) | 0x0110),
            Entry(TPDO1_MAP, 2, "Mapped object 2", UNSIGNED32, "rw", (STATUS_WORD << 16) | 0x10),
            # the setpoint the valve holds at the SYNC: the command the bench records
            Entry(TPDO1_MAP, 3, "Mapped object 3", UNSIGNED32, "rw", (SETPOINT << 16) | 0x0110),
        )),
        Group(TPDO2_COMM, "TPDO2 communication parameter", 9, (
            _u8(TPDO2_COMM, 5),
            Entry(TPDO2_COMM, 1, "COB-ID used by TPDO", UNSIGNED32, "rw",
                  f"{nid}0x80000280"),  # disabled until a master maps it
            Entry(TPDO2_COMM, 2, "Transmission type", UNSIGNED8, "rw", 1),
            Entry(TPDO2_COMM, 3, "Inhibit time", UNSIGNED16, "rw", 0),
            Entry(TPDO2_COMM, 5, "Event timer", UNSIGNED16, "rw", 0),
        )),
        Group(TPDO2_MAP, "TPDO2 mapping parameter", 9, (
            _u8(TPDO2_MAP, 0, "rw"),
            *(Entry(TPDO2_MAP, k, f"Mapped object {k}", UNSIGNED32, "rw", 0)
              for k in (1, 2, 3)),
        )),
        Entry(CONTROL_WORD, None, "Device control word", UNSIGNED16, "rw", 0, pdo=True),
        Entry(STATUS_WORD, None, "Device status word", UNSIGNED16, "ro", 0, pdo=True),
        Entry(DEVICE_MODE, None, "Device mode", INTEGER8, "rw", DEVICE_MODE_BUS),
        Entry(CONTROL_MODE, None, "Device control mode", INTEGER8, "rw",
              CONTROL_MODE_SPOOL_CLOSED),
        Group(SETPOINT, "Valve spool position setpoint", 9, (
            _u8(SETPOINT, 1),
            Entry(SETPOINT, 1, "Setpoint", INTEGER16, "rw", 0, pdo=True),
        )),
        Group(ACTUAL, "Valve spool position actual value", 9, (
            _u8(ACTUAL, 1),
            Entry(ACTUAL, 1, "Actual value", INTEGER16, "ro", 0, pdo=True),
        )),
        Group(PRESSURE_ACTUAL, "Valve pressure actual value", 9, (
            _u8(PRESSURE_ACTUAL, 1),
            Entry(PRESSURE_ACTUAL, 1, "Load pressure p_A - p_B [0.1 bar]", INTEGER16, "ro", 0,
                  pdo=True),
        )),
        Group(GAIN, "Setpoint scaling (customer gain)", 9, (
            _u8(GAIN, 2),
            Entry(GAIN, 1, "Numerator", INTEGER16, "rw", 1),
            Entry(GAIN, 2, "Denominator", INTEGER16, "rw", 1),
        )),
        Group(ZERO_OFFSET, "Zero correction (customer offset)", 9, (
            _u8(ZERO_OFFSET, 1),
            Entry(ZERO_OFFSET, 1, "Offset", INTEGER16, "rw", 0),
        )),
    ]  # fmt: skip


#: the parameters "save" stores and "load" restores (the customer's and the heartbeat)
STORED = ((GAIN, 1), (GAIN, 2), (ZERO_OFFSET, 1), (HEARTBEAT, None))


def _value(v: int | str, data_type: int) -> str:
    if isinstance(v, str) or data_type == VISIBLE_STRING:
        return str(v)
    return f"0x{v:X}" if v >= 0 else str(v)


def _section(lines: list[str], name: str, e: Entry) -> None:
    lines += [
        f"[{name}]",
        f"ParameterName={e.name}",
        "ObjectType=0x7",
        f"DataType=0x{e.data_type:04X}",
        f"AccessType={e.access}",
        f"DefaultValue={_value(e.default, e.data_type)}",
        f"PDOMapping={int(e.pdo)}",
        "",
    ]


def eds_text(identity: Identity, manufacturer: str, model: str) -> str:
    """The EDS (CiA 306) of the node: file and device info, then every object."""
    table = objects(identity)
    lines = [
        "[FileInfo]",
        f"FileName={identity.name}.eds",
        "FileVersion=1",
        "FileRevision=0",
        "EDSVersion=4.0",
        f"Description=CiA 408 node of the ValveBench twin of {identity.name}",
        "CreatedBy=ValveBench",
        "",
        "[DeviceInfo]",
        f"VendorName={manufacturer}",
        f"VendorNumber=0x{identity.vendor_id:08X}",
        f"ProductName={model}",
        f"ProductNumber=0x{identity.product_code:08X}",
        f"RevisionNumber=0x{identity.revision:08X}",
        "BaudRate_1000=1",
        "SimpleBootUpSlave=1",
        "NrOfRXPDO=1",
        "NrOfTXPDO=2",
        "",
    ]
    mandatory = [
        f"0x{o.index:04X}" for o in table if o.index in (DEVICE_TYPE, ERROR_REGISTER, IDENTITY)
    ]
    lines += ["[MandatoryObjects]", f"SupportedObjects={len(mandatory)}"]
    lines += [f"{k}={v}" for k, v in enumerate(mandatory, 1)] + [""]
    others = [o for o in table if o.index not in (DEVICE_TYPE, ERROR_REGISTER, IDENTITY)]
    lines += ["[OptionalObjects]", f"SupportedObjects={len(others)}"]
    lines += [f"{k}=0x{o.index:04X}" for k, o in enumerate(others, 1)] + [""]
    for o in table:
        if isinstance(o, Entry):
            _section(lines, f"{o.index:04X}", o)
        else:
            lines += [
                f"[{o.index:04X}]",
                f"ParameterName={o.name}",
                f"ObjectType=0x{o.object_type:X}",
                f"SubNumber={len(o.entries)}",
                "",
            ]
            for e in o.entries:
                _section(lines, f"{o.index:04X}sub{e.sub:X}", e)
    return "\n".join(lines)
