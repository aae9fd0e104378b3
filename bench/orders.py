"""Repair orders: the runs of one order (``bench run … --order ORDER --stage
as-found|as-left``, recorded in run.json), its findings and replaced parts (``bench order
note``: ``<runs>/orders/ORDER.json``, rewritten atomically) and its certificate
(``bench report --order``: ``<runs>/orders/ORDER/report.html``): the as-found and the
as-left value of every check side by side, each with its U and decision, and the change
(as-left − as-found).

The as-found run is the order's first as-found run (the valve as received), the as-left
run its last as-left run (the valve as returned); every run of the order is listed.

The results database keeps orders across benches (schema version 4): each run's row its
order and stage, the ``order_notes`` table the notes; since version 5 also what the
certificate states beyond the values (each run's valve model and customer, each check's
step name and limit wording), so the certificate from the database is the one from the
folders (each with an id, so writing one
again changes nothing). :func:`load_order` reads the run folders of one runs folder,
:func:`load_order_db` the database (``--db``): the runs of every bench, the notes made on
any of them.
"""

from __future__ import annotations

import hashlib
import html
import json
import os
import re
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .record import RunRecord

if TYPE_CHECKING:
    from .record.protocols import OrderIndex

STAGES = ("as-found", "as-left")
ORDER_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}")
MAX_TEXT = 2000


class OrderError(ValueError):
    """An order name, stage or note that is not what it should be; or no runs."""


def check_order(order: str) -> str:
    """``order`` if it is a name an orders file can carry (letters, digits, ``._-``, at
    most 64, not starting with a dot); OrderError otherwise."""
    if not ORDER_RE.fullmatch(order or ""):
        raise OrderError(
            f"order {order!r}: letters, digits, '.', '_' or '-' (at most 64, not starting "
            "with '.' or '-')"
        )
    return order


def orders_dir(root: Path) -> Path:
    return Path(root) / "orders"


def order_file(root: Path, order: str) -> Path:
    return orders_dir(root) / f"{check_order(order)}.json"


