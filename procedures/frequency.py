"""Frequency response, stepped sine, flow circuit (ISO 10770-1:2009 clause 8,
performance tests; the −3 dB and −90° figures as servovalve data sheets state them).

Amplitudes: a list of % of rated signal, or a preset — ``servovalve``: ±40 % and ±100 %,
the amplitudes servovalve data sheets quote; ``proportional``: ±5 %, ±25 % and ±90 %.
A flow-based Bode (``output: flow``) is refused where the rig's flow meter cannot follow
the frequencies asked: above the frequency at which the meter's own first-order lag
(the rig's ``meter_lag_ms``) already shifts the phase by 10° (tan 10° / 2πτ; 28 Hz for a
1 ms meter) — the meter's lag would read as the valve's.

Plan: for each amplitude, sines at ``points`` log-spaced frequencies from ``f_start_hz``
to ``f_stop_hz`` (default: 3× the largest catalogue f_−90, else 500 Hz); each runs
``settle`` whole periods (≥ 2 and ≥ 50 ms) and then ``measure`` whole periods (≥ 4 and
≥ 0.1 s), sampled at ≥ 40 samples a period (or at one given ``sample_rate_hz``, e.g. 1 kHz on a
CAN rig, with at least 20 samples a period).

Evaluation per frequency, over the measured periods only: the phasors of the output
(spool position by default, or flow) and of the command by least squares at the
excitation frequency (:func:`analysis.harmonics`; over whole periods this is the single-bin
DFT — not FFT peak picking). The command is put out by a DAC, each sample held for one
sample period T: the valve gets the sine through that hold, ``sin(πfT)/(πfT)`` in
amplitude and half a sample late, which the ratio divides out (:func:`zero_order_hold`),
so the figures are the valve's and do not depend on the rate. Amplitude ratio normalised
to the lowest frequency's, phase unwrapped from the lowest frequency up.

- ``f_minus3db_hz_a<A>``: first frequency where the ratio falls below −3 dB,
  interpolated linearly on log f;
- ``f_minus90deg_hz_a<A>``: first frequency where the phase passes −90°, likewise.

A crossing outside the swept range is "not reached" (None, with the range in the note).

A digital valve (the recorded command is the setpoint it held, ``Recording.native`` its
own samples): the spool's phasor is fitted through the valve's own samples where they
were taken, the command's over the staircase it held (each setpoint from the instant it
took it, not as the DAQ resampled it: a staircase read on a 1 kHz grid is half a DAQ
sample late), both only where the valve held the sine (a pause of the setpoint stream
and the spool's settling after it left out), and the bias the staircase's images and
the uneven answers give that reading is replayed and divided out
(:mod:`procedures.staircase`). A point above half the valve's sample rate, or with too
few undisturbed samples, is not measured (its note says why), nor a figure that needs it.
"""

from __future__ import annotations

import cmath
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any, ClassVar

import numpy as np

from core.validate import Range
from devices.base import Circuit, Recording
from devices.waveforms import Sine

from . import plots, staircase
from .analysis import crossing_log, crossing_log_spread, harmonics
from .base import (
    AMPLITUDES,
    DYNAMIC_CHANNELS,
    MOOG_TERMS,
    Action,
    Characteristic,
    Columns,
    FitEvidence,
    LiveView,
    Param,
    PerAmplitude,
    Plan,
    Quantity,
    RecordedStep,
    Result,
    ValveInfo,
    amp_suffix,
    has_command_dac,
    output_param,
    positive_or_auto,
    with_defaults,
)

