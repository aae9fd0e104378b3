"""The parts table (``recipes/parts.yaml``): a valve's ordering code → its valve file,
its recipe and, optionally, limits of its own (``bench run [RECIPE] --part CODE``,
``bench spc --part CODE``).

Each entry matches the whole ordering code, normalised (upper case, white space removed),
by exactly one of ``glob`` (``fnmatch``: ``*``, ``?``, ``[…]``) or ``regex`` (Python's,
full match, case-insensitive). ``valve`` is a catalogue id or a path relative to the
table; ``recipe`` (optional) a path relative to it; ``limits`` (optional) characteristic:
limit, written as a recipe's (docs/architecture.md §6), replacing the recipe's limit of
that characteristic in every step that produces it; ``examples`` codes the entry must
match (checked when the table is read, and offered as close matches). A code no entry
matches, or more than one does, is :class:`PartError` naming the closest codes
(difflib). A bad table is :class:`~core.yamlspec.SpecError` naming file, line and key.
"""

from __future__ import annotations

import difflib
import fnmatch
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from core.yamlspec import Document, Key, Problem, SpecError, check_mapping, dotted, load

#: the table shipped with the recipes (``$BENCH_PARTS`` or ``--parts FILE`` another)
DEFAULT = Path(__file__).resolve().parents[1] / "recipes" / "parts.yaml"

TOP = {
    "parts": Key(int, required=True, doc="format version: 1"),
    "entries": Key(list, required=True),
}
ENTRY = {
    "name": Key(str),
    "glob": Key(str),
    "regex": Key(str),
    "valve": Key(str, required=True),
    "recipe": Key(str),
    "limits": Key(dict),
    "examples": Key(list),
    "canopen": Key(dict),
}
#: ``canopen:`` of an entry: the identity (0x1018) a digital valve of the part reports
CANOPEN_KEYS = ("vendor_id", "product_code")


class PartError(LookupError):
    """An ordering code no entry matches, or more than one does."""


def normal(code: str) -> str:
    """The code as patterns see it: upper case, without white space."""
    return re.sub(r"\s+", "", code).upper()


@dataclass(frozen=True)
class Part:
    """One entry of the table."""

    index: int
    pattern: str
    kind: str  # glob | regex
    valve: str
    recipe: Path | None
    limits: dict[str, Any]
    examples: tuple[str, ...]
    name: str
    doc: Document = field(repr=False, compare=False)
    base: Path = field(repr=False, compare=False)
    #: the code it was matched by (set by :meth:`PartsTable.match`)
    code: str = ""
    #: the CANopen identity (0x1018:01 vendor id, :02 product code) the part's valve
    #: must report (``canopen:``; empty: the table does not know it)
    canopen: dict[str, int] = field(default_factory=dict)

    def expected_identity(self) -> dict[str, Any]:
        """What ``--device canopen`` checks the valve's identity against (empty without
        ``canopen:``): the values, the part's code, and where the table states them."""
        if not self.canopen:
            return {}
        key = ("entries", self.index, "canopen")
        return {
            **self.canopen,
            "part": self.code,
            "file": str(self.doc.file),
            "line": self.doc.line(key),
            "key": dotted(key),
        }

    def matches(self, code: str) -> bool:
        c = normal(code)
        if self.kind == "glob":
            return fnmatch.fnmatchcase(c, normal(self.pattern))
        return re.fullmatch(self.pattern, c, re.IGNORECASE) is not None

    @property
    def valve_ref(self) -> str:
        """The valve as ``--valve`` takes it: a catalogue id, or the file's full path."""
        if self.valve.endswith((".yaml", ".yml")) or "/" in self.valve:
            return str((self.base / self.valve).resolve())
        return self.valve

    @property
    def valve_id(self) -> str:
        """The valve's catalogue id (what runs record as their valve)."""
        from twin.valvefile import load_valve

        return str(load_valve(self.valve_ref).id)

    @property
    def label(self) -> str:
        return f"{self.name or self.pattern} ({self.kind} {self.pattern!r}, entry {self.index + 1})"


@dataclass(frozen=True)
class PartsTable:
    path: Path
    parts: tuple[Part, ...]

    def match(self, code: str) -> Part:
        """The one entry matching ``code``; PartError (with close matches) otherwise."""
        found = [p for p in self.parts if p.matches(code)]
        if len(found) == 1:
            from dataclasses import replace

            return replace(found[0], code=code)
        if found:
            raise PartError(
                f"part {code!r} is ambiguous in {self.path}: it matches "
                + "; ".join(p.label for p in found)
            )
        known = [e for p in self.parts for e in p.examples] + [p.pattern for p in self.parts]
        close = difflib.get_close_matches(normal(code), [normal(k) for k in known], 3, 0.4)
        shown = [next(k for k in known if normal(k) == c) for c in close]
        hint = f"; close matches: {', '.join(shown)}" if shown else "; no close match"
        raise PartError(f"no part matches {code!r} in {self.path}{hint}")


