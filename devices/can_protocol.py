"""The rig's CAN protocol: the DBC file (``devices/rig.dbc``) is the contract; this module
loads it with cantools and holds what both sides share — codes, the waveform ↔ generator
mapping, and the bus budget (``devices/rig_dbc.md``)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import cantools
import numpy as np

from twin.circuits import Circuit

from .waveforms import Arbitrary, Chirp, Hold, Ramp, Sine, Steps, Waveform

DBC_PATH = Path(__file__).with_name("rig.dbc")
DB = cantools.database.load_file(DBC_PATH)

CIRCUIT_CODE = {None: 0, Circuit.FLOW: 1, Circuit.BLOCKED: 2, Circuit.LEAKAGE: 3}
CODE_CIRCUIT = {v: k for k, v in CIRCUIT_CODE.items()}
STATES = ("idle", "configuring", "settled", "running", "safe", "fault")
FAULT_BITS = ("estop", "overpressure", "supply_low", "not_settled", "sensor", "generator")
GEN_TABLE, GEN_SINE, GEN_CHIRP = 0, 1, 2

#: highest sample rate the DAQ streams sample by sample (3 measurement frames a sample,
#: see bus_load)
MAX_STREAM_RATE_HZ = 1000.0
BITRATE = 1_000_000
#: status 50 Hz (a 100 ms heartbeat limit then allows for four lost or late frames),
#: monitor frames 10 Hz
STATUS_HZ = 50.0
MONITOR_HZ = 10.0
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
    return m.name, m.decode(bytes(msg.data), decode_choices=False, scaling=True)


def faults_of(bits: int) -> tuple[str, ...]:
    return tuple(name for i, name in enumerate(FAULT_BITS) if bits >> i & 1)


def fault_bits(names: set[str]) -> int:
    return sum(1 << i for i, name in enumerate(FAULT_BITS) if name in names)


# ---- waveforms over the generator ------------------------------------------------------
def table_points(w: Waveform) -> list[tuple[float, float]]:
    """A piecewise-linear point table that renders like ``w`` (for non-sine waveforms)."""
    if isinstance(w, Ramp):
        return list(w.points)
    if isinstance(w, Hold):
        return [(0.0, w.level), (w.duration_s, w.level)]
    if isinstance(w, Steps):
        pts: list[tuple[float, float]] = []
        n = len(w.levels)
        for i, lv in enumerate(w.levels):
            end = (i + 1) * w.hold_s - (STEP_EDGE_S if i < n - 1 else 0.0)
            pts += [(i * w.hold_s, lv), (end, lv)]  # each level holds up to its next edge
        return pts
    if isinstance(w, Arbitrary):
        t = np.arange(w.values.size) / w.sample_rate_hz
        return list(zip(t.tolist(), w.values.tolist(), strict=True))
    raise ValueError(f"no point table for a {w.kind} waveform")


def generator_frames(w: Waveform, rate_hz: float, run_id: int) -> list[can.Message]:
    """The frames that load ``w`` into the DAQ's generator (not yet started)."""

    def config(kind: int, points: int = 0, periods: int = 0) -> can.Message:
        return message(
            "GEN_CONFIG",
            GEN_KIND=kind,
            GEN_RATE=round(rate_hz),
            GEN_POINTS=points,
            GEN_PERIODS=periods,
            GEN_RUN_ID=run_id,
        )

    if isinstance(w, Sine):
        return [
            config(GEN_SINE, periods=w.periods),
            message(
                "GEN_SINE",
                SINE_AMPLITUDE=w.amplitude,
                SINE_OFFSET=w.offset,
                SINE_FREQUENCY=w.frequency_hz,
            ),
        ]
    if isinstance(w, Chirp):
        return [
            config(GEN_CHIRP),
            message("GEN_CHIRP", CHIRP_F_START=w.f_start_hz, CHIRP_F_STOP=w.f_stop_hz),
            message(
                "GEN_CHIRP_B",
                CHIRP_DURATION=w.duration_s,
                CHIRP_AMPLITUDE=w.amplitude,
                CHIRP_LOG=int(w.method.startswith("log")),
            ),
        ]
    pts = table_points(w)
    if len(pts) > 65535:
        raise ValueError(f"{len(pts)} points exceed the generator's table of 65535")
    return [
        config(GEN_TABLE, points=len(pts)),
        *(message("GEN_POINT", PT_INDEX=i, PT_TIME=t, PT_LEVEL=v) for i, (t, v) in enumerate(pts)),
    ]


