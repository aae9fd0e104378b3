"""YAML with line numbers, and declarative field checks that name file, line and key.

Used for valve catalogue files here and for recipes in :mod:`bench.recipe`. Loading has
``yaml.safe_load`` semantics, plus: duplicate keys are errors, and every key path keeps
the line it was written on so that an error can point at it.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import yaml

from .validate import FINITE, Range, did_you_mean, is_number, unit_of, yaml_number_hint

KeyPath = tuple[Any, ...]


class SpecError(ValueError):
    """One or more problems in a YAML file; each names file, line and key."""

    def __init__(self, problems: list[Problem]) -> None:
        self.problems = problems
        super().__init__("\n".join(str(p) for p in problems))


@dataclass(frozen=True)
class Problem:
    file: str
    line: int | None
    key: str
    message: str

    def __str__(self) -> str:
        where = f"{self.file}:{self.line}" if self.line else self.file
        return f"{where}: {self.key}: {self.message}" if self.key else f"{where}: {self.message}"


def dotted(path: KeyPath) -> str:
    """``("steps", 0, "limits")`` → ``steps[0].limits``."""
    out = ""
    for p in path:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else str(p))
    return out


@dataclass
class Document:
    """A loaded YAML document: plain Python ``data`` and the line of every key path."""

    file: str
    data: Any
    lines: dict[KeyPath, int] = field(default_factory=dict)

    def line(self, path: KeyPath) -> int | None:
        """Line of ``path``, or of its nearest parent that has one."""
        path = tuple(path)
        while path and path not in self.lines:
            path = path[:-1]
        return self.lines.get(path)

    def problem(self, path: KeyPath, message: str) -> Problem:
        return Problem(self.file, self.line(path), dotted(path), message)


#: files larger than this are refused before parsing: a recipe or valve file is a few kB
MAX_FILE_BYTES = 1_000_000
#: nodes built from one document, every expansion of an alias counted: bounds what a
#: "billion laughs" alias bomb can make of a small file
MAX_NODES = 100_000
CORE = "tag:yaml.org,2002:"
#: the tags of YAML's core schema; any other (``!!python/...``, ``!!binary``, custom
#: ``!tags``) is refused wherever it appears
SCALAR_TAGS = {CORE + t for t in ("str", "int", "float", "bool", "null", "timestamp")}


def load(path: str | Path, text: str | None = None) -> Document:
    """Load one YAML document from ``path`` (or ``text``), keeping key lines.

    Raises SpecError for a missing, oversized (> 1 MB) or non-UTF-8 file, text that is
    not YAML (with the line where the broken construct began and where the parser
    stopped), duplicate keys, keys that are not plain scalars, tags outside YAML's core
    schema, alias expansion beyond :data:`MAX_NODES` nodes, and documents that are not a
    mapping. Dates stay text.
    """
    name = str(path)
    if text is None:
        text = _read_text(Path(path), name)
    elif len(text) > MAX_FILE_BYTES:
        raise SpecError([Problem(name, None, "", _too_big(len(text)))])
    doc = Document(name, None)
    node, doc.data = _parse(text, doc)
    if node is None:
        raise SpecError([Problem(name, 1, "", "empty document; expected a mapping")])
    if not isinstance(doc.data, dict):
        kind = type(doc.data).__name__
        raise SpecError(
            [
                Problem(
                    name,
                    node.start_mark.line + 1,
                    "",
                    f"the document must be a mapping of keys, not a {kind}",
                )
            ]
        )
    return doc


def parse_value(text: str, name: str = "<value>") -> Any:
    """One YAML value (a command-line ``KEY=VALUE``'s value) with the protections of
    :func:`load`: size, core-schema tags only, bounded alias expansion."""
    if len(text) > MAX_FILE_BYTES:
        raise SpecError([Problem(name, None, "", _too_big(len(text)))])
    return _parse(text, Document(name, None))[1]


def _parse(text: str, doc: Document) -> tuple[yaml.Node | None, Any]:
    """(root node, Python value) of one YAML document, built by :func:`_build`; every
    YAML error (a control character, a syntax error, a value that cannot be built) a
    SpecError naming the document, the line and the key written last before it."""
    name = doc.file
    loader = None
    try:
        loader = yaml.SafeLoader(text)  # the reader refuses control characters here
        node = loader.get_single_node()
        return node, (None if node is None else _build(node, (), doc, loader, [MAX_NODES]))
    except yaml.reader.ReaderError as e:
        raise SpecError([_reader_problem(name, text, e)]) from None
    except yaml.MarkedYAMLError as e:
        problem = _parse_problem(name, e)
        key = _key_at(text, problem.line) if problem.line else ""
        raise SpecError([replace(problem, key=key)]) from None
    except yaml.YAMLError as e:
        raise SpecError([Problem(name, None, "", f"not valid YAML: {e}")]) from None
    except RecursionError:
        raise SpecError([Problem(name, None, "", "not valid YAML: nested too deeply")]) from None
    finally:
        if loader is not None:
            loader.dispose()


#: what YAML's reader refuses (its own test, yaml.reader.Reader.NON_PRINTABLE)
_NON_PRINTABLE = yaml.reader.Reader.NON_PRINTABLE


def _reader_problem(name: str, text: str, e: yaml.reader.ReaderError) -> Problem:
    """A character YAML does not allow (a NUL, a control character), at its line and
    column, under the key written last before it."""
    pos = max(0, min(e.position, len(text)))
    line = text.count("\n", 0, pos) + 1
    column = pos - (text.rfind("\n", 0, pos) + 1) + 1
    return Problem(
        name,
        line,
        _key_at(text, line),
        f"not valid YAML: the control character U+{e.character:04X} at column {column} is "
        "not allowed (remove it; tabs and line breaks are fine)",
    )


def _key_at(text: str, line: int) -> str:
    """The key path written last on or before ``line`` (1-based), as far as ``text``
    (its control characters taken for spaces) parses; "" if none."""
    stack: list[list[Any]] = []  # ["map", key, expecting a key] or ["seq", index, False]
    found = ""

    def path() -> str:
        return dotted(tuple(f[1] for f in stack if f[1] is not None and f[1] != -1))

    def value_ends() -> None:
        if stack and stack[-1][0] == "map":
            stack[-1][2] = True

    try:
        for ev in yaml.parse(_NON_PRINTABLE.sub(" ", text), Loader=yaml.SafeLoader):
            if ev.start_mark.line + 1 > line:
                break
            if isinstance(ev, (yaml.MappingEndEvent, yaml.SequenceEndEvent)):
                stack.pop()
                value_ends()
            elif stack and stack[-1][0] == "map" and stack[-1][2]:
                if not isinstance(ev, yaml.ScalarEvent):
                    break  # a key that is not text: named by the loader
                stack[-1][1:] = [ev.value, False]
                found = path()
            elif isinstance(ev, (yaml.ScalarEvent, yaml.AliasEvent, yaml.CollectionStartEvent)):
                if stack and stack[-1][0] == "seq":
                    stack[-1][1] += 1
                    found = path()
                if isinstance(ev, yaml.MappingStartEvent):
                    stack.append(["map", None, True])
                elif isinstance(ev, yaml.SequenceStartEvent):
                    stack.append(["seq", -1, False])
                else:
                    value_ends()
    except (yaml.YAMLError, RecursionError):
        pass  # as far as it parses
    return found


def _too_big(size: int) -> str:
    return (
        f"the file is {size:,} bytes; files over {MAX_FILE_BYTES:,} bytes are refused "
        "(a recipe or valve file is a few kB)"
    )


def _read_text(path: Path, name: str) -> str:
    try:
        size = path.stat().st_size
        if size > MAX_FILE_BYTES:
            raise SpecError([Problem(name, None, "", _too_big(size))])
        with open(path, "rb") as f:
            raw = f.read(MAX_FILE_BYTES + 1)
    except FileNotFoundError:
        raise SpecError([Problem(name, None, "", "file not found")]) from None
    except IsADirectoryError:
        raise SpecError([Problem(name, None, "", "is a folder, not a file")]) from None
    except OSError as e:
        raise SpecError([Problem(name, None, "", f"cannot read: {e.strerror or e}")]) from None
    if len(raw) > MAX_FILE_BYTES:  # grew while we looked
        raise SpecError([Problem(name, None, "", _too_big(len(raw)))])
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as e:
        line = raw.count(b"\n", 0, e.start) + 1
        column = e.start - (raw.rfind(b"\n", 0, e.start) + 1) + 1
        raise SpecError(
            [
                Problem(
                    name,
                    line,
                    "",
                    f"not UTF-8 text: byte 0x{raw[e.start]:02x} at column {column} "
                    "(save the file as UTF-8)",
                )
            ]
        ) from None


def _parse_problem(name: str, e: yaml.MarkedYAMLError) -> Problem:
    """The parser's complaint, at the line where it stopped, naming where the broken
    construct began when that is elsewhere."""
    line = e.problem_mark.line + 1 if e.problem_mark else None
    text = e.problem or "syntax error"
    if e.context:
        began = e.context_mark.line + 1 if e.context_mark else None
        where = f" on line {began}" if began and began != line else ""
        text = f"{text} ({e.context}{where})"
    return Problem(name, line, "", f"not valid YAML: {text}")


def _tag_problem(node: yaml.Node, allowed: set[str] | str) -> str | None:
    ok = node.tag in allowed if isinstance(allowed, set) else node.tag == allowed
    if ok:
        return None
    tag = node.tag.replace(CORE, "!!")
    return (
        f"the tag {tag} is not allowed: only plain YAML (mappings, lists, text, numbers, "
        "true/false)"
    )


def _build(
    node: yaml.Node, path: KeyPath, doc: Document, loader: yaml.SafeLoader, budget: list[int]
) -> Any:
    budget[0] -= 1
    if budget[0] < 0:
        raise SpecError(
            [
                Problem(
                    doc.file,
                    node.start_mark.line + 1,
                    dotted(path),
                    f"more than {MAX_NODES:,} values once aliases are expanded (an alias "
                    "bomb?); write the values out",
                )
            ]
        )
    doc.lines.setdefault(path, node.start_mark.line + 1)
    if isinstance(node, yaml.MappingNode):
        bad = _tag_problem(node, CORE + "map")
        if bad:
            raise SpecError([Problem(doc.file, node.start_mark.line + 1, dotted(path), bad)])
        out: dict[Any, Any] = {}
        for knode, vnode in node.value:
            if not isinstance(knode, yaml.ScalarNode) or _tag_problem(knode, SCALAR_TAGS):
                raise SpecError(
                    [
                        Problem(
                            doc.file,
                            knode.start_mark.line + 1,
                            dotted(path),
                            "a key must be plain text or a number",
                        )
                    ]
                )
            key = _scalar(knode, loader, doc, path)
            kpath = (*path, key)
            if key in out:
                raise SpecError(
                    [
                        Problem(
                            doc.file,
                            knode.start_mark.line + 1,
                            dotted(kpath),
                            f"duplicate key (first on line {doc.lines[kpath]})",
                        )
                    ]
                )
            doc.lines[kpath] = knode.start_mark.line + 1
            out[key] = _build(vnode, kpath, doc, loader, budget)
        return out
    if isinstance(node, yaml.SequenceNode):
        bad = _tag_problem(node, CORE + "seq")
        if bad:
            raise SpecError([Problem(doc.file, node.start_mark.line + 1, dotted(path), bad)])
        return [_build(v, (*path, i), doc, loader, budget) for i, v in enumerate(node.value)]
    bad = _tag_problem(node, SCALAR_TAGS)
    if bad:
        raise SpecError([Problem(doc.file, node.start_mark.line + 1, dotted(path), bad)])
    return _scalar(node, loader, doc, path)


def _scalar(node: yaml.ScalarNode, loader: yaml.SafeLoader, doc: Document, path: KeyPath) -> Any:
    if node.tag == CORE + "timestamp":
        return node.value  # a date is text here (a recipe name, a note)
    try:
        return loader.construct_object(node)
    except (yaml.YAMLError, ValueError) as e:  # e.g. !!int abc, !!float x
        what = getattr(e, "problem", None) or str(e)
        raise SpecError(
            [Problem(doc.file, node.start_mark.line + 1, dotted(path), f"not valid YAML: {what}")]
        ) from None


# ---- declarative checks -----------------------------------------------------------------
Check = Callable[[Any], str | None]


@dataclass(frozen=True)
class Key:
    """One allowed key: its type(s), whether required, and extra value checks (a
    :class:`~core.validate.Range` is one)."""

    types: tuple[type, ...] | type
    required: bool = False
    checks: tuple[Check, ...] = ()
    doc: str = ""


def number(
    low: float | None = None,
    high: float | None = None,
    *,
    low_open: bool = False,
    high_open: bool = False,
    unit: str = "",
) -> Range:
    """The range check of a number key (prints as its limit, e.g. ``0 < x ≤ 2000 bar``)."""
    return Range(low, high, low_open, high_open, unit)


def one_of(*choices: Any) -> Check:
    def _check(x: Any) -> str | None:
        if x not in choices:
            return f"{x!r} is not one of {', '.join(map(str, choices))}" + (
                did_you_mean(x, choices).split(";")[0] if isinstance(x, str) else ""
            )
        return None

    return _check


NUMBER = (int, float)


def type_name(types: tuple[type, ...] | type) -> str:
    types = types if isinstance(types, tuple) else (types,)
    names = {
        int: "number",
        float: "number",
        str: "string",
        list: "list",
        dict: "mapping",
        bool: "true/false",
    }
    return " or ".join(dict.fromkeys(names.get(t, t.__name__) for t in types))


def is_type(value: Any, types: tuple[type, ...] | type) -> bool:
    types = types if isinstance(types, tuple) else (types,)
    if isinstance(value, bool) and bool not in types:
        return False
    return isinstance(value, types)


def value_problem(
    value: Any,
    types: tuple[type, ...] | type,
    checks: tuple[Check, ...] | Check | None = (),
    key: str = "",
) -> str | None:
    """What is wrong with one value: its type (text that reads as a number says how to
    write it), a number that is not finite, or the first failed check; None if fine. A
    range without a unit takes the one ``key`` names (``_bar``, ``_pct``, ``_s``...)."""
    if not is_type(value, types):
        hint = yaml_number_hint(value) if float in _tuple(types) or int in _tuple(types) else ""
        return f"must be a {type_name(types)}, got {value!r}{hint}"
    if is_number(value):
        bad = FINITE.problem(value)
        if bad:
            return bad
    for c in _tuple(checks):
        if isinstance(c, Range) and not c.unit and key:
            c = replace(c, unit=unit_of(key))
        msg = c(value)
        if msg:
            return str(msg)
    return None


def _tuple(x: Any) -> tuple[Any, ...]:
    if x is None:
        return ()
    return x if isinstance(x, tuple) else (x,)


def check_mapping(
    doc: Document, path: KeyPath, value: Any, schema: Mapping[str, Key], what: str = ""
) -> list[Problem]:
    """Problems with the mapping at ``path``: not a mapping, unknown keys (with a
    suggestion), missing required keys, wrong types, numbers that are not finite, failed
    value checks."""
    if not isinstance(value, dict):
        return [
            doc.problem(
                path, f"must be a mapping{what and ' of ' + what}, got {type_name(type(value))}"
            )
        ]
    problems = []
    for key in value:
        if key not in schema:
            problems.append(doc.problem((*path, key), "unknown key" + did_you_mean(key, schema)))
    for key, spec in schema.items():
        kpath = (*path, key)
        if key not in value:
            if spec.required:
                problems.append(
                    Problem(doc.file, doc.line(path), dotted(kpath), "missing required key")
                )
            continue
        msg = value_problem(value[key], spec.types, spec.checks, str(key))
        if msg:
            problems.append(doc.problem(kpath, msg))
    return problems


def raise_if(problems: Iterable[Problem]) -> None:
    problems = list(problems)
    if problems:
        raise SpecError(problems)
