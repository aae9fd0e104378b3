"""Run records as the files measurement tools read: ASAM MDF 4 (asammdf: CANape, ETAS,
asammdf's GUI) and NI TDMS (npTDMS: DIAdem, LabVIEW) — ``bench export RUN... --format
mdf4|tdms``.

One file per run. Every completed acquisition of the run, every channel it sampled (a
channel the DAQ did not sample is left out), each with its unit and a comment saying what
it is; the run's metadata (run id, bench, valve, serial, operator, device, recipe and its
hash, software, outcome, time base) on the file; each acquisition's own (procedure,
step, circuit, sample rate, supply) on its group, with a one-line description; its
waveform (JSON, tens of kB for a long one) apart, under a name: the MDF attachment
``<acquisition>.waveform.json``, the TDMS group property ``waveform_json``.

Results (``result.<procedure>.<characteristic>``, every finite characteristic) are
typed, as the tools show them:

- MDF: the last channel group, ``results``: one float64 channel per result, one sample
  (its value, at the end of the run), with its unit — the channel list and plot of
  asammdf's GUI, CANape and ``MDF.get("result.flow.hysteresis_pct")`` show it; its
  comment says it in words (``Hysteresis: 0.202 ± 0.017 % (max 1: pass, rule
  simple)``) and holds the other fields as ASAM ``common_properties``: ``U``,
  ``nominal``, ``min``, ``max`` (``type="float"`` with the unit), ``k``, ``title``,
  ``decision``, ``rule``.
- TDMS: file (root) properties, as DIAdem's and LabVIEW's property views list them:
  ``result.<p>.<c>`` the value (double), and beside it ``.unit``, ``.title``, ``.U``,
  ``.k``, ``.nominal``, ``.min``, ``.max`` (doubles) and ``.decision``, ``.rule``.

A field that does not apply (no limit, no U) is left out.

One time base per run: a twin's samples are at simulated time, so its acquisitions are
laid end to end in the order run (each starts one sample period after the previous one
ended); a rig's acquisitions start where they started on the wall clock (s since the
run's start). The file says which (``time_base``). ``command`` and ``spool``, relative
(``rel``) in the record, are exported in % (unit ``%``) as the reports show them.

- MDF 4.10: one channel group per acquisition, named by its acquisition name
  (``01-flow-001``), its comment a ``CGcomment``: the description as its text and the
  acquisition's metadata as typed ``common_properties``. Channel names are
  unique in the file — ``s01a02.flow`` (step 1, acquisition 2), so ``MDF.get(name)``
  needs no group — with the plain name (``flow``) as display name and in the comment.
  The header's start time is the run's start and every group's time channel is on the
  run's time base; the header comment states the time base and carries the run's
  metadata as ``common_properties`` (ASAM's XML), author = operator, department =
  bench, project = recipe, subject = valve and serial.
- TDMS: one group per acquisition, its properties the acquisition's metadata and its
  ``channel_prefix``; a ``t`` channel [s, the run's time base] and every sampled channel
  with ``unit_string``, ``description`` and the waveform properties ``wf_start_time``
  (the run's start, UTC), ``wf_start_offset`` (the acquisition's first sample on the
  run's time base), ``wf_increment`` (1 / sample rate); the file's (root) properties
  the run's metadata.
"""

from __future__ import annotations

import datetime as dt
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any
from xml.sax.saxutils import escape

import numpy as np

from .record import RunRecord

#: what each channel is (MDF channel comment, TDMS description)
CHANNEL_COMMENTS = {
    "t": "time since the start of the acquisition",
    "command": "command to the valve, % of the rated signal (-100 … 100 %)",
    "command_signal": "command to the valve in its signal unit (V or mA)",
    "spool": "spool position, % of the stroke (-100 … 100 %)",
    "flow": "flow through the flow meter (port A to B)",
    "p_a": "pressure at port A",
    "p_b": "pressure at port B",
    "p_p": "supply pressure at port P",
    "p_t": "tank pressure at port T",
    "tank_flow": "return flow to tank (leakage circuit)",
    "oil_temp": "oil temperature",
}
SUFFIX = {"mdf4": ".mf4", "tdms": ".tdms"}
#: channels the record holds relative (``rel``, -1 … 1) and the reports show in %
PERCENT = ("command", "spool")
TIME_BASE_TWIN = (
    "simulated time: the twin's acquisitions laid end to end in the order run, "
    "s from the run's start"
)
TIME_BASE_RIG = "wall clock: s since the run's start"


