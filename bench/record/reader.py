"""Reading a run record: :class:`RunRecord` is the one reader every command uses (show,
report, export, fit, compare, the UI's picker), and :func:`find_run` the one way to name
a run (its id, the start of it, or its folder).

One behaviour for a damaged record: :class:`RecordError`, naming the file and what is
wrong (the command line exits 2). A record without ``results.json`` is a run that never
finished a step: it is ``running`` while its process lives, ``interrupted`` after.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from core.yamlspec import SpecError, parse_value

from ..conditions import Condition
from ..outcome import Outcome
from .columns import shown_status
from .format import (
    CURVES_JSON,
    DATA_DIR,
    DATA_NUMBERING,
    INCOMPLETE,
    RECIPE,
    RESULTS_JSON,
    RUN_JSON,
    VALVE_DIR,
)
from .index import open_index

if TYPE_CHECKING:
    from devices.base import Recording

    from .protocols import RunIndex


class RecordError(ValueError):
    """A run record that cannot be read, or a run that cannot be found: ``path`` and
    what is wrong with it."""

    def __init__(self, path: Path | str, problem: str) -> None:
        super().__init__(f"{path}: {problem}")
        self.path = Path(path)
        self.problem = problem


def _json(path: Path, required: bool) -> Any:
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        if required:
            raise RecordError(
                path.parent, f"holds no run record ({path.name} is missing)"
            ) from None
        return None
    except OSError as e:
        raise RecordError(path, f"cannot be read: {e.strerror or e}") from None
    try:
        return json.loads(data.decode("utf-8"))
    except UnicodeDecodeError:
        raise RecordError(
            path, "is damaged (not UTF-8 text); the rest of the record is intact"
        ) from None
    except ValueError as e:
        raise RecordError(path, f"is damaged ({e}); the rest of the record is intact") from None
    except RecursionError:
        raise RecordError(
            path, "is damaged (nested too deeply to be a record); the rest of the record is intact"
        ) from None


def _mapping(path: Path, doc: Any) -> dict[str, Any]:
    if not isinstance(doc, dict):
        raise RecordError(path, f"is damaged (a JSON object expected, got {type(doc).__name__})")
    return doc


@dataclass(frozen=True)
class CheckRecord:
    """One check as recorded: value against limits, and whether it passed."""

    name: str
    value: float | None
    min: float | None
    max: float | None
    nominal: float | None
    passed: bool
    limit: str = ""
    note: str = ""
    #: the expanded uncertainty (k = 2) and the decision under the rule (records from
    #: before uncertainties: None, and the decision from ``passed`` under ``simple``)
    uncertainty: float | None = None
    decision: str = ""
    rule: str = "simple"
    #: a result stated as an interval: [low, high] (then ``uncertainty`` is None); U's k
    interval: tuple[float, float] | None = None
    k: float | None = None

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> CheckRecord:
        passed = bool(d.get("passed"))
        u = d.get("uncertainty")
        return cls(
            str(d["name"]),
            d.get("value"),
            d.get("min"),
            d.get("max"),
            d.get("nominal"),
            passed,
            str(d.get("limit", "")),
            str(d.get("note", "")),
            float(u) if isinstance(u, int | float) and np.isfinite(u) else None,
            str(d.get("decision") or ("pass" if passed else "fail")),
            str(d.get("rule") or "simple"),
            _pair(d.get("uncertainty_interval")),
            _finite(d.get("coverage_factor")),
        )

    def as_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "value": self.value,
            "uncertainty": self.uncertainty,
            "min": self.min,
            "max": self.max,
            "nominal": self.nominal,
            "passed": self.passed,
            "decision": self.decision,
            "rule": self.rule,
            **({"uncertainty_interval": list(self.interval)} if self.interval else {}),
            **({"coverage_factor": self.k} if self.k is not None else {}),
            "limit": self.limit,
            **({"note": self.note} if self.note else {}),
        }


@dataclass(frozen=True)
class StepRecord:
    """One evaluated step: ``procedure`` (its recipe name), the step's ``name``, outcome,
    characteristics, notes, checks, and the parameters and supply it ran with."""

    index: int
    procedure: str
    name: str
    status: Outcome
    characteristics: dict[str, float | None]
    notes: dict[str, str]
    checks: tuple[CheckRecord, ...]
    params: dict[str, Any] = field(default_factory=dict)
    supply_pressure_bar: float | None = None
    #: expanded uncertainties U and their budgets (signed c_i·u_i), the evaluations
    #: they took, k, ν_eff (None: infinite) and the intervals of results stated so
    uncertainty: dict[str, float | None] = field(default_factory=dict)
    budget: dict[str, dict[str, float]] = field(default_factory=dict)
    trials: int = 0
    coverage_factor: dict[str, float | None] = field(default_factory=dict)
    dof: dict[str, float | None] = field(default_factory=dict)
    interval: dict[str, tuple[float, float]] = field(default_factory=dict)
    #: the measured supply, return pressure and oil temperature (none in older records)
    conditions: dict[str, Condition] = field(default_factory=dict)

    def value(self, name: str) -> float | None:
        """A characteristic's finite value, or None."""
        v = self.characteristics.get(name)
        return float(v) if isinstance(v, int | float) and np.isfinite(v) else None

    def as_dict(self) -> dict[str, Any]:
        """The step as ``results.json`` and ``--json`` carry it."""
        return {
            "name": self.procedure,
            "step": self.name,
            "status": self.status.value,
            "characteristics": self.characteristics,
            "uncertainty": self.uncertainty,
            "uncertainty_budget": self.budget,
            "coverage_factor": self.coverage_factor,
            "dof": self.dof,
            "uncertainty_interval": {k: list(v) for k, v in self.interval.items()},
            "uncertainty_trials": self.trials,
            "conditions": {k: c.as_dict() for k, c in self.conditions.items()},
            "notes": self.notes,
            "checks": [c.as_dict() for c in self.checks],
        }