RATES_HZ = (1000.0, 2000.0, 5000.0, 10000.0)
MAX_RATE_HZ = RATES_HZ[-1]
MIN_SAMPLES_PER_PERIOD = 20
QUANTITY_LIST = [
    Quantity(
        "f_minus3db_hz",
        "Frequency at −3 dB",
        "Hz",
        "First frequency where the output/command amplitude ratio (normalised to the lowest "
        "frequency's) falls below −3 dB, interpolated linearly on log f; phasors by least "
        "squares at the excitation frequency over whole measured periods; the command "
        "DAC's hold of a sample period T (sinc amplitude sin(πfT)/(πfT), delay T/2) "
        "divided out.",
        0.1,
        MOOG_TERMS,
        "on the spool position by default (output: flow for the flow)",
    ),
    Quantity(
        "f_minus90deg_hz",
        "Frequency at −90°",
        "Hz",
        "First frequency where the phase (unwrapped from the lowest frequency up) passes "
        "−90°, interpolated linearly on log f; the command DAC's half-sample delay "
        "divided out.",
        0.1,
        MOOG_TERMS,
        "on the spool position by default (output: flow for the flow)",
    ),
]
QUANTITIES = tuple(q.key for q in QUANTITY_LIST)
#: amplitude presets (% of rated signal)
PRESETS = {"servovalve": [40, 100], "proportional": [5, 25, 90]}
#: a flow-based Bode goes at most up to where the flow meter's lag alone is this [°]
METER_PHASE_LIMIT_DEG = 10.0


def _amplitudes(x: Any) -> str | None:
    """A list of amplitudes, or a preset's name."""
    if isinstance(x, str):
        return None if x in PRESETS else f"{x!r} is not a preset ({', '.join(PRESETS)})"
    return AMPLITUDES(x)


def meter_bandwidth_hz(meter_lag_ms: float) -> float:
    """The highest frequency [Hz] a flow meter of time constant ``meter_lag_ms`` follows
    within METER_PHASE_LIMIT_DEG of phase."""
    return math.tan(math.radians(METER_PHASE_LIMIT_DEG)) / (2 * math.pi * meter_lag_ms * 1e-3)