def run_metadata(record: RunRecord) -> dict[str, str | float | int]:
    """The run's metadata as flat properties (no empty values)."""
    meta = record.meta
    props: dict[str, str | float | int] = {
        "run_id": record.run_id,
        "bench": record.bench,
        "valve": record.valve,
        "valve_model": str(meta.get("valve_model") or ""),
        "serial": record.serial,
        "operator": record.operator,
        "device": record.device_kind,
        "recipe": str(meta.get("recipe") or ""),
        "recipe_sha256": str(meta.get("recipe_sha256") or ""),
        "software": f"ValveBench {meta.get('software') or ''}".strip(),
        "started": _utc(record.started).isoformat(),
        "status": record.status.value,
        "time_base": time_base(record),
    }
    if record.reason:
        props["reason"] = record.reason
    return {k: v for k, v in props.items() if v != ""}


def _num(v: Any) -> float | None:
    return float(v) if isinstance(v, int | float) and np.isfinite(v) else None


def _first(*vs: Any) -> float | None:
    return next((f for f in map(_num, vs) if f is not None), None)


def results(record: RunRecord) -> dict[str, dict[str, str | float]]:
    """Each finite characteristic of the run as ``result.<procedure>.<name>`` → its typed
    fields: ``value`` (float), ``unit``, ``title``, ``U`` (expanded uncertainty, same
    unit) and ``k``; of a checked one also ``nominal``, ``min``, ``max`` (floats),
    ``decision`` and ``rule``. Absent fields are left out."""
    from procedures import PROCEDURES

    out: dict[str, dict[str, str | float]] = {}
    for step in record.steps:
        proc = PROCEDURES.get(step.procedure)
        checks = {c.name: c for c in step.checks}
        for name, raw in step.characteristics.items():
            value = _num(raw)
            if value is None:
                continue
            desc = proc.describe(name, step.params) if proc else None
            c = checks.get(name)
            fields: dict[str, str | float | None] = {
                "value": value,
                "unit": desc.unit if desc else "",
                "title": desc.title if desc else "",
                "U": _first(c.uncertainty if c else None, step.uncertainty.get(name)),
                "k": _first(c.k if c else None, step.coverage_factor.get(name)),
            }
            if c is not None:
                fields |= {
                    "nominal": _num(c.nominal),
                    "min": _num(c.min),
                    "max": _num(c.max),
                    "decision": c.decision,
                    "rule": c.rule,
                }
            out[f"result.{step.procedure}.{name}"] = {
                k: v for k, v in fields.items() if v is not None and v != ""
            }
    return out


def _xml_e(name: str, value: str | float | int, unit: str = "") -> str:
    kind = "float" if isinstance(value, float) else "integer" if isinstance(value, int) else ""
    attrs = f' type="{kind}"' if kind else ""
    attrs += f' unit="{escape(unit)}"' if unit else ""
    return f'<e name="{escape(name)}"{attrs}>{escape(str(value))}</e>'


def _results_group(record: RunRecord, at: float) -> list[Any]:
    """The results as the MDF channel group ``results``: one channel per result, named
    ``result.<procedure>.<name>``, one sample (the value, float64, at ``at`` s) with its
    unit; its comment says it in words and holds the other fields as typed ASAM
    common_properties (``<e name="U" type="float" unit="%">``, decision, rule …)."""
    from asammdf import Signal

    signals = []
    for key, fields in results(record).items():
        unit = str(fields.get("unit", ""))
        rest = {k: v for k, v in fields.items() if k not in ("value", "unit")}
        items = "".join(
            _xml_e(k, v, unit if k in ("U", "nominal", "min", "max") else "")
            for k, v in rest.items()
        )
        said = f"{fields.get('title') or key}: {fields['value']:.6g}"
        if "U" in fields:
            said += f" ± {fields['U']:.2g}"
        said += f" {unit}".rstrip()
        if "decision" in fields:
            bounds = [f"{b} {fields[b]:g}" for b in ("min", "max") if b in fields]
            said += f" ({', '.join(bounds)}: {fields['decision']}, rule {fields.get('rule')})"
        signals.append(
            Signal(
                samples=np.array([float(fields["value"])]),
                timestamps=np.array([at]),
                name=key,
                unit=unit,
                comment=(
                    f"<CNcomment><TX>{escape(said)}</TX>"
                    f"<common_properties>{items}</common_properties></CNcomment>"
                ),
            )
        )
    return signals


def time_base(record: RunRecord) -> str:
    """What the time axes of the run's file are: simulated time (twin) or wall clock."""
    return TIME_BASE_TWIN if record.is_twin else TIME_BASE_RIG


