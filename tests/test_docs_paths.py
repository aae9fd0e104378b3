"""Docs point only at what exists: every repository path that README.md, docs/, the other
Markdown files and the code's comments and docstrings name is in the repository (a file,
a folder, a module named without ``.py``, or a glob that matches). Placeholders
(``runs/<run id>/``) and paths a run creates are not repository paths and are skipped."""

from __future__ import annotations

import re
from pathlib import Path

from conftest import ROOT

#: the repository's top-level folders: a path is one of these, then more
TOP = ("bench", "core", "devices", "procedures", "twin", "tests", "docs", "recipes", "rigs")
TOP += ("benchmarks", "campaigns", ".ci")
TOPS = "|".join(re.escape(t) for t in TOP)
PATH = re.compile(rf"(?<![\w./-])((?:{TOPS})/[\w.\-/*<>{{}}]*[\w*/])")
#: where paths are named: what a reader reads, and the code (tests name files that must
#: not exist — hostile inputs — so they are not read)
SOURCES = ("README.md", "docs/*.md", "*/**/*.md", ".ci/run")
CODE = ("bench", "core", "devices", "procedures", "twin", "benchmarks", "docs")


def named_paths(text: str) -> list[tuple[int, str]]:
    """(line, path) of every repository path in ``text``, placeholders left out."""
    found = []
    for i, line in enumerate(text.splitlines(), 1):
        for m in PATH.finditer(line):
            path = m.group(1).rstrip("/.")
            if not any(c in path for c in "<>{}"):
                found.append((i, path))
    return found


def exists(path: str) -> bool:
    if "*" in path:
        return any(ROOT.glob(path))
    p = ROOT / path
    return p.exists() or p.with_suffix(".py").exists()


def files() -> list[Path]:
    out = {p for pattern in SOURCES for p in ROOT.glob(pattern)}
    out |= {p for top in CODE for p in (ROOT / top).rglob("*.py")}
    return sorted(p for p in out if ".venv" not in p.parts and "runs" not in p.parts)


def test_the_path_finder_finds_paths_and_skips_placeholders():
    text = "see docs/fmu.md and `runs/<run id>/results.json`, bench/cli/ (one module)\n"
    assert named_paths(text) == [(1, "docs/fmu.md"), (1, "bench/cli")]
    assert not exists("devices/can_daq.py") and exists("bench/events")


def test_every_path_the_docs_and_the_code_name_exists():
    missing = [
        f"{f.relative_to(ROOT)}:{line}: {path}"
        for f in files()
        for line, path in named_paths(f.read_text(encoding="utf-8"))
        if not exists(path)
    ]
    assert not missing, "paths that do not exist:\n" + "\n".join(missing)
