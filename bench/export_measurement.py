"""Run records as the files measurement tools read: ASAM MDF 4 (asammdf: CANape, ETAS,
asammdf's GUI) and NI TDMS (npTDMS: DIAdem, LabVIEW) — ``bench export RUN... --format
mdf4|tdms``.

One file per run. Every completed acquisition of the run, every channel it sampled (a
channel the DAQ did not sample is left out), each with its unit and a comment saying what
it is; the run's metadata (run id, bench, valve, serial, operator, device, recipe and its
hash, software, outcome) and its results (``result.<procedure>.<characteristic>``) on the
file; each acquisition's own (procedure, step, circuit, sample rate, supply, waveform) on
its group.

- MDF 4.10: one channel group per acquisition, named by its acquisition name
  (``01-flow-001``), its comment the acquisition's metadata as JSON. The header's start
  time is the run's start and every group's time channel is seconds since then (an
  acquisition starts where it started in the run); the header comment carries the run's
  metadata as ``common_properties`` (ASAM's XML), author = operator, department = bench,
  project = recipe, subject = valve and serial.
- TDMS: one group per acquisition, its properties the acquisition's metadata; a ``t``
  channel [s from the acquisition's start] and every sampled channel with
  ``unit_string``, ``description`` and the waveform properties ``wf_start_time`` (the
  acquisition's start, UTC), ``wf_increment`` (1 / sample rate) and
  ``wf_start_offset``; the file's (root) properties the run's metadata.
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
    "command": "command to the valve, relative to the rated signal (-1 … 1)",
    "command_signal": "command to the valve in its signal unit (V or mA)",
    "spool": "spool position, relative to the stroke (-1 … 1)",
    "flow": "flow through the flow meter (port A to B)",
    "p_a": "pressure at port A",
    "p_b": "pressure at port B",
    "p_p": "supply pressure at port P",
    "p_t": "tank pressure at port T",
    "tank_flow": "return flow to tank (leakage circuit)",
    "oil_temp": "oil temperature",
}
SUFFIX = {"mdf4": ".mf4", "tdms": ".tdms"}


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
    }
    if record.reason:
        props["reason"] = record.reason
    for step in record.steps:
        for name, value in step.characteristics.items():
            if isinstance(value, int | float) and np.isfinite(value):
                props[f"result.{step.procedure}.{name}"] = float(value)
        for c in step.checks:
            props[f"check.{step.procedure}.{c.name}"] = "pass" if c.passed else "FAIL"
    return {k: v for k, v in props.items() if v != ""}


def _utc(epoch: float) -> dt.datetime:
    return dt.datetime.fromtimestamp(epoch, dt.UTC)


def _acquisitions(
    record: RunRecord,
) -> list[tuple[str, dict[str, np.ndarray], dict[str, str], dict[str, Any]]]:
    """(name, sampled columns with ``t`` first, units, attributes) of each completed
    acquisition."""
    out = []
    for a in record.acquisitions():
        cols, units, attrs = a.read()
        absent = set(attrs.get("not_sampled") or ())
        if isinstance(attrs.get("not_sampled"), str):
            absent = set(json.loads(attrs["not_sampled"]))
        keep = {
            k: np.asarray(v, dtype=np.float64)
            for k, v in cols.items()
            if k == "t" or (k not in absent and not np.all(np.isnan(v)))
        }
        out.append((a.name, keep, units, attrs))
    return out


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
        "waveform",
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


def write_mdf4(record: RunRecord, path: Path) -> Path:
    """The run as an MDF 4.10 file (asammdf)."""
    from asammdf import MDF, Signal

    mdf = MDF(version="4.10")
    meta = run_metadata(record)
    mdf.header.start_time = _utc(record.started)
    props = "".join(f'<e name="{escape(k)}">{escape(str(v))}</e>' for k, v in meta.items())
    mdf.header.comment = (  # first: setting the comment replaces the common properties
        f"<HDcomment><TX>ValveBench run {escape(record.run_id)}</TX>"
        f"<common_properties>{props}</common_properties></HDcomment>"
    )
    mdf.header.author = record.operator
    mdf.header.department = record.bench
    mdf.header.project = str(record.meta.get("recipe") or "")
    mdf.header.subject = f"{record.valve} {record.serial}".strip()
    for name, cols, units, attrs in _acquisitions(record):
        t0 = float(attrs.get("start_time") or record.started) - record.started
        t = cols["t"] + t0
        signals = [
            Signal(
                samples=values,
                timestamps=t,
                name=channel,
                unit=units.get(channel, ""),
                comment=CHANNEL_COMMENTS.get(channel, channel),
            )
            for channel, values in cols.items()
            if channel != "t"
        ]
        if not signals:
            continue
        mdf.append(
            signals,
            comment=json.dumps({"acquisition": name, **_acq_props(attrs)}),
            acq_name=name,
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
        RootObject(properties={"name": f"ValveBench run {record.run_id}", **run_metadata(record)})
    ]
    for name, cols, units, attrs in _acquisitions(record):
        props = _acq_props(attrs)
        objects.append(GroupObject(name, properties=props))
        start = np.datetime64(
            _utc(float(attrs.get("start_time") or record.started)).replace(tzinfo=None), "us"
        )
        t = cols["t"]
        rate = float(attrs.get("sample_rate_hz") or 0.0)
        increment = 1.0 / rate if rate > 0 else float(np.median(np.diff(t))) if t.size > 1 else 0.0
        for channel, values in cols.items():
            objects.append(
                ChannelObject(
                    name,
                    channel,
                    values,
                    properties={
                        "unit_string": units.get(channel, "") or ("s" if channel == "t" else ""),
                        "description": CHANNEL_COMMENTS.get(channel, channel),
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