def _utc(epoch: float) -> dt.datetime:
    return dt.datetime.fromtimestamp(epoch, dt.UTC)


def _acquisitions(
    record: RunRecord,
) -> list[tuple[str, str, dict[str, np.ndarray], dict[str, str], dict[str, Any]]]:
    """(name, channel prefix ``sNNaMM``, sampled columns with ``t`` first on the run's
    one time base, units, attributes) of each completed acquisition, in the order run.

    Time base: a twin's samples are at simulated time, so its acquisitions are laid end
    to end (each starts one sample period after the previous one ended); a rig's start
    where they started on the wall clock. ``command`` and ``spool`` in %."""
    read = []
    for a in record.acquisitions():
        cols, units, attrs = a.read()
        read.append((a, cols, units, attrs))
    read.sort(key=lambda x: (float(x[3].get("start_time") or 0.0), x[0].step, x[0].index))
    out = []
    end = None  # the previous acquisition's end + one sample period (twin)
    for a, cols, units, attrs in read:
        absent = set(attrs.get("not_sampled") or ())
        if isinstance(attrs.get("not_sampled"), str):
            absent = set(json.loads(attrs["not_sampled"]))
        keep = {
            k: np.asarray(v, dtype=np.float64)
            for k, v in cols.items()
            if k == "t" or (k not in absent and not np.all(np.isnan(v)))
        }
        units = dict(units)
        for k in PERCENT:
            if k in keep:
                keep[k] = keep[k] * 100.0
                units[k] = "%"
        t = keep["t"]
        if record.is_twin:
            offset = 0.0 if end is None or not t.size else end - float(t[0])
        else:
            offset = float(attrs.get("start_time") or record.started) - record.started
        keep["t"] = t + offset
        if t.size:
            end = float(keep["t"][-1]) + _increment(keep["t"], attrs)
        units["t"] = "s"
        out.append((a.name, f"s{a.step + 1:02d}a{a.index + 1:02d}", keep, units, attrs))
    return out


def _increment(t: np.ndarray, attrs: dict[str, Any]) -> float:
    rate = float(attrs.get("sample_rate_hz") or 0.0)
    return 1.0 / rate if rate > 0 else float(np.median(np.diff(t))) if t.size > 1 else 0.0


def _acq_props(attrs: dict[str, Any]) -> dict[str, str | float | int]:
    keys = (
        "procedure",
        "step",
        "acquisition",
        "label",
        "circuit",
        "sample_rate_hz",
        "supply_pressure_bar",
        "duration_s",
        "samples",
    )
    props: dict[str, str | float | int] = {}
    for k in keys:
        v = attrs.get(k)
        if v is None or v == "":
            continue
        if isinstance(v, bool):
            v = str(v).lower()
        props[k] = v if isinstance(v, str | int | float) else json.dumps(v)
    return props


def _waveform(attrs: dict[str, Any]) -> str:
    """The acquisition's waveform as JSON ('' if it has none)."""
    v = attrs.get("waveform")
    if v is None or v == "":
        return ""
    return v if isinstance(v, str) else json.dumps(v)


def _describe(name: str, attrs: dict[str, Any], waveform_at: str) -> str:
    """A line saying what the acquisition is (a group's comment or description)."""
    parts = [str(attrs.get(k)) for k in ("label", "procedure") if attrs.get(k)]
    if attrs.get("circuit"):
        parts.append(f"{attrs['circuit']} circuit")
    for k, unit in (("sample_rate_hz", "Hz"), ("supply_pressure_bar", "bar"), ("duration_s", "s")):
        if isinstance(attrs.get(k), int | float):
            parts.append(f"{attrs[k]:g} {unit}")
    text = f"{name}: {', '.join(parts)}"
    return f"{text}; waveform in {waveform_at}" if waveform_at else text


