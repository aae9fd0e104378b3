"""Transducers as the rig has them: an engineering range mapped linearly onto an analogue
signal range, with optional seeded noise, saturation at the signal's ends and ADC
quantisation — what the rig's sensors emit and what the DAQ scales back (the I/O layer of
the twin's HiL model, paper Fig. 8, and the rig's own sensors for every device)."""

from __future__ import annotations

import datetime
from dataclasses import dataclass
from typing import Any

import numpy as np

from .signals import SignalRange
from .validate import Range, non_negative
from .yamlspec import NUMBER, Key

#: a transducer's accuracy as a data sheet or a calibration certificate states it (any
#: subset; each a ± half-width): % of the span (high − low), % of the reading, an offset in
#: the channel's unit
ACCURACY_KEYS = {
    "pct_fs": Key(NUMBER, False, (Range(0, 100, unit="% of span"),)),
    "pct_reading": Key(NUMBER, False, (Range(0, 100, unit="% of reading"),)),
    "offset": Key(NUMBER, False, (non_negative(),)),
}
#: the longest text a calibration names (its id, its laboratory): a certificate's number and
#: a laboratory's name, not a document
CALIBRATION_TEXT_MAX = 200


def short_text(x: Any) -> str | None:
    """Why ``x`` is no short text (empty, or longer than CALIBRATION_TEXT_MAX), or None."""
    if isinstance(x, str) and len(x) > CALIBRATION_TEXT_MAX:
        return f"{len(x)} characters: at most {CALIBRATION_TEXT_MAX}"
    if isinstance(x, str) and not x.strip():
        return "is empty"
    return None


#: a calibration certificate (ISO/IEC 17025 §6.4, §6.5: a transducer traceable through a
#: calibration): its id, the date it was calibrated and the date the next calibration is
#: due (ISO 8601, YYYY-MM-DD), the laboratory, and the calibration's own uncertainty as the
#: certificate states it (a number in the channel's unit, expanded, k = 2; or its text)
CALIBRATION_KEYS = {
    "id": Key(str, True, (short_text,)),
    "date": Key((str, datetime.date), True),
    "due": Key((str, datetime.date), False),
    "lab": Key(str, False, (short_text,)),
    "uncertainty": Key((str, *NUMBER), False, (short_text,)),
}
#: the share of a calibration interval, counted back from its due date, in which a run
#: warns that the calibration is due soon
DUE_SOON_SHARE = 0.10


@dataclass(frozen=True)
class Accuracy:
    """A transducer's accuracy: systematic errors within ± ``pct_fs`` % of the span,
    ± ``pct_reading`` % of the reading and ± ``offset`` (channel unit), each a rectangular
    distribution (JCGM 100 §4.3.7: only the bounds are known)."""

    pct_fs: float = 0.0
    pct_reading: float = 0.0
    offset: float = 0.0

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Accuracy:
        return cls(**{k: float(v) for k, v in d.items()})

    def as_dict(self) -> dict[str, float]:
        return {k: v for k, v in vars(self).items() if v}

    @property
    def stated(self) -> bool:
        return bool(self.pct_fs or self.pct_reading or self.offset)

    def draw(self, span: float, rng: np.random.Generator) -> tuple[float, float]:
        """One draw of the systematic errors: (gain error, offset [unit]) with the reading
        ``x·(1 + gain) + offset``."""
        gain = rng.uniform(-1.0, 1.0) * self.pct_reading / 100
        offset = rng.uniform(-1.0, 1.0) * self.pct_fs / 100 * span
        offset += rng.uniform(-1.0, 1.0) * self.offset
        return float(gain), float(offset)

    def __str__(self) -> str:
        parts = [
            f"±{self.pct_fs:g} % FS" if self.pct_fs else "",
            f"±{self.pct_reading:g} % of reading" if self.pct_reading else "",
            f"±{self.offset:g}" if self.offset else "",
        ]
        return " ".join(p for p in parts if p) or "not stated"