class Frequency(PerAmplitude):
    name = "frequency"
    title = "Frequency response"
    circuit = Circuit.FLOW
    params: ClassVar[Mapping[str, Param]] = {
        "amplitudes_pct": Param(
            (list, str),
            [5, 25, 90],
            _amplitudes,
            "sine amplitudes, % signal, or a preset (servovalve: 40, 100; proportional: 5, 25, 90)",
        ),
        "f_start_hz": Param(
            (int, float), 1.0, Range(0, 5000, low_open=True, unit="Hz"), "lowest frequency"
        ),
        "f_stop_hz": Param(
            (int, float, str),
            "auto",
            positive_or_auto("Hz"),
            "highest frequency (auto: 3× catalogue f_−90)",
        ),
        "points": Param((int,), 25, Range(3, 200, integer=True), "frequencies per amplitude"),
        "output": output_param(),
        "sample_rate_hz": Param(
            (int, float, str),
            "auto",
            positive_or_auto("Hz"),
            "one rate for every frequency (auto: ≥ 40 samples a period, 1–10 kHz)",
        ),
    }
    live = LiveView(kind="bode", series=("spool",), title="amplitude ratio [dB] over f [Hz]")
    compared = QUANTITIES

    quantity_list = QUANTITY_LIST

    def true_value(self, name: str, params: Any, supply_bar: float) -> float | None:
        """The twin's own noise-free Bode figures at that amplitude (spool model, input
        side included), searched from a tenth of f_n to four times it."""
        from twin.truth import bode_figures

        base, _, amp = name.rpartition("_a")
        if base not in QUANTITIES:
            return None
        fn = params.natural_frequency_hz
        f3, f90 = bode_figures(params, float(amp) / 100, fn / 10, fn * 4)
        value = f3 if base == "f_minus3db_hz" else f90
        return float(value) if math.isfinite(value) else None

    def resolve(self, params: Mapping[str, Any], supply_bar: float) -> dict[str, Any]:
        """A preset's amplitudes as the list they stand for."""
        p = with_defaults(params, self.params)
        if isinstance(p["amplitudes_pct"], str):
            p["amplitudes_pct"] = list(PRESETS[p["amplitudes_pct"]])
        return p

    def characteristics(self, params: Mapping[str, Any]) -> list[Characteristic]:
        return super().characteristics(self.resolve(params, 0.0))

    def rig_problems(self, params: Mapping[str, Any], rig: Any) -> list[tuple[str, str]]:
        """A flow output refused beyond what the rig's flow meter follows."""
        if params.get("output") != "flow":
            return []
        lag = float(rig.hydraulics.meter_lag_ms)
        top = meter_bandwidth_hz(lag)
        f_stop = params.get("f_stop_hz", "auto")
        asked = "auto (3× the catalogue's f_−90)" if f_stop == "auto" else f"{f_stop:g} Hz"
        if f_stop == "auto" or f_stop > top:
            return [
                (
                    "output",
                    f"the flow meter ({lag:g} ms) follows up to {top:.3g} Hz within "
                    f"{METER_PHASE_LIMIT_DEG:g}° of phase; f_stop_hz {asked} asks for more "
                    "(measure the spool, or lower f_stop_hz)",
                )
            ]
        return []

    def catalogue_figure(self, name: str, valve: ValveInfo, supply_bar: float) -> float | None:
        base, _, amp = name.rpartition("_a")
        if base not in QUANTITIES:
            return None
        for b in valve.bode(float(amp)):
            if b.get(base):
                return float(b[base])
        return None

    def check(
        self, params: Mapping[str, Any], valve: ValveInfo, max_rate_hz: float
    ) -> list[tuple[str, str]]:
        """A fixed sample rate within the device's, and the sweep's top within what it
        carries at 20 samples a period and above its start."""
        rate = params.get("sample_rate_hz", "auto")
        if rate != "auto" and rate > max_rate_hz:
            return [("sample_rate_hz", f"{rate:g} Hz exceeds the DAQ's {max_rate_hz:g} Hz")]
        top_rate = min(max_rate_hz, MAX_RATE_HZ) if rate == "auto" else rate
        top = top_rate / MIN_SAMPLES_PER_PERIOD
        f_stop = params.get("f_stop_hz", "auto")
        if f_stop == "auto":
            return []
        if f_stop > top:
            return [
                (
                    "f_stop_hz",
                    f"{f_stop:g} Hz needs more than the {top_rate:g} Hz sample rate can carry "
                    f"(at most {top:g} Hz at {MIN_SAMPLES_PER_PERIOD} samples a period)",
                )
            ]
        if f_stop <= params.get("f_start_hz", 1.0):
            return [
                ("f_stop_hz", f"{f_stop:g} Hz must lie above f_start_hz {params['f_start_hz']:g}")
            ]
        return []

    def rate_hint(self, max_rate_hz: float) -> str:
        return f"keep f_stop_hz <= {max_rate_hz / MIN_SAMPLES_PER_PERIOD:g}"

    def catalogue_comparison(self, valve: ValveInfo) -> dict[str, Any] | None:
        rows = valve.bode()
        cats = [r[k] for r in rows for k in QUANTITIES if r.get(k)]
        if not cats:
            return None
        return {
            "amplitudes_pct": sorted({float(r["amplitude_pct"]) for r in rows}),
            "f_start_hz": min(cats) / 10,
            "f_stop_hz": max(cats) * 3,
        }

    def plots(
        self, curves: Mapping[str, Any], valve: ValveInfo, checks: Sequence[Any]
    ) -> list[str]:
        return [plots.bode(curves, valve.bode(), self.title, checks)] if curves else []

    def plan(self, params: Mapping[str, Any], valve: ValveInfo, supply_bar: float) -> Plan:
        p = self.resolve(params, supply_bar)
        p["f_stop_hz"] = stop_frequency(p, valve)
        actions = []
        for a in p["amplitudes_pct"]:
            for f in frequencies(p, valve):
                settle, measure = periods_for(f)
                actions.append(
                    Action(
                        self.circuit,
                        supply_bar,
                        Sine(a / 100, float(f), settle + measure),
                        rate_for(f)
                        if p["sample_rate_hz"] == "auto"
                        else float(p["sample_rate_hz"]),
                        f"±{a:g} % at {f:.3g} Hz",
                        channels=DYNAMIC_CHANNELS,
                    )
                )
        return Plan(self.name, p, actions)

    def evaluate(self, recordings: Sequence[Recording], plan: Plan, valve: ValveInfo) -> Result:
        res = Result(self.name)
        channel = plan.params["output"]
        n = int(plan.params["points"])
        settle = staircase.settling_s(valve)
        for i, amp in enumerate(plan.params["amplitudes_pct"]):
            recs = recordings[i * n : (i + 1) * n]
            f = np.array([r.waveform["frequency_hz"] for r in recs])
            sfx = amp_suffix(amp)
            # a digital valve's point: its own samples (procedures/staircase.py), or why
            # it is not measured; the curve goes up to the first that is not
            points: list[staircase.Sampled | complex | str] = [
                staircase.sampled(r, channel, settle)
                if digital(r, channel)
                else response(r, channel)
                for r in recs
            ]
            # a sweep a digital valve answered is read through its own samples at every
            # point: one without them (no answers while it ran) is not measured either
            if any(isinstance(pt, staircase.Sampled) for pt in points):
                points = [
                    pt if not isinstance(pt, complex) else "no samples of the valve's own"
                    for pt in points
                ]
            cut = next((k for k, pt in enumerate(points) if isinstance(pt, str)), len(points))
            own = [pt for pt in points[:cut] if isinstance(pt, staircase.Sampled)]
            model = None
            if own:
                h, read, model = staircase.corrected(own)
            else:
                h = np.array([pt for pt in points[:cut] if isinstance(pt, complex)])
                read = h
            # the curve up to the first point not measured, or not finite
            bad = np.flatnonzero(~np.isfinite(h))
            if bad.size:
                cut = int(bad[0])
                points[cut] = points[cut] if isinstance(points[cut], str) else "not finite"
                h, read, own = h[:cut], read[:cut], own[:cut]
            if not h.size or abs(h[0]) < 1e-3:
                why = points[0] if isinstance(points[0], str) else f"no {channel} response"
                for q in QUANTITIES:
                    res.missing(q + sfx, f"{why} at ±{amp:g} %")
                continue
            f = f[:cut]
            mag_db = 20 * np.log10(np.abs(h) / abs(h[0]))
            phase = np.degrees(np.unwrap(np.angle(h)))
            phase -= 360 * round(phase[0] / 360)
            res.curves[f"a{amp:g}"] = {"f_hz": f, "magnitude_db": mag_db, "phase_deg": phase}
            span = f"not reached in {f[0]:.3g}–{f[-1]:.3g} Hz"
            if cut < len(points):
                span = (
                    f"not reached up to {f[-1]:.3g} Hz; {recs[cut].waveform['frequency_hz']:.3g}"
                    f" Hz not measured: {points[cut]}"
                )
            res.set("f_minus3db_hz" + sfx, crossing_log(f, mag_db, -3.0), span)
            res.set("f_minus90deg_hz" + sfx, crossing_log(f, phase, -90.0), span)
            if own:
                note = (
                    "read through the valve's own samples; the bias of its held staircase's "
                    "images and its uneven answers not corrected: no second-order fit of "
                    "its curve"
                )
                if model is not None:
                    bias = read / h  # what the replay divided out
                    worst = int(np.argmax(np.abs(np.log(bias))))
                    note = (
                        f"read through the valve's own samples: the bias of its held "
                        f"staircase's images and its uneven answers divided out (at most "
                        f"{20 * math.log10(abs(bias[worst])):+.2f} dB, "
                        f"{math.degrees(cmath.phase(bias[worst])):+.1f}° at "
                        f"{f[worst]:.3g} Hz), replayed through a second-order fit "
                        f"(f_n {model.fn_hz:.4g} Hz, ξ {model.xi:.3g})"
                    )
                for q in QUANTITIES:
                    if res.characteristics.get(q + sfx) is not None:
                        res.notes[q + sfx] = note
            # the interpolation between the swept points: a rectangular ± its bound
            for name, y, level in (
                ("f_minus3db_hz", mag_db, -3.0),
                ("f_minus90deg_hz", phase, -90.0),
            ):
                res.method_u[name + sfx] = crossing_log_spread(f, y, level) / math.sqrt(3)
        return res

    def fit_evidence(
        self,
        step: RecordedStep,
        curves: Mapping[str, Any],
        recordings: Callable[[], Iterable[Columns]],
        label: str,
    ) -> FitEvidence | None:
        """The spool's frequency responses per amplitude and the Bode figures, made
        non-increasing with amplitude as a valve file requires (velocity saturation only
        lowers them) where noise put one a hair above."""
        from twin.identify import BodeData

        if step.params.get("output", "spool") != "spool":
            return None
        ev = FitEvidence()
        for key, c in curves.items():
            if isinstance(c, dict) and "f_hz" in c:
                ev.bodes.append(
                    BodeData(
                        float(key[1:]) / 100,
                        np.asarray(c["f_hz"], float),
                        np.asarray(c["magnitude_db"], float),
                        np.asarray(c["phase_deg"], float),
                        f"{label} bode ±{key[1:]} %",
                    )
                )
        ch = step.characteristics
        amps = sorted({float(k.rpartition("_a")[2]) for k in ch if k.startswith("f_minus")})
        rows = []
        for a in amps:
            row: dict[str, float] = {"amplitude_pct": a}
            for q in QUANTITIES:
                v = ch.get(f"{q}_a{a:g}")
                if v:
                    row[q] = round(v, 3)
            if len(row) > 1:
                rows.append(row)
        for q in QUANTITIES:
            top = math.inf
            for row in rows:
                if q in row:
                    row[q] = top = min(row[q], top)
        if rows:
            ev.figures["frequency_response"] = rows
        return ev