def read_order(root: Path, order: str) -> dict[str, Any]:
    """The order's file (an empty one when there is none yet)."""
    path = order_file(root, order)
    if not path.exists():
        return {"order": order, "notes": []}
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as e:
        raise OrderError(f"{path}: not an orders file ({e})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("notes"), list):
        raise OrderError(f"{path}: not an orders file (no list of notes)")
    return doc


def note_id(order: str, note: dict[str, Any]) -> str:
    """A note's id: the one it was written with, else (a note of an older version) a
    digest of what it says, so the database holds each note once."""
    if isinstance(note.get("id"), str) and note["id"]:
        return str(note["id"])
    what = [order, note.get("time"), note.get("finding"), note.get("parts"), note.get("operator")]
    return hashlib.sha256(json.dumps(what).encode()).hexdigest()[:24]


def add_note(
    root: Path,
    order: str,
    finding: str | None,
    parts: list[str],
    operator: str = "",
    bench: str = "",
) -> dict[str, Any]:
    """Append a finding and/or replaced parts to the order's file (written to a temporary
    file in the same folder, synced, then renamed over it); the file's new content. Each
    note has an id (:func:`note_id`) and the ``bench`` it was made on."""
    texts = [t for t in (finding, *parts) if t is not None]
    if not finding and not parts:
        raise OrderError("a note needs --finding TEXT or --part PN")
    if any(len(t) > MAX_TEXT or any(ord(c) < 32 and c not in "\t\n" for c in t) for t in texts):
        raise OrderError(f"a finding or part number: at most {MAX_TEXT} printable characters")
    path = order_file(root, order)
    path.parent.mkdir(parents=True, exist_ok=True)
    with _locked(path.parent / f".{order}.lock"):  # two notes at once: both kept
        doc = read_order(root, order)
        note: dict[str, Any] = {"time": time.time(), "finding": finding or "", "parts": parts}
        if operator:
            note["operator"] = operator
        if bench:
            note["bench"] = bench
        note["id"] = hashlib.sha256(os.urandom(16)).hexdigest()[:24]
        doc["notes"].append(note)
        _write_atomic(path, doc)
    return doc


@contextmanager
def _locked(path: Path) -> Iterator[None]:
    """An exclusive advisory lock on ``path`` (POSIX ``flock``; none where that is lacking)."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX
        yield
        return
    with open(path, "a+b") as f:
        fcntl.flock(f.fileno(), fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f.fileno(), fcntl.LOCK_UN)


def _write_atomic(path: Path, doc: Any) -> None:
    """``doc`` as JSON through a synced temporary file renamed over ``path``."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            json.dump(doc, f, indent=1)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def order_runs(root: Path, order: str) -> list[RunRecord]:
    """The runs of the runs folder recorded with ``order``, oldest first."""
    check_order(order)
    found = []
    for meta_path in Path(root).glob("*/run.json"):
        try:
            meta = json.loads(meta_path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            continue  # a damaged record is not this order's to judge
        if isinstance(meta, dict) and meta.get("order") == order:
            found.append(RunRecord.open(meta_path.parent))
    return sorted(found, key=lambda r: r.started)


def stage_of(record: RunRecord | OrderRun) -> str:
    if isinstance(record, OrderRun):
        return record.stage
    return str(record.meta.get("stage") or "")


@dataclass(frozen=True)
class OrderRun:
    """One run of an order as the certificate needs it, from its folder or from the
    results database: its checks by (step, characteristic), each as
    :meth:`~bench.record.reader.CheckRecord.as_dict` with ``run_id`` and ``procedure``."""

    run_id: str
    stage: str
    status: str
    started: float
    bench: str
    serial: str
    valve: str
    valve_model: str
    part: str
    customer: str
    checks: dict[tuple[str, str], dict[str, Any]]

    @classmethod
    def of_record(cls, record: RunRecord) -> OrderRun:
        meta = record.meta
        return cls(
            record.run_id,
            stage_of(record),
            record.status.value,
            record.started,
            record.bench,
            record.serial,
            record.valve,
            str(meta.get("valve_model") or record.valve),
            str(meta.get("part") or ""),
            str(meta.get("customer") or ""),
            _checks(record),
        )

    @classmethod
    def of_rows(cls, run: dict[str, Any], checks: list[dict[str, Any]]) -> OrderRun:
        """From the database: a run row and its check rows, each named by its step's
        name and its limit worded as the recipe has it (schema version 5: what the run
        folder's certificate states). Rows an older version wrote (no step name until a
        ``bench db sync`` rewrites them): a step is named by its procedure, and by its
        number where the run has that procedure twice; the limit as min … max."""
        from .limits import Limit

        procs = [str(c.get("procedure") or "") for c in checks]
        steps = {(p, c["step"]) for p, c in zip(procs, checks, strict=True)}
        twice = {p for p in procs if sum(1 for q, _ in steps if q == p) > 1}
        out: dict[tuple[str, str], dict[str, Any]] = {}
        for p, c in zip(procs, checks, strict=True):
            passed = bool(c.get("passed"))
            step = str(c.get("step_name") or "") or (f"{p} #{c['step']}" if p in twice else p)
            out[(step, str(c["characteristic"]))] = {
                "name": str(c["characteristic"]),
                "value": c.get("value"),
                "uncertainty": c.get("uncertainty"),
                "min": c.get("min"),
                "max": c.get("max"),
                "nominal": c.get("nominal"),
                "passed": passed,
                "decision": str(c.get("decision") or ("pass" if passed else "fail")),
                "rule": str(c.get("rule") or "simple"),
                "limit": str(c.get("limit_text") or "") or str(Limit(c.get("min"), c.get("max"))),
                "unit": str(c.get("unit") or ""),
                "run_id": str(run["id"]),
                "procedure": p,
            }
        return cls(
            str(run["id"]),
            str(run.get("stage") or ""),
            str(run["status"]),
            float(run["started"]),
            str(run.get("bench") or ""),
            str(run.get("serial") or ""),
            str(run.get("valve") or ""),
            str(run.get("valve_model") or run.get("valve") or ""),
            str(run.get("part") or ""),
            str(run.get("customer") or ""),
            out,
        )


@dataclass(frozen=True)
class Change:
    """One check, as found and as left."""

    step: str
    characteristic: str
    unit: str
    limit: str
    found: dict[str, Any] | None
    left: dict[str, Any] | None
    #: the characteristic's display resolution (its procedure's description), None unknown
    resolution: float | None = None

    @property
    def change(self) -> float | None:
        a = self.found.get("value") if self.found else None
        b = self.left.get("value") if self.left else None
        if isinstance(a, int | float) and isinstance(b, int | float):
            return float(b) - float(a)
        return None

    def as_dict(self) -> dict[str, Any]:
        return {
            "step": self.step,
            "characteristic": self.characteristic,
            "unit": self.unit,
            "limit": self.limit,
            "as_found": self.found,
            "as_left": self.left,
            "change": self.change,
        }


def _checks(record: RunRecord | None) -> dict[tuple[str, str], dict[str, Any]]:
    out: dict[tuple[str, str], dict[str, Any]] = {}
    if record is None:
        return out
    from procedures import PROCEDURES

    for step, check in record.checks:
        d = check.as_dict()
        d["run_id"] = record.run_id
        d["procedure"] = step.procedure
        proc = PROCEDURES.get(step.procedure)  # the unit as the database row has it
        described = proc.describe(check.name, step.params) if proc else None
        d["unit"] = described.unit if described else ""
        out[(step.name, check.name)] = d
    return out


def changes(found: OrderRun | None, left: OrderRun | None) -> list[Change]:
    """Every check of either run, in the order the runs have them."""
    a = found.checks if found else {}
    b = left.checks if left else {}
    from .trend import describe

    rows = []
    for key in [*a, *(k for k in b if k not in a)]:
        step, name = key
        one = b.get(key) or a.get(key) or {}
        _, known_unit, resolution = describe(name, str(one.get("procedure") or step))
        unit = str(one.get("unit") or known_unit)
        limit = str(one.get("limit", ""))
        rows.append(Change(step, name, unit, limit, a.get(key), b.get(key), resolution))
    return rows


@dataclass(frozen=True)
class OrderReport:
    order: str
    runs: list[OrderRun]
    found: OrderRun | None
    left: OrderRun | None
    notes: list[dict[str, Any]]
    rows: list[Change]
    #: where it was read: a runs folder, or the (masked) address of the results database
    source: str = ""

    def as_dict(self) -> dict[str, Any]:
        return {
            "order": self.order,
            "runs": [{"run_id": r.run_id, "stage": r.stage, "status": r.status} for r in self.runs],
            "as_found": self.found.run_id if self.found else None,
            "as_left": self.left.run_id if self.left else None,
            "findings": [n["finding"] for n in self.notes if n.get("finding")],
            "parts": [p for n in self.notes for p in n.get("parts", [])],
            "changes": [c.as_dict() for c in self.rows],
            "source": self.source,
        }


def load_order(root: Path, order: str) -> OrderReport:
    """The order's runs, notes and the as-found/as-left comparison; OrderError when the
    runs folder holds no run of it."""
    runs = [OrderRun.of_record(r) for r in order_runs(root, order)]
    if not runs:
        raise OrderError(f"no run of order {order!r} in {root} (bench run … --order {order})")
    return _report(order, runs, read_order(root, order)["notes"], str(root))


def _report(
    order: str, runs: list[OrderRun], notes: list[dict[str, Any]], source: str
) -> OrderReport:
    found = next((r for r in runs if r.stage == "as-found"), None)
    left = next((r for r in reversed(runs) if r.stage == "as-left"), None)
    return OrderReport(order, runs, found, left, notes, changes(found, left), source)


def load_order_db(db: OrderIndex, order: str) -> OrderReport:
    """The order as the results database holds it: its runs on every bench, each with
    its checks, and the notes made on any bench; OrderError when it holds no run of it."""
    check_order(order)
    rows = db.order_runs(order)
    if not rows:
        raise OrderError(
            f"no run of order {order!r} in the results database {db.url.masked} "
            f"(bench run … --order {order} --db URL, or bench db sync)"
        )
    runs = [OrderRun.of_rows(r, db.run_checks(str(r["id"]))) for r in rows]
    notes = [
        {k: n[k] for k in ("id", "time", "finding", "parts", "operator", "bench")}
        for n in db.order_notes(order)
    ]
    return _report(order, runs, notes, db.url.masked)


def order_list(db: OrderIndex) -> list[dict[str, Any]]:
    """Every repair order the database holds, the newest first: its serial, valve,
    benches, number of runs, first and last run, and the as-found and as-left run's
    id and status (the first as-found, the last as-left)."""
    by: dict[str, list[dict[str, Any]]] = {}
    for r in reversed(db.order_rows()):  # oldest first within each order
        by.setdefault(str(r["repair_order"]), []).append(r)
    out = []
    for order, runs in by.items():
        found = next((r for r in runs if r["stage"] == "as-found"), None)
        left = next((r for r in reversed(runs) if r["stage"] == "as-left"), None)
        out.append(
            {
                "order": order,
                "serial": runs[-1].get("serial") or "",
                "valve": runs[-1].get("valve") or "",
                "part": next((r["part"] for r in reversed(runs) if r.get("part")), ""),
                "benches": sorted({str(r.get("bench") or "") for r in runs} - {""}),
                "runs": len(runs),
                "first": runs[0]["started"],
                "last": runs[-1]["started"],
                "as_found": {"run_id": found["id"], "status": found["status"]} if found else None,
                "as_left": {"run_id": left["id"], "status": left["status"]} if left else None,
            }
        )
    return sorted(out, key=lambda o: -float(o["last"]))


def _value(d: dict[str, Any] | None, resolution: float | None) -> str:
    """One state's cells: value ± U as the run's certificate states it (the
    characteristic's resolution, U to two significant digits), and the decision."""
    from .limits import value_with_u

    if not d:
        return "<td class=num>—</td><td>—</td>"
    u = d.get("uncertainty")
    text = html.escape(value_with_u(d.get("value"), u, resolution))
    decision = str(d.get("decision") or ("pass" if d.get("passed") else "fail"))
    cls = "pass" if d.get("passed") else "fail"
    return f"<td class=num>{text}</td><td class={cls}>{html.escape(decision)}</td>"


def render(rep: OrderReport) -> str:
    """The order's certificate as one HTML page."""
    from .report import CSS

    return f"""<!doctype html>
<html lang=en><head><meta charset=utf-8><title>Repair order {html.escape(rep.order)}</title>
<style>{CSS}</style></head><body>
{certificate(rep)}</body></html>
"""


def certificate(rep: OrderReport) -> str:
    """The order's certificate: one ``<section class=certificate id=order>`` (the page of
    :func:`render`, and the dashboard's ``/orders/<id>``)."""
    from .report import fmt

    e = html.escape
    ref = rep.left or rep.found or rep.runs[-1]

    def run_line(r: OrderRun | None, label: str) -> str:
        if r is None:
            return f"<tr><td>{label}</td><td>none recorded</td></tr>"
        when = time.strftime("%Y-%m-%d %H:%M", time.localtime(r.started))
        return (
            f"<tr><td>{label}</td><td>{e(r.run_id)} ({when}, {e(r.status)}, "
            f"bench {e(r.bench or '—')})</td></tr>"
        )

    rows = "".join(
        f"<tr><td>{e(c.step)}</td><td>{e(c.characteristic)}</td><td>{e(c.unit)}</td>"
        f"<td>{e(c.limit)}</td>{_value(c.found, c.resolution)}{_value(c.left, c.resolution)}"
        f"<td class=num>{fmt(c.change, c.resolution) if c.change is not None else '—'}</td></tr>"
        for c in rep.rows
    )
    notes = "".join(
        f"<tr><td>{time.strftime('%Y-%m-%d %H:%M', time.localtime(n['time']))}</td>"
        f"<td>{e(n.get('finding') or '')}</td><td>{e(', '.join(n.get('parts', [])))}</td></tr>"
        for n in rep.notes
    )
    all_runs = "".join(
        f"<li>{e(r.run_id)}: {e(r.stage or 'no stage')}, {e(r.status)}"
        f"{f' (bench {e(r.bench)})' if r.bench else ''}</li>"
        for r in rep.runs
    )
    return f"""<section class=certificate id=order>
<h1>Repair order {e(rep.order)}</h1>
<table class=meta>
<tr><td>Valve</td><td>{e(ref.valve_model or ref.valve)}</td></tr>
<tr><td>Serial number</td><td>{e(ref.serial or "—")}</td></tr>
{f"<tr><td>Part</td><td>{e(ref.part)}</td></tr>" if ref.part else ""}
{f"<tr><td>Customer</td><td>{e(ref.customer)}</td></tr>" if ref.customer else ""}
{run_line(rep.found, "As found")}
{run_line(rep.left, "As left")}
</table>
<h2>Results as found and as left</h2>
<table id=changes><tr><th>step</th><th>characteristic</th><th>unit</th><th>limit</th>
<th>as found ± U</th><th>decision</th><th>as left ± U</th><th>decision</th>
<th>change</th></tr>
{rows}</table>
<p class=note>U: expanded uncertainty (k ≈ 2). Change: as-left value − as-found value.</p>
<h2>Findings and replaced parts</h2>
<table id=findings><tr><th>date</th><th>finding</th><th>parts replaced</th></tr>
{notes or "<tr><td colspan=3>none recorded</td></tr>"}</table>
<h2>Runs of the order</h2><ul>{all_runs}</ul>
<div class=signatures><div>Tested by</div><div>Approved by</div></div>
</section>
"""


def write_order_report(
    root: Path, order: str, pdf: bool = False, rep: OrderReport | None = None
) -> tuple[OrderReport, Path, Path | None]:
    """``<root>/orders/ORDER/report.html`` (and ``report.pdf``): the report (``rep``, by
    default read from the run folders of ``root``), its path, the PDF's."""
    rep = rep or load_order(root, order)
    folder = orders_dir(root) / check_order(order)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "report.html"
    tmp = folder / "report.html.tmp"
    tmp.write_text(render(rep), encoding="utf-8")
    os.replace(tmp, path)
    pdf_path = None
    if pdf:
        from .report import _print_pdf

        pdf_path = _print_pdf(folder, path, None, 120)
    return rep, path, pdf_path