@dataclass(frozen=True)
class Calibration:
    """The calibration certificate a transducer's accuracy comes from: ``id``, calibrated
    on ``date``, next due on ``due`` (None: not stated), by ``lab``, with the
    certificate's own ``uncertainty`` (as stated)."""

    id: str
    date: datetime.date
    due: datetime.date | None = None
    lab: str | None = None
    uncertainty: str | None = None

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Calibration:
        """A checked CALIBRATION_KEYS mapping (see :func:`calibration_problem`)."""
        u = d.get("uncertainty")
        return cls(
            str(d["id"]),
            _date(d["date"]),
            _date(d["due"]) if d.get("due") is not None else None,
            str(d["lab"]) if d.get("lab") is not None else None,
            None if u is None else (f"{u:g}" if isinstance(u, int | float) else str(u)),
        )

    def status(self, today: datetime.date) -> str:
        """``expired`` past ``due``, ``due soon`` within the last DUE_SOON_SHARE of the
        interval (``date`` … ``due``), else ``valid`` (also without a due date)."""
        if self.due is None:
            return "valid"
        if today > self.due:
            return "expired"
        interval = (self.due - self.date).days
        return "due soon" if (self.due - today).days <= DUE_SOON_SHARE * interval else "valid"

    def as_dict(self) -> dict[str, str]:
        """The certificate's fields as the run record keeps them (dates ISO 8601)."""
        out = {"id": self.id, "date": self.date.isoformat()}
        if self.due is not None:
            out["due"] = self.due.isoformat()
        if self.lab is not None:
            out["lab"] = self.lab
        if self.uncertainty is not None:
            out["uncertainty"] = self.uncertainty
        return out

    def __str__(self) -> str:
        extra = [f"due {self.due.isoformat()}" if self.due else "", self.lab or ""]
        return f"{self.id} ({', '.join([self.date.isoformat(), *filter(None, extra)])})"


def _date(x: Any) -> datetime.date:
    return x if isinstance(x, datetime.date) else datetime.date.fromisoformat(str(x))


def calibration_problem(d: Any) -> tuple[str, str] | None:
    """(key, why) when ``d`` (a checked CALIBRATION_KEYS mapping) is not a calibration —
    a date that is not one, a due date not after the calibration — or None."""
    dates = {}
    for key in ("date", "due"):
        if d.get(key) is None:
            continue
        try:
            dates[key] = _date(d[key])
        except ValueError:
            return key, f"{key} {d[key]!r} is not a date (YYYY-MM-DD)"
    if "due" in dates and dates["due"] <= dates["date"]:
        return "due", f"due {dates['due']} is not after the calibration date {dates['date']}"
    return None