PROCEDURE = Frequency()


def stop_frequency(params: Mapping[str, Any], valve: ValveInfo) -> float:
    """The sweep's top: as given, or 3× the largest catalogue f_−90 (or 4× f_−3dB), at
    most what the sample rate carries at 20 samples a period."""
    f = params.get("f_stop_hz", "auto")
    if f != "auto":
        return float(f)
    rate = params.get("sample_rate_hz", "auto")
    cap = (MAX_RATE_HZ if rate == "auto" else float(rate)) / MIN_SAMPLES_PER_PERIOD
    tops = [3 * r["f_minus90deg_hz"] for r in valve.bode() if r.get("f_minus90deg_hz")]
    tops += [4 * r["f_minus3db_hz"] for r in valve.bode() if r.get("f_minus3db_hz")]
    return min(max(tops) if tops else 500.0, cap)


def frequencies(params: Mapping[str, Any], valve: ValveInfo) -> np.ndarray:
    p = with_defaults(params, PROCEDURE.params)
    return np.geomspace(p["f_start_hz"], stop_frequency(p, valve), int(p["points"]))


def rate_for(f: float) -> float:
    """The lowest standard rate with ≥ 40 samples a period (at most 10 kHz)."""
    for r in RATES_HZ:
        if r >= 40 * f:
            return r
    return MAX_RATE_HZ


