"""Which way the packages depend (docs/architecture.md §1): ``bench → procedures →
devices → twin → core``. Every module's imports, read with ``ast`` — at its top and inside
its functions alike (a lazy import is a dependency too) — point down the chain, never up.
Static: nothing is imported (what importing loads: tests/devices/test_layers.py)."""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

import pytest
from conftest import ROOT

#: each package and the packages it must not import
FORBIDDEN = {
    "core": {"twin", "devices", "procedures", "bench"},
    "twin": {"devices", "procedures", "bench"},
    "devices": {"procedures", "bench"},
    "procedures": {"bench"},
}
#: documented exceptions: (importing module, imported package) → why
EXCEPTIONS: dict[tuple[str, str], str] = {}


def imports(path: Path, module: str) -> Iterator[tuple[str, int]]:
    """(imported module, line) for every import statement of the file, relative ones
    resolved against ``module`` (its dotted name)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    package = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, node.lineno
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - node.level + 1]
                yield ".".join([*base, *([node.module] if node.module else [])]), node.lineno
            elif node.module:
                yield node.module, node.lineno


def modules(package: str) -> Iterator[tuple[Path, str]]:
    root = ROOT / package
    for path in sorted(root.rglob("*.py")):
        parts = path.relative_to(ROOT).with_suffix("").parts
        yield path, ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def test_the_import_reader_resolves_relative_imports(tmp_path):
    f = tmp_path / "m.py"
    f.write_text("from . import a\nfrom ..b import c\nimport d.e\ndef f():\n    from .g import h\n")
    assert list(imports(f, "pkg.sub.m")) == [
        ("pkg.sub", 1),
        ("pkg.b", 2),
        ("d.e", 3),
        ("pkg.sub.g", 5),
    ]


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_dependencies_point_one_way(package):
    wrong = []
    for path, module in modules(package):
        for name, line in imports(path, module):
            top = name.split(".")[0]
            if top in FORBIDDEN[package] and (module, top) not in EXCEPTIONS:
                wrong.append(f"{path.relative_to(ROOT)}:{line} imports {name}")
    assert wrong == []


def test_every_exception_is_still_needed():
    """An exception the code no longer needs is removed from the list."""
    for (module, target), why in EXCEPTIONS.items():
        path = ROOT / Path(*module.split("."))
        path = path / "__init__.py" if path.is_dir() else path.with_suffix(".py")
        assert why and any(n.split(".")[0] == target for n, _ in imports(path, module)), module