@dataclass(frozen=True)
class Acquisition:
    """A completed (or kept incomplete) acquisition file of a run."""

    path: Path
    step: int
    index: int
    procedure: str
    complete: bool

    @property
    def name(self) -> str:
        return self.path.name.removesuffix(".h5")

    def read(self) -> tuple[dict[str, np.ndarray], dict[str, str], dict[str, Any]]:
        """(columns with ``t`` first, units, file attributes); RecordError if damaged."""
        try:
            import h5py  # loads with the first curve, not with the index

            with h5py.File(self.path, "r") as f:
                names = ["t", *(k for k in f if k != "t" and isinstance(f[k], h5py.Dataset))]
                cols = {k: f[k][()] for k in names}
                units = {k: str(f[k].attrs.get("units", "")) for k in names}
                attrs = {k: _attr(v) for k, v in f.attrs.items()}
        except (OSError, KeyError) as e:
            raise RecordError(self.path, f"is not a readable HDF5 acquisition ({e})") from None
        return cols, units, attrs

    def native(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """The device's own samples per channel (group ``native``: a digital valve's
        actual value at its time stamps), as (times [s], values); empty where the
        device delivered none. RecordError if damaged."""
        try:
            import h5py

            with h5py.File(self.path, "r") as f:
                group = f.get("native")
                if not isinstance(group, h5py.Group):
                    return {}
                raw = {
                    k: (np.asarray(g["t"][()], float), np.asarray(g["value"][()], float))
                    for k, g in group.items()
                    if isinstance(g, h5py.Group)
                    and isinstance(g.get("t"), h5py.Dataset)
                    and isinstance(g.get("value"), h5py.Dataset)
                }
        except (OSError, KeyError, TypeError, ValueError) as e:
            raise RecordError(self.path, f"is not a readable HDF5 acquisition ({e})") from None
        out = {}
        for k, (t, v) in raw.items():
            if t.ndim != 1 or t.shape != v.shape:
                raise RecordError(
                    self.path, f"native/{k}: t and value differ in shape ({t.shape}, {v.shape})"
                )
            order = np.argsort(t, kind="stable")  # in time order, as an evaluation reads them
            out[k] = (t[order], v[order])
        return out

    def recording(
        self, sample_rate_hz: float | None = None, device: dict[str, Any] | None = None
    ) -> Recording:
        """The acquisition as the device delivered it (a
        :class:`~devices.base.Recording`: time base [s], every channel as float64, units,
        rate, start, waveform, circuit, supply [bar], complete or not), to evaluate again;
        ``sample_rate_hz`` where a file of an older version lacks its rate (the plan's);
        ``device`` the device's description (run.json's ``device``: an evaluation reads
        the rig's figures from it, e.g. the flow meter's lag — without it the run's values
        are not reproduced). :meth:`RunRecord.recordings` passes it. RecordError if
        damaged or without a rate."""
        from devices.base import Recording

        cols, units, attrs = self.read()
        wave = attrs.get("waveform", {})
        if isinstance(wave, str):
            try:
                wave = json.loads(wave)
            except ValueError:
                wave = {}
        rate = attrs.get("sample_rate_hz", sample_rate_hz)
        if not isinstance(rate, int | float) or not rate > 0:
            raise RecordError(self.path, "states no sample rate (sample_rate_hz)")
        supply = attrs.get("supply_pressure_bar", math.nan)
        return Recording(
            np.asarray(cols["t"], dtype=float),
            {k: np.asarray(v, dtype=float) for k, v in cols.items() if k != "t"},
            float(rate),
            float(attrs.get("start_time", 0.0)),
            units,
            device=dict(device or {}),
            waveform=wave if isinstance(wave, dict) else {},
            circuit=str(attrs.get("circuit", "")),
            supply_pressure_bar=float(supply) if isinstance(supply, int | float) else math.nan,
            complete=self.complete,
            native=self.native(),
        )


def _attr(v: Any) -> Any:
    if isinstance(v, bytes):
        return v.decode()
    if isinstance(v, np.generic):
        return v.item()
    return v


class RunRecord:
    """A run folder, read. :meth:`open` checks that it is a run record; the parts are
    read when first asked for, each raising :class:`RecordError` if damaged."""

    def __init__(self, path: Path, meta: dict[str, Any], index_row: dict[str, Any] | None):
        self.path = path
        self.meta = meta
        self.index_row = index_row

    @classmethod
    def open(cls, path: str | Path, index_row: dict[str, Any] | None = None) -> RunRecord:
        """The record in ``path``; RecordError if it holds none or its run.json is
        damaged. ``index_row``: the run's row of the index, if the caller has it."""
        p = Path(path)
        if not p.is_dir():
            raise RecordError(p, "is not a run folder")
        meta = _mapping(p / RUN_JSON, _json(p / RUN_JSON, required=True))
        for key in ("run_id", "valve", "started"):
            if key not in meta:
                raise RecordError(p / RUN_JSON, f"is damaged (no {key!r})")
        for key in ("run_id", "valve"):
            if not isinstance(meta[key], str) or not meta[key]:
                raise RecordError(p / RUN_JSON, f"is damaged ({key!r} is not a name)")
        started = meta["started"]
        if (
            isinstance(started, bool)
            or not isinstance(started, int | float)
            or not np.isfinite(started)
        ):
            raise RecordError(p / RUN_JSON, f"is damaged ('started' {started!r} is not a time)")
        return cls(p, meta, index_row)

    # ---- what the run is ---------------------------------------------------------------
    @property
    def run_id(self) -> str:
        return str(self.meta["run_id"])

    @property
    def valve(self) -> str:
        return str(self.meta["valve"])

    @property
    def serial(self) -> str:
        return str(self.meta.get("serial") or "")

    @property
    def operator(self) -> str:
        return str(self.meta.get("operator") or "")

    @property
    def bench(self) -> str:
        """The bench it ran on (``--bench``; records that predate it: the host name)."""
        return str(self.meta.get("bench") or self.meta.get("host") or "")

    @property
    def started(self) -> float:
        return float(self.meta["started"])

    @property
    def device(self) -> dict[str, Any]:
        d = self.meta.get("device")
        return d if isinstance(d, dict) else {}

    @property
    def device_kind(self) -> str:
        return str(self.device.get("kind", ""))

    @property
    def is_twin(self) -> bool:
        """Measured on the embedded twin (not a physical valve): a kind that is no real
        rig (devices.registry); a kind this version does not know is taken for a rig."""
        from devices.registry import kind

        try:
            return not kind(self.device_kind).real_rig
        except ValueError:
            return False

    @property
    def valve_figures(self) -> dict[str, Any]:
        f = self.meta.get("valve_figures")
        return f if isinstance(f, dict) else {}

    @property
    def plans(self) -> list[dict[str, Any]]:
        p = self.meta.get("plans")
        return p if isinstance(p, list) else []

    # ---- how it ended ------------------------------------------------------------------
    @cached_property
    def results(self) -> dict[str, Any] | None:
        """``results.json`` as written (None: no step finished)."""
        doc = _json(self.path / RESULTS_JSON, required=False)
        if doc is None:
            return None
        doc = _mapping(self.path / RESULTS_JSON, doc)
        if not isinstance(doc.get("procedures", []), list):
            raise RecordError(self.path / RESULTS_JSON, "is damaged ('procedures' not a list)")
        status = doc.get("status", Outcome.RUNNING.value)
        if not isinstance(status, str) or status not in {o.value for o in Outcome}:
            raise RecordError(
                self.path / RESULTS_JSON, f"is damaged (unknown status {doc.get('status')!r})"
            )
        return doc

    @property
    def status(self) -> Outcome:
        """How the run stands: the record's own status, the index's where it has one (a
        process that died is ``interrupted``)."""
        raw, _ = self._status()
        try:
            return Outcome(raw)
        except ValueError:
            raise RecordError(self.path / RESULTS_JSON, f"unknown status {raw!r}") from None

    @property
    def reason(self) -> str:
        return self._status()[1]

    def _status(self) -> tuple[str, str]:
        res = self.results or {}
        status = str(res.get("status", Outcome.RUNNING))
        reason = str(res.get("reason", "") or "")
        if status == Outcome.RUNNING and self.index_row is not None:
            return str(self.index_row["status"]), str(self.index_row.get("reason") or "")
        return shown_status(status, reason, self.meta.get("pid"), self.meta.get("host"))

    @property
    def completed(self) -> bool:
        """Every step was run and evaluated (passed or failed its checks): the one
        definition of a run whose results can be used (fit, compare)."""
        return self.status.completed

    @cached_property
    def steps(self) -> list[StepRecord]:
        """The evaluated steps, with the parameters and supply each ran with."""
        out = []
        recipe_steps = self._recipe_steps()
        for i, s in enumerate((self.results or {}).get("procedures", [])):
            if not isinstance(s, dict) or "name" not in s:
                raise RecordError(self.path / RESULTS_JSON, f"is damaged (procedures[{i}])")
            plan = self.plans[i] if i < len(self.plans) else {}
            params = plan.get("params") or recipe_steps.get(i, {})
            supply = plan.get("supply_pressure_bar")
            if supply is None:
                supply = self._recipe_supply(i)
            try:
                status = Outcome(s.get("status", Outcome.PENDING))
            except (ValueError, TypeError):
                status = Outcome.ERROR
            try:
                step = StepRecord(
                    i,
                    str(s["name"]),
                    str(s.get("step", s["name"])),
                    status,
                    dict(s.get("characteristics") or {}),
                    dict(s.get("notes") or {}),
                    tuple(CheckRecord.from_dict(c) for c in s.get("checks") or []),
                    dict(params),
                    None if supply is None else float(supply),
                    _numbers(s.get("uncertainty")),
                    {
                        k: _numbers(v)  # type: ignore[misc]
                        for k, v in (s.get("uncertainty_budget") or {}).items()
                        if isinstance(v, dict)
                    },
                    int(s.get("uncertainty_trials") or 0),
                    _numbers(s.get("coverage_factor")),
                    _numbers(s.get("dof")),
                    {
                        str(k): pair
                        for k, v in (s.get("uncertainty_interval") or {}).items()
                        if (pair := _pair(v)) is not None
                    },
                    _conditions(s.get("conditions")),
                )
            except (TypeError, ValueError, AttributeError, KeyError) as e:
                raise RecordError(
                    self.path / RESULTS_JSON, f"is damaged (procedures[{i}]: {e})"
                ) from None
            out.append(step)
        return out

    def step(self, procedure: str) -> StepRecord | None:
        """The last step of ``procedure``."""
        found = [s for s in self.steps if s.procedure == procedure]
        return found[-1] if found else None

    @property
    def checks(self) -> list[tuple[StepRecord, CheckRecord]]:
        return [(s, c) for s in self.steps for c in s.checks]

    @cached_property
    def _curves(self) -> dict[str, Any]:
        doc = _json(self.path / CURVES_JSON, required=False)
        return {} if doc is None else _mapping(self.path / CURVES_JSON, doc)

    def curves(self, step: int) -> dict[str, Any]:
        """Step ``step``'s curves for reports and fits ({} if it has none)."""
        c = self._curves.get(str(step), {})
        return c if isinstance(c, dict) else {}

    def as_dict(self) -> dict[str, Any]:
        """The record as ``bench show --json`` prints it."""
        return {
            "run_id": self.run_id,
            "status": self.status.value,
            "reason": self.reason,
            "record_dir": str(self.path),
            "valve": self.valve,
            "serial": self.serial,
            "operator": self.operator,
            "bench": self.bench,
            "device": self.device_kind,
            "recipe": self.meta.get("recipe"),
            "acquisitions": [a.path.name for a in self.acquisitions(complete_only=False)],
            "procedures": [s.as_dict() for s in self.steps],
        }

    # ---- the data ----------------------------------------------------------------------
    def recordings(self, step: int, sample_rate_hz: float | None = None) -> list[Recording]:
        """The completed acquisitions of ``step`` as the device delivered them (with the
        run's device description), to evaluate again: the step's procedure evaluates them
        to the values the run recorded, before the corrections the run's uncertainty
        evaluation made (each stated in the step's notes)."""
        device = self.meta.get("device")
        device = device if isinstance(device, dict) else {}
        return [a.recording(sample_rate_hz, device) for a in self.acquisitions(step)]

    def acquisitions(
        self, step: int | None = None, complete_only: bool = True
    ) -> Iterator[Acquisition]:
        """The acquisition files (of ``step``), in order; incomplete ones only if asked."""
        base = int(self.meta.get(DATA_NUMBERING, 0))  # 1 since names count from 1
        for path in sorted((self.path / DATA_DIR).glob("*.h5")):
            complete = not path.name.endswith(INCOMPLETE)
            if complete_only and not complete:
                continue
            head = path.name.split("-", 2)
            try:
                s, proc = int(head[0]) - base, head[1]
                idx = int(head[2].split("-")[0].split(".")[0]) - base if len(head) > 2 else 0
            except (ValueError, IndexError):
                continue  # not one of ours
            if step is None or s == step:
                yield Acquisition(path, s, idx, proc, complete)

    # ---- what it ran -------------------------------------------------------------------
    @cached_property
    def recipe_text(self) -> str:
        try:
            return (self.path / RECIPE).read_text(encoding="utf-8")
        except FileNotFoundError:
            return ""
        except OSError as e:
            raise RecordError(self.path / RECIPE, f"cannot be read: {e.strerror or e}") from None

    @cached_property
    def recipe_doc(self) -> dict[str, Any]:
        try:
            doc = parse_value(self.recipe_text, str(self.path / RECIPE)) if self.recipe_text else {}
        except SpecError as e:
            raise RecordError(self.path / RECIPE, f"is damaged ({e.problems[0]})") from None
        return doc if isinstance(doc, dict) else {}

    def _recipe_steps(self) -> dict[int, dict[str, Any]]:
        """Parameters of each step as the recipe gave them (records that predate the
        resolved parameters in run.json)."""
        steps = self.recipe_doc.get("steps") if self.recipe_text else None
        if not isinstance(steps, list):
            return {}
        return {
            i: {k: v for k, v in s.items() if k not in ("procedure", "limits", "name")}
            for i, s in enumerate(steps)
            if isinstance(s, dict)
        }

    def _recipe_supply(self, index: int) -> float | None:
        doc = self.recipe_doc if self.recipe_text else {}
        steps = doc.get("steps") or []
        if index < len(steps) and isinstance(steps[index], dict):
            v = steps[index].get("supply_pressure_bar")
            if isinstance(v, int | float):
                return float(v)
        v = (doc.get("rig") or {}).get("supply_pressure_bar") if isinstance(doc, dict) else None
        return float(v) if isinstance(v, int | float) else None

    @property
    def valve_path(self) -> Path | None:
        """The valve file as run, kept in the record (None for records that predate it)."""
        p = self.path / VALVE_DIR / f"{self.valve}.yaml"
        return p if p.exists() else None

    def valve_file(self) -> Any:
        """The valve as run (:class:`twin.catalogue.ValveFile`): the record's own copy —
        a user's valve file outside the catalogue too — else the catalogue's file of the
        same id (records that predate the copy)."""
        from twin.valvefile import load_valve

        return load_valve(self.valve_path or self.valve)


def find_run(
    root: Path, ref: str | Path, db: RunIndex | None = None, bench: str | None = None
) -> RunRecord:
    """The run ``ref`` names: a run folder, or a run id (or its start) in the runs folder
    ``root`` — looked up in its index (or in the results database ``db``), else among
    its folders; ``bench``: only that bench's runs. RecordError if none (or several)
    match, or if the database knows the run but its folder is not reachable from here."""
    p = Path(ref)
    if p.is_dir() and (p / RUN_JSON).exists():
        index = db or open_index(p.resolve().parent, readonly=True)
        row = None
        if index is not None:
            try:
                row = index.run(p.name)
            finally:
                if db is None:
                    index.close()
        return RunRecord.open(p, row)
    text = str(ref)
    if not text or "/" in text or text in (".", ".."):
        raise RecordError(p, "is not a run folder")
    index = db or open_index(root, readonly=True)
    rows: list[dict[str, Any]] = []
    if index is not None:
        try:
            rows = index.find(text, bench=bench)
        finally:
            if db is None:
                index.close()
    where = root if db is None else db.url.masked
    if len(rows) > 1:
        raise RecordError(where, f"{text!r} names several runs; give more of the run id")
    if rows:
        row = rows[0]
        for folder in (Path(row["dir"] or ""), root / row["id"]):
            if str(folder) and (folder / RUN_JSON).exists():
                return RunRecord.open(folder, row)
        raise RecordError(
            where,
            f"run {row['id']} was recorded on bench {row.get('bench') or row.get('host')!r} "
            f"in {row['dir']}, which is not reachable from here",
        )
    folders = [d for d in root.glob(f"{text}*") if (d / RUN_JSON).exists()] if root.is_dir() else []
    if len(folders) == 1 and db is None:
        record = RunRecord.open(folders[0])
        if not bench or record.bench == bench:
            return record
    raise RecordError(where, f"no run {text!r} here" + (f" on bench {bench!r}" if bench else ""))


def _numbers(d: Any) -> dict[str, float | None]:
    """A mapping of names to finite numbers (anything else: None) from a record."""
    if not isinstance(d, dict):
        return {}
    return {
        str(k): float(v) if isinstance(v, int | float) and np.isfinite(v) else None
        for k, v in d.items()
    }


def _finite(v: Any) -> float | None:
    return float(v) if isinstance(v, int | float) and np.isfinite(v) else None


def _pair(v: Any) -> tuple[float, float] | None:
    """An interval [low, high] from a record (anything else: None)."""
    if isinstance(v, list | tuple) and len(v) == 2:
        lo, hi = _finite(v[0]), _finite(v[1])
        if lo is not None and hi is not None:
            return (lo, hi)
    return None


def _conditions(raw: Any) -> dict[str, Condition]:
    """A step's measured conditions as its record holds them (damaged entries left out)."""
    if not isinstance(raw, dict):
        return {}
    out = {}
    for name, d in raw.items():
        c = Condition.from_dict(d) if isinstance(d, dict) else None
        if c is not None:
            out[str(name)] = c
    return out
