"""The rig's CAN protocol, its codec: the DBC file (``devices/can/rig.dbc``) is the
contract; this module loads it with cantools and holds what both sides share — message
encoding and decoding, the codes of circuits, states and faults, the measurement and
monitor signals and their ranges (``devices/can/rig_dbc.md``)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import can
import cantools

from core.channels import DAQ_MAX_RATE_HZ, Circuit

DBC_PATH = Path(__file__).with_name("rig.dbc")
_db = cantools.database.load_file(DBC_PATH)
assert isinstance(_db, cantools.database.can.Database), f"{DBC_PATH} is not a CAN database"
DB: cantools.database.can.Database = _db


def _choices(message_name: str, signal_name: str) -> dict[int, str]:
    """A signal's value table (``VAL_``) from the DBC: code -> name."""
    sig = DB.get_message_by_name(message_name).get_signal_by_name(signal_name)
    return {int(code): str(name) for code, name in (sig.choices or {}).items()}


#: the decode tables, from the DBC's value tables (never a second copy)
_CIRCUITS = _choices("MANIFOLD", "MF_CIRCUIT")
CIRCUIT_CODE = {
    (None if name == "isolated" else Circuit(name)): code for code, name in _CIRCUITS.items()
}
CODE_CIRCUIT = {v: k for k, v in CIRCUIT_CODE.items()}
_STATE_NAMES = _choices("STATUS", "ST_STATE")
STATES = tuple(_STATE_NAMES[i] for i in range(len(_STATE_NAMES)))
_FAULTS = _choices("STATUS", "ST_FAULTS")
FAULT_BITS = tuple(_FAULTS[1 << i] for i in range(len(_FAULTS)))
_GEN_KINDS = {name: code for code, name in _choices("GEN_CONFIG", "GEN_KIND").items()}
GEN_TABLE, GEN_SINE, GEN_CHIRP = (_GEN_KINDS[k] for k in ("table", "sine", "chirp"))
#: the served twin's adjust channel (TWIN_ADJUST, HiL only): parameter code -> name of
#: :class:`twin.params.ValveParams`, and back
ADJUSTABLE = _choices("TWIN_ADJUST", "TA_PARAM")
ADJUST_CODE = {name: code for code, name in ADJUSTABLE.items()}

#: highest sample rate the DAQ streams sample by sample (3 measurement frames a sample,
#: see bus_load); above it the DAQ samples into its buffer and transfers blocks
MAX_STREAM_RATE_HZ = 1000.0
#: highest hardware-timed sample rate of the DAQ (buffered, block transfer)
MAX_BUFFERED_RATE_HZ = DAQ_MAX_RATE_HZ
BITRATE = 1_000_000


#: cycle times from the DBC (``GenMsgCycleTime``): status 50 Hz (a 100 ms heartbeat
#: limit then allows for four lost or late frames), monitor frames 10 Hz
def _cycle_hz(name: str) -> float:
    cycle = DB.get_message_by_name(name).cycle_time
    assert cycle, f"{DBC_PATH}: {name} has no GenMsgCycleTime"
    return 1000.0 / cycle


STATUS_HZ = _cycle_hz("STATUS")
MONITOR_HZ = _cycle_hz("MONITOR_A")
#: a step in a point table is a ramp this short [s]
STEP_EDGE_S = 1e-6