def periods_for(f: float) -> tuple[int, int]:
    """(settle, measure) whole periods at f."""
    return max(2, math.ceil(0.05 * f)), max(4, math.ceil(0.1 * f))


def zero_order_hold(f_hz: float, sample_rate_hz: float) -> complex:
    """The fundamental of a sine's samples held for a sample period T = 1/rate (a DAC's
    output) relative to the sine: ``sin(πfT)/(πfT) · e^(−jπfT)`` — the hold's sinc
    amplitude and its half-sample delay."""
    x = math.pi * f_hz / sample_rate_hz
    return complex(math.sin(x) / x * complex(math.cos(x), -math.sin(x))) if x else 1.0 + 0j


def digital(rec: Recording, channel: str) -> bool:
    """Whether the recording is a digital valve's with its own samples of ``channel``
    (read by :mod:`procedures.staircase`)."""
    return channel in rec.native and not has_command_dac(rec)


def response(rec: Recording, channel: str) -> complex:
    """Output/command phasor ratio over the measured periods of one sine recording, for
    the command the valve got: the sine's samples (the command channel) held for a sample
    period by the DAC, whose hold (:func:`zero_order_hold` at the recording's rate) is
    divided out — the valve's own response, whatever the rate. A recording whose
    recorded command is the setpoint a valve held (no DAC): nothing is divided out —
    a digital valve's with its own samples is :mod:`procedures.staircase`'s."""
    f = rec.waveform["frequency_hz"]
    settle, _ = periods_for(f)
    sel = rec.t >= settle / f - 1e-12
    t = rec.t[sel]
    out, command = harmonics(t, np.column_stack([rec[channel][sel], rec["command"][sel]]), f)
    # a digital valve's recorded command is what it held: no DAC's hold to divide out
    hold = zero_order_hold(f, rec.sample_rate_hz) if has_command_dac(rec) else 1.0
    return complex(out / (command * hold))