@dataclass(frozen=True)
class Sensor:
    """A transducer: engineering range [low, high] in ``unit`` mapped linearly onto
    ``signal``; ``noise_rms`` in engineering units; ``adc_bits`` quantises the signal range
    (None: no quantisation)."""

    name: str
    unit: str
    low: float
    high: float
    signal: SignalRange
    noise_rms: float = 0.0
    adc_bits: int | None = 16
    #: the stated accuracy (None: not stated) and its calibration certificate
    accuracy: Accuracy | None = None
    calibration: Calibration | None = None
    #: the transducer's actual systematic error (gain, offset [unit]): what a simulated
    #: transducer adds to every reading, ``x·(1 + gain) + offset`` (a real one's is
    #: unknown, within its accuracy); (0, 0) for an ideal one
    error: tuple[float, float] = (0.0, 0.0)

    @property
    def span(self) -> float:
        return float(self.high - self.low)

    def emit(self, value: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray:
        """The signal the sensor puts out for true values ``value`` (engineering units)."""
        x = np.asarray(value, dtype=float)
        if self.error != (0.0, 0.0):
            x = x * (1.0 + self.error[0]) + self.error[1]
        if self.noise_rms and rng is not None:
            x = x + rng.normal(0.0, self.noise_rms, x.shape)
        s = self.signal.min + (x - self.low) / (self.high - self.low) * self.signal.span
        s = np.clip(s, self.signal.min, self.signal.max)
        if self.adc_bits:
            lsb = self.signal.span / (2**self.adc_bits - 1)
            s = self.signal.min + np.round((s - self.signal.min) / lsb) * lsb
        clipped: np.ndarray = s
        return clipped

    def read(self, signal: np.ndarray | float) -> np.ndarray:
        """Engineering value of a signal, as the DAQ scales it back."""
        span = self.high - self.low
        return np.asarray(
            self.low + (np.asarray(signal) - self.signal.min) / self.signal.span * span
        )

    def measure(self, value: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray:
        """``read(emit(value))``: what the rig records for true values ``value``."""
        return self.read(self.emit(value, rng))

    @property
    def resolution(self) -> float:
        """One ADC step in engineering units (0 without quantisation)."""
        if not self.adc_bits:
            return 0.0
        return float((self.high - self.low) / (2**self.adc_bits - 1))

    def at_range_end(self, x: np.ndarray) -> int:
        """How many readings of ``x`` [unit] lie at an end of the range (within half an
        ADC step, or 1 ppm of the span): readings the transducer may have clipped. An end
        at zero is the quantity's floor (a gauge pressure at the tank's 0 bar, a one-way
        meter's no flow), not a clip, and does not count."""
        x = np.asarray(x, dtype=float)
        tol = max(0.5 * self.resolution, 1e-6 * self.span)
        ends = np.zeros(x.shape, bool)
        for end, beyond in ((self.low, x <= self.low + tol), (self.high, x >= self.high - tol)):
            if end != 0.0:
                ends |= beyond
        return int(np.count_nonzero(ends))


def _column(xs: list[float]) -> np.ndarray:
    return np.asarray(xs, dtype=float)[:, None]


class SensorBank:
    """Several sensors measured at once: ``measure`` is :meth:`Sensor.measure` of each,
    vectorised over sensors (one noise draw, one pass of scaling, clipping and
    quantisation for all), for the twin's every chunk."""

    def __init__(self, sensors: list[Sensor]) -> None:
        self.sensors = list(sensors)
        col = _column
        self.low = col([s.low for s in sensors])
        self.span = col([s.high - s.low for s in sensors])
        self.sig_min = col([s.signal.min for s in sensors])
        self.sig_span = col([s.signal.span for s in sensors])
        self.sig_max = self.sig_min + self.sig_span
        self.noise = col([s.noise_rms for s in sensors])
        self.gain = col([1.0 + s.error[0] for s in sensors])
        self.offset = col([s.error[1] for s in sensors])
        self.erring = any(s.error != (0.0, 0.0) for s in sensors)
        self.lsb = col(
            [s.signal.span / (2**s.adc_bits - 1) if s.adc_bits else 0.0 for s in sensors]
        )
        self.quantised = bool(np.any(self.lsb > 0))
        # the same for every call (the real-time twin measures a 1 ms block at a time)
        self.noisy = bool(np.any(self.noise))
        self._q_on = self.lsb > 0
        self._q = np.where(self._q_on, self.lsb, 1.0)

    def measure(self, values: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray:
        """What the rig records for true ``values`` (one row per sensor, engineering units)."""
        x = np.asarray(values, dtype=float)
        if self.erring:
            x = x * self.gain + self.offset
        if rng is not None and self.noisy:
            # drawn sample by sample (all sensors of sample 0, then of sample 1, …), so a
            # record's noise does not depend on the blocks it was measured in (a paced twin
            # measures 1 ms at a time, a catching-up one more, an unpaced one its chunks)
            draws = rng.standard_normal(x.shape[::-1]).T if x.ndim == 2 else None
            x = x + (rng.standard_normal(x.shape) if draws is None else draws) * self.noise
        s = self.sig_min + (x - self.low) / self.span * self.sig_span
        np.clip(s, self.sig_min, self.sig_max, out=s)
        if self.quantised:
            q = self._q
            s = np.where(self._q_on, self.sig_min + np.round((s - self.sig_min) / q) * q, s)
        out: np.ndarray = self.low + (s - self.sig_min) / self.sig_span * self.span
        return out