#: what each measurement frame carries, DBC signal -> channel (besides its ``<X>_SEQ``);
#: ``clock`` is the DAQ's timestamp [s], modulo 0.65535 s
MEASUREMENT_SIGNALS = {
    "MEAS_A": {"A_COMMAND": "command", "A_SPOOL": "spool", "A_FLOW": "flow"},
    "MEAS_B": {"B_P_A": "p_a", "B_P_B": "p_b", "B_P_P": "p_p"},
    "MEAS_C": {"C_P_T": "p_t", "C_TANK_FLOW": "tank_flow", "C_TIME": "clock"},
}
#: the device channels the measurement frames carry
MEASURED_CHANNELS = tuple(
    ch for signals in MEASUREMENT_SIGNALS.values() for ch in signals.values() if ch != "clock"
)
#: what the monitor frames carry (10 Hz, for ``read()`` when idle), DBC signal -> channel
MONITOR_SIGNALS = {
    "MONITOR_A": {
        "MA_COMMAND": "command",
        "MA_SPOOL": "spool",
        "MA_FLOW": "flow",
        "MA_TANK_FLOW": "tank_flow",
    },
    "MONITOR_B": {"MB_P_A": "p_a", "MB_P_B": "p_b", "MB_P_P": "p_p", "MB_P_T": "p_t"},
}


def message(name: str, **signals: Any) -> can.Message:
    """A frame of DBC message ``name`` with its signals encoded."""
    m = DB.get_message_by_name(name)
    return can.Message(arbitration_id=m.frame_id, data=m.encode(signals), is_extended_id=False)


#: (minimum, maximum) of every DBC signal, from the DBC
SIGNAL_RANGES = {
    s.name: (float(s.minimum), float(s.maximum))
    for m in DB.messages
    for s in m.signals
    if s.minimum is not None and s.maximum is not None
}


def adjust_frame(param: str, value: float) -> can.Message:
    """The TWIN_ADJUST frame that sets the served twin's parameter ``param`` (one of
    :data:`ADJUSTABLE`, in its unit) to ``value``; ValueError for another parameter or a
    value the frame cannot carry (not finite, outside the signal's range)."""
    if param not in ADJUST_CODE:
        raise ValueError(
            f"{param!r} is not adjustable over the adjust channel "
            f"(adjustable: {', '.join(ADJUST_CODE)})"
        )
    lo, hi = SIGNAL_RANGES["TA_VALUE"]
    if not (isinstance(value, int | float) and math.isfinite(value) and lo <= value <= hi):
        raise ValueError(f"{param}={value!r}: not a finite number within {lo:g} … {hi:g}")
    return message("TWIN_ADJUST", TA_PARAM=ADJUST_CODE[param], TA_VALUE=float(value))


def saturated(name: str, **signals: float) -> can.Message:
    """Like :func:`message`, with every value held within its DBC signal's range — what a
    DAQ sends for a reading its field cannot carry (the driver reports such values)."""
    clipped = {}
    for key, value in signals.items():
        lo, hi = SIGNAL_RANGES[key]
        clipped[key] = min(max(float(value), lo), hi)
    return message(name, **clipped)


def channel_frames(
    table: dict[str, dict[str, str]], values: dict[str, float], seq: int | None = None
) -> list[can.Message]:
    """The frames of ``table`` (MEASUREMENT_SIGNALS or MONITOR_SIGNALS) carrying the
    channel ``values``, saturated at their DBC ranges; measurement frames get ``seq``."""
    frames = []
    for name, signals in table.items():
        sig = {s: values[ch] for s, ch in signals.items()}
        if seq is not None:
            sig[f"{name[-1]}_SEQ"] = seq
        frames.append(saturated(name, **sig))
    return frames


def decode(msg: can.Message) -> tuple[str, dict[str, Any]]:
    """(message name, signals) of a received frame; KeyError for an unknown id,
    ValueError/DecodeError for a frame of the wrong length or content."""
    m = DB.get_message_by_frame_id(msg.arbitration_id)
    if len(msg.data) != m.length:
        raise ValueError(f"{m.name}: {len(msg.data)} data bytes, expected {m.length}")
    signals = m.decode(bytes(msg.data), decode_choices=False, scaling=True)
    assert isinstance(signals, dict)
    return m.name, signals


def faults_of(bits: int) -> tuple[str, ...]:
    return tuple(name for i, name in enumerate(FAULT_BITS) if bits >> i & 1)


def fault_bits(names: set[str]) -> int:
    return sum(1 << i for i, name in enumerate(FAULT_BITS) if name in names)