def write_mdf4(record: RunRecord, path: Path) -> Path:
    """The run as an MDF 4.10 file (asammdf)."""
    from asammdf import MDF, Signal

    mdf = MDF(version="4.10")
    meta = run_metadata(record)
    mdf.header.start_time = _utc(record.started)
    props = "".join(_xml_e(k, v) for k, v in meta.items())
    mdf.header.comment = (  # first: setting the comment replaces the common properties
        f"<HDcomment><TX>ValveBench run {escape(record.run_id)}; time base: "
        f"{escape(time_base(record))}</TX>"
        f"<common_properties>{props}</common_properties></HDcomment>"
    )
    mdf.header.author = record.operator
    mdf.header.department = record.bench
    mdf.header.project = str(record.meta.get("recipe") or "")
    mdf.header.subject = f"{record.valve} {record.serial}".strip()
    end = 0.0
    for name, prefix, cols, units, attrs in _acquisitions(record):
        t = cols["t"]
        end = float(t[-1]) if t.size else end
        signals = [
            Signal(
                samples=values,
                timestamps=t,
                name=f"{prefix}.{channel}",
                unit=units.get(channel, ""),
                comment=f"{channel}: {CHANNEL_COMMENTS.get(channel, channel)} ({name})",
                display_names={channel: ""},
            )
            for channel, values in cols.items()
            if channel != "t"
        ]
        if not signals:
            continue
        waveform = _waveform(attrs)
        attached = f"{name}.waveform.json" if waveform else ""
        if waveform:
            mdf.attach(
                waveform.encode(),
                file_name=attached,
                comment=f"waveform of acquisition {name} (JSON)",
                mime="application/json",
                embedded=True,
            )
        items = "".join(_xml_e(k, v) for k, v in _acq_props(attrs).items())
        where = f"attachment {attached}" if attached else ""
        if attached:
            items += _xml_e("waveform_attachment", attached)
        mdf.append(
            signals,
            comment=(
                f"<CGcomment><TX>{escape(_describe(name, attrs, where))}</TX>"
                f"<common_properties>{items}</common_properties></CGcomment>"
            ),
            acq_name=name,
        )
    result_signals = _results_group(record, end)
    if result_signals:
        mdf.append(
            result_signals,
            comment=(
                "<CGcomment><TX>results of the run: one channel per characteristic, "
                "its value at the end of the run; U, limits, decision and rule in each "
                "channel's comment</TX></CGcomment>"
            ),
            acq_name="results",
        )
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp.mf4")
    try:
        mdf.save(tmp, overwrite=True)
        tmp.replace(path)
    finally:
        mdf.close()
        tmp.unlink(missing_ok=True)
    return path


def write_tdms(record: RunRecord, path: Path) -> Path:
    """The run as a TDMS file (npTDMS)."""
    from nptdms import ChannelObject, GroupObject, RootObject, TdmsWriter

    objects: list[Any] = [
        RootObject(
            properties={
                "name": f"ValveBench run {record.run_id}",
                **run_metadata(record),
                **{
                    (key if field == "value" else f"{key}.{field}"): v
                    for key, fields in results(record).items()
                    for field, v in fields.items()
                },
            }
        )
    ]
    start = np.datetime64(_utc(record.started).replace(tzinfo=None), "us")
    for name, prefix, cols, units, attrs in _acquisitions(record):
        waveform = _waveform(attrs)
        props: dict[str, Any] = {
            "description": _describe(name, attrs, "property waveform_json" if waveform else ""),
            "channel_prefix": prefix,
            **_acq_props(attrs),
        }
        if waveform:
            props["waveform_json"] = waveform
        objects.append(GroupObject(name, properties=props))
        t = cols["t"]
        increment = _increment(t, attrs)
        for channel, values in cols.items():
            objects.append(
                ChannelObject(
                    name,
                    channel,
                    values,
                    properties={
                        "unit_string": units.get(channel, "") or ("s" if channel == "t" else ""),
                        "description": (
                            f"time on the run's time base ({time_base(record)})"
                            if channel == "t"
                            else CHANNEL_COMMENTS.get(channel, channel)
                        ),
                        "wf_start_time": start,
                        "wf_start_offset": float(t[0]) if t.size else 0.0,
                        "wf_increment": increment,
                        "wf_samples": int(values.size),
                    },
                )
            )
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    try:
        with TdmsWriter(tmp) as w:
            w.write_segment(objects)
        tmp.replace(path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def write_measurement(records: Sequence[RunRecord], target: Path, fmt: str) -> list[Path]:
    """Each run as an ``fmt`` (``mdf4`` or ``tdms``) file: ``target`` itself for one run
    when it ends in ``.mf4``/``.mdf`` (``.tdms``), else ``target/<run id>.mf4``
    (``.tdms``) per run. The files written; ValueError for several runs into one file."""
    suffix = SUFFIX[fmt]
    write = write_mdf4 if fmt == "mdf4" else write_tdms
    as_file = target.suffix.lower() in ((".mf4", ".mdf") if fmt == "mdf4" else (".tdms",))
    if as_file and len(records) != 1:
        raise ValueError(
            f"-o {target}: {len(records)} runs go into a folder (one {suffix} file per run)"
        )
    if as_file:
        return [write(records[0], target)]
    return [write(r, target / f"{r.run_id}{suffix}") for r in records]
