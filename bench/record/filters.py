"""One filter of runs and of their checks, for every reader: the command line (``bench
history``, ``bench trend``), the results database (:meth:`RunIndex.rows`,
:meth:`RunIndex.checks`) and the dashboard (``/``, ``/api/runs``, ``/trend/<name>``).

A :class:`RunFilter` is built from argparse arguments (:meth:`RunFilter.from_args`) or a
request's query parameters (:meth:`RunFilter.from_query`); both check what they are
given and raise :class:`FilterError` naming the option (``--since`` on the command line,
``since`` in a query) and what it should be.
"""

from __future__ import annotations

import dataclasses
import datetime
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from ..outcome import Outcome

#: the statuses a filter accepts
STATUSES = tuple(o.value for o in Outcome)
#: the longest text a filter field takes
MAX_TEXT = 100
#: the fields compared for equality (with a run's or a check's column of the same name)
TEXT_FIELDS = ("serial", "valve", "bench", "procedure", "characteristic")


class FilterError(ValueError):
    """A filter option that is not what it should be; the message names the option."""


@dataclass(frozen=True)
class RunFilter:
    """Which runs (or checks of runs) to read: every field given must match, None
    matches anything. ``since``/``until`` [epoch s]: started at or after ``since`` and
    before ``until`` (for checks: measured then). ``procedure``/``characteristic``: runs
    with a check of that procedure / characteristic (for checks: those checks).
    ``limit``: a page of at most that many (None: the reader's default page, 0: all),
    ``page`` the page number from 1."""

    serial: str | None = None
    valve: str | None = None
    status: str | None = None
    bench: str | None = None
    since: float | None = None
    until: float | None = None
    procedure: str | None = None
    characteristic: str | None = None
    limit: int | None = None
    page: int = 1

    def __post_init__(self) -> None:
        if self.status is not None and self.status not in STATUSES:
            raise FilterError(f"status {self.status!r}: one of {', '.join(STATUSES)}")
        if self.limit is not None and self.limit < 0:
            raise FilterError(f"limit {self.limit}: 0 (all) or more")
        if self.page < 1:
            raise FilterError(f"page {self.page}: 1 or more")

    @property
    def offset(self) -> int:
        """How many rows the pages before this one hold (0 without a limit)."""
        return (self.page - 1) * self.limit if self.limit else 0

    def replace(self, **changes: Any) -> RunFilter:
        """A copy with ``changes``."""
        return dataclasses.replace(self, **changes)

    def fields(self) -> dict[str, Any]:
        """The fields given (not None), by name (``page`` only past the first)."""
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        return {k: v for k, v in out.items() if v is not None and not (k == "page" and v == 1)}

    # ---- from the command line -------------------------------------------------------
    @classmethod
    def from_args(cls, args: Any, **overrides: Any) -> RunFilter:
        """The filter of a command's arguments (``--serial``, ``--valve``, ``--status``,
        ``--bench``, ``--since``/``--until`` as ``YYYY-MM-DD``, through the ``--until``
        day, ``--procedure``, the ``characteristic`` argument, ``--limit``); the ones
        a command lacks match anything. FilterError naming the option."""

        def get(name: str) -> Any:
            v = getattr(args, name, None)
            return None if v == "" else v

        fields: dict[str, Any] = {name: get(name) for name in (*TEXT_FIELDS, "status")}
        fields["since"] = day(get("since"), "--since")
        fields["until"] = day(get("until"), "--until", end=True)
        limit = get("limit")
        if limit is not None and limit < 0:
            raise FilterError(f"--limit {limit}: 0 (all) or more")
        fields["limit"] = limit
        fields.update(overrides)
        try:
            return cls(**fields)
        except FilterError as e:
            raise FilterError(f"--{e}") from None

    # ---- from a request ----------------------------------------------------------------
    @classmethod
    def from_query(
        cls,
        params: Mapping[str, str],
        *,
        names: tuple[str, ...] = ("serial", "valve", "status", "bench", "since", "until"),
        page_size: int = 50,
        max_page_size: int = 100,
        max_pages: int = 10_000,
        **overrides: Any,
    ) -> RunFilter:
        """The filter of a request's query ``params`` (those of ``names``; ``since`` and
        ``until`` as ``YYYY-MM-DD``, ``page`` and ``page_size`` ≤ ``max_page_size``);
        an empty parameter matches anything. FilterError naming the parameter."""

        def text(name: str) -> str | None:
            v = params.get(name)
            if v is None or v == "":
                return None
            if len(v) > MAX_TEXT or any(ord(c) < 32 for c in v):
                raise FilterError(f"{name}: at most {MAX_TEXT} printable characters")
            return v

        fields: dict[str, Any] = {n: text(n) for n in names if n in (*TEXT_FIELDS, "status")}
        if "since" in names:
            fields["since"] = day(text("since"), "since")
        if "until" in names:
            fields["until"] = day(text("until"), "until", end=True)
        fields["limit"] = whole(text("page_size"), "page_size", page_size, 1, max_page_size)
        fields["page"] = whole(text("page"), "page", 1, 1, max_pages)
        fields.update(overrides)
        return cls(**fields)

    def query(self) -> dict[str, str]:
        """The filter as query parameters (what :meth:`from_query` reads back; without
        the page and its size)."""
        out: dict[str, str] = {}
        for name in (*TEXT_FIELDS, "status"):
            v = getattr(self, name)
            if v is not None:
                out[name] = str(v)
        if self.since is not None:
            out["since"] = time.strftime("%Y-%m-%d", time.localtime(self.since))
        if self.until is not None:
            out["until"] = time.strftime("%Y-%m-%d", time.localtime(self.until - 1))
        return out


#: the filter that selects every run (a reader's default page of them)
EVERY = RunFilter()


def day(text: str | None, option: str, end: bool = False) -> float | None:
    """``YYYY-MM-DD`` as epoch seconds of local midnight starting the day (``end``: the
    day after, so that a filter runs through the day given); FilterError naming
    ``option`` if it is not a date."""
    if text is None:
        return None
    try:
        d = datetime.date.fromisoformat(str(text))
        if len(str(text)) != 10:
            raise ValueError(text)
        if end:
            d += datetime.timedelta(days=1)
        return time.mktime(d.timetuple())
    except (ValueError, OverflowError):
        raise FilterError(f"{option} {text!r}: give a date as YYYY-MM-DD") from None


def whole(text: str | None, name: str, default: int, lo: int, hi: int) -> int:
    """A whole number within ``lo`` … ``hi`` (``default`` when not given); FilterError
    naming ``name``."""
    if text is None:
        return default
    try:
        n = int(text)
    except ValueError:
        raise FilterError(f"{name} {text!r}: a whole number") from None
    if not lo <= n <= hi:
        raise FilterError(f"{name} {n}: within {lo} … {hi}")
    return n