@dataclass
class GeneratorSetup:
    """What the DAQ side has received of a generator program."""

    kind: int = GEN_TABLE
    rate_hz: float = 1000.0
    n_points: int = 0
    periods: int = 0
    run_id: int = 0
    sine: dict[str, float] | None = None
    chirp: dict[str, float] | None = None
    points: dict[int, tuple[float, float]] | None = None

    def waveform(self) -> Waveform:
        """The waveform the DAQ plays; ValueError if the program is incomplete."""
        if self.kind == GEN_SINE and self.sine:
            return Sine(
                self.sine["SINE_AMPLITUDE"],
                self.sine["SINE_FREQUENCY"],
                self.periods,
                self.sine["SINE_OFFSET"],
            )
        if self.kind == GEN_CHIRP and self.chirp and "CHIRP_DURATION" in self.chirp:
            c = self.chirp
            return Chirp(
                c["CHIRP_AMPLITUDE"],
                c["CHIRP_F_START"],
                c["CHIRP_F_STOP"],
                c["CHIRP_DURATION"],
                "logarithmic" if c["CHIRP_LOG"] else "linear",
            )
        pts = self.points or {}
        if self.kind == GEN_TABLE and self.n_points >= 2 and len(pts) == self.n_points:
            ordered = [pts[i] for i in range(self.n_points)]
            return Ramp([(round(t, 6), max(-1.0, min(1.0, v))) for t, v in ordered])
        raise ValueError("generator program incomplete")


# ---- bus budget ---------------------------------------------------------------------------
def frame_bits(data_bytes: int, extended: bool = False) -> int:
    """Worst-case bits on the wire of one classic CAN data frame, bit stuffing included.

    Standard frame: SOF 1, identifier 11, RTR 1, IDE 1, r0 1, DLC 4, data 8n, CRC 15 —
    the 34 + 8n bits that are stuffed, worst case one stuff bit per 4 after the first —
    then CRC delimiter 1, ACK 2, EOF 7 and interframe space 3 (13, not stuffed).
    Extended frames add 20 stuffed bits. 8 data bytes: 135 bits.
    """
    stuffed = 34 + 8 * data_bytes + (20 if extended else 0)
    return stuffed + (stuffed - 1) // 4 + 13


def bus_load(sample_rate_hz: float = MAX_STREAM_RATE_HZ) -> dict[str, float]:
    """Worst-case bus load while acquiring at ``sample_rate_hz``: three 8-byte measurement
    frames per sample, status at 50 Hz, two monitor frames at 10 Hz."""
    bits_meas = 3 * frame_bits(8) * sample_rate_hz
    bits_status = frame_bits(DB.get_message_by_name("STATUS").length) * STATUS_HZ
    bits_monitor = 2 * frame_bits(8) * MONITOR_HZ
    total = bits_meas + bits_status + bits_monitor
    return {
        "sample_rate_hz": sample_rate_hz,
        "bits_per_s": total,
        "load_pct": total / BITRATE * 100,
        "measurement_bits_per_s": bits_meas,
    }


def max_rate_for(load_pct: float = 60.0) -> float:
    """The highest sample rate whose worst-case load stays within ``load_pct``."""
    fixed = bus_load(0.0)["bits_per_s"]
    return math.floor((load_pct / 100 * BITRATE - fixed) / (3 * frame_bits(8)))