def table_path(given: str | Path | None = None) -> Path:
    """``given`` (``--parts``), else ``$BENCH_PARTS``, else the shipped table."""
    return Path(given or os.environ.get("BENCH_PARTS") or DEFAULT)


def load_parts(given: str | Path | None = None) -> PartsTable:
    """The parts table; SpecError listing every problem in it (file, line, key)."""
    path = table_path(given)
    doc = load(path)
    problems = check_mapping(doc, (), doc.data, TOP)
    if doc.data.get("parts") not in (None, 1) and not problems:
        problems.append(doc.problem(("parts",), f"format {doc.data['parts']!r}: this reads 1"))
    entries = doc.data.get("entries")
    parts = []
    for i, raw in enumerate(entries if isinstance(entries, list) else []):
        part = _entry(doc, path.parent, i, raw, problems)
        if part is not None:
            parts.append(part)
    if problems:
        raise SpecError(problems)
    return PartsTable(path, tuple(parts))


def _entry(doc: Document, base: Path, i: int, raw: Any, problems: list[Problem]) -> Part | None:
    path = ("entries", i)
    found = check_mapping(doc, path, raw, ENTRY, "name/glob|regex/valve/recipe/limits")
    if found:
        problems += found
        return None
    kinds = [k for k in ("glob", "regex") if k in raw]
    if len(kinds) != 1:
        problems.append(doc.problem(path, "give exactly one of glob or regex"))
        return None
    kind = kinds[0]
    pattern = raw[kind]
    if kind == "regex":
        try:
            re.compile(pattern)
        except re.error as e:
            problems.append(doc.problem((*path, "regex"), f"not a regular expression: {e}"))
            return None
    recipe = None
    if "recipe" in raw:
        recipe = (base / raw["recipe"]).resolve()
        if not recipe.is_file():
            problems.append(doc.problem((*path, "recipe"), f"no recipe file {recipe}"))
    from twin.valvefile import valve_path

    valve = str(raw["valve"])
    is_path = valve.endswith((".yaml", ".yml")) or "/" in valve
    vp = (base / valve).resolve() if is_path else valve_path(valve, None)
    if not vp.is_file():
        problems.append(doc.problem((*path, "valve"), f"no valve file for {valve!r} ({vp})"))
    examples = raw.get("examples", [])
    part = Part(
        i, pattern, kind, valve, recipe, dict(raw.get("limits") or {}),
        tuple(str(x) for x in examples), str(raw.get("name", "")), doc, base,
        canopen=_canopen(doc, path, raw.get("canopen"), problems),
    )  # fmt: skip
    for j, ex in enumerate(examples):
        if not isinstance(ex, str):
            problems.append(doc.problem((*path, "examples", j), "must be a string"))
        elif not part.matches(ex):
            problems.append(
                doc.problem((*path, "examples", j), f"{ex!r} does not match the entry's {kind}")
            )
    return part


def _canopen(
    doc: Document, path: tuple[Any, ...], raw: Any, problems: list[Problem]
) -> dict[str, int]:
    """An entry's ``canopen: {vendor_id, product_code}``: each an UNSIGNED32 (0 …
    0xFFFFFFFF, YAML's ``0x…`` allowed), at least one given."""
    if raw is None:
        return {}
    out: dict[str, int] = {}
    where = (*path, "canopen")
    for k in raw:
        if k not in CANOPEN_KEYS:
            problems.append(
                doc.problem((*where, k), f"unknown key; known: {', '.join(CANOPEN_KEYS)}")
            )
    for k in CANOPEN_KEYS:
        if k not in raw:
            continue
        v = raw[k]
        if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= 0xFFFFFFFF:
            problems.append(
                doc.problem((*where, k), f"{v!r} is not an UNSIGNED32 (0 … 0xFFFFFFFF)")
            )
        else:
            out[k] = v
    if not raw:
        problems.append(doc.problem(where, f"give {' and/or '.join(CANOPEN_KEYS)}"))
    return out


def apply_limits(recipe: Any, part: Part) -> Any:
    """``recipe`` with the part's limits in place of its own in every step producing the
    characteristic (the recipe's decision rule where a limit states none); SpecError at
    the table's file, line and key for a limit that is not one or that no step uses."""
    if not part.limits:
        return recipe
    from procedures import PROCEDURES

    from .recipe import _limits

    path = ("entries", part.index)
    problems: list[Problem] = []
    used: set[str] = set()
    for step in recipe.steps:
        proc = PROCEDURES[step.procedure]
        produced = set(proc.characteristic_names(step.params))
        mine = {k: v for k, v in part.limits.items() if k in produced}
        if not mine:
            continue
        used |= set(mine)
        limits = _limits(
            part.doc, path, mine, proc, step.params, recipe.info, step.supply_pressure_bar,
            problems,
        )  # fmt: skip
        for k, lim in limits.items():
            step.limits[k] = lim if lim.rule else lim.with_rule(recipe.decision_rule)
    for k in part.limits:
        if k not in used:
            problems.append(
                part.doc.problem((*path, "limits", k), "no step of the recipe produces it")
            )
    if problems:
        raise SpecError(problems)
    return recipe
