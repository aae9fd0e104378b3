"""The rows of the index of runs: the columns of a run row and of a check row, the row
of one check, and the status a reader shows (a ``running`` run whose process is gone is
``interrupted``). Shared by the index's interface (:mod:`.protocols`) and its
implementations (:mod:`.db`), imported by neither's side of the other."""

from __future__ import annotations

import os
import socket
from typing import Any

from ..outcome import Outcome

#: the columns of a run row, in order
RUN_COLUMNS = (
    "id",
    "started",
    "ended",
    "status",
    "reason",
    "valve",
    "serial",
    "operator",
    "device",
    "recipe",
    "recipe_sha256",
    "software",
    "summary",
    "pid",
    "host",
    "dir",
)
#: a run row's repair order, its stage (``as-found``/``as-left``) and the part's ordering
#: code (schema version 4; '' where the run has none): ``order`` is an SQL keyword
ORDER_COLUMNS = ("repair_order", "stage", "part")
#: what a certificate states of a run beyond its catalogue id (schema version 5; ''
#: where unknown): the valve's manufacturer and model, the customer
CERTIFICATE_COLUMNS = ("valve_model", "customer")
#: the columns of a check row, in order
CHECK_COLUMNS = (
    "run_id",
    "step",
    "procedure",
    "characteristic",
    "unit",
    "value",
    "min",
    "max",
    "nominal",
    "passed",
    "time",
    "serial",
    "valve",
    "device",
    "uncertainty",
    "decision",
    "rule",
    "step_name",
    "limit_text",
)


def check_row(
    run_id: str,
    step: int,
    procedure: str,
    check: Any,
    params: dict[str, Any],
    *,
    step_name: str,
    time: float,
    serial: str,
    valve: str,
    device: str,
    bench: str,
) -> dict[str, Any]:
    """The index row of one check (a :class:`~bench.record.reader.CheckRecord`) of a
    run's step: its value with its expanded uncertainty (k = 2, None where not
    determined), limits (and their wording in the recipe: ``limit_text``), decision under
    its rule, the step's name, and where and when it was measured."""
    from procedures import PROCEDURES

    proc = PROCEDURES.get(procedure)
    d = proc.describe(check.name, params) if proc else None
    return {
        "run_id": run_id,
        "step": step,
        "procedure": procedure,
        "characteristic": check.name,
        "unit": d.unit if d else "",
        "value": check.value,
        "min": check.min,
        "max": check.max,
        "nominal": check.nominal,
        "passed": int(check.passed),
        "time": time,
        "serial": serial,
        "valve": valve,
        "device": device,
        "uncertainty": check.uncertainty,
        "decision": check.decision,
        "rule": check.rule,
        "step_name": step_name,
        "limit_text": check.limit,
        "bench": bench,
    }


def order_columns(meta: dict[str, Any]) -> dict[str, str]:
    """The :data:`ORDER_COLUMNS` of a run from its run.json (``order``, ``stage``,
    ``part``; '' where it has none)."""
    return {
        "repair_order": str(meta.get("order") or ""),
        "stage": str(meta.get("stage") or ""),
        "part": str(meta.get("part") or ""),
    }


def certificate_columns(meta: dict[str, Any]) -> dict[str, str]:
    """The :data:`CERTIFICATE_COLUMNS` of a run from its run.json ('' where it has none)."""
    return {
        "valve_model": str(meta.get("valve_model") or ""),
        "customer": str(meta.get("customer") or ""),
    }


def alive(pid: int | None, host: str | None) -> bool:
    """Whether the process that wrote a 'running' record still runs (another host's run
    cannot be told, and counts as alive)."""
    if host != socket.gethostname():
        return True
    if not pid:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def shown_status(status: str, reason: str, pid: int | None, host: str | None) -> tuple[str, str]:
    """(status, reason) as a reader shows them: a ``running`` run whose process is gone
    is ``interrupted``."""
    if status == Outcome.RUNNING and not alive(pid, host):
        return Outcome.INTERRUPTED.value, reason or "the bench process ended without closing it"
    return status, reason
