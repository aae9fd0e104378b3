"""Measurement procedures (docs/architecture.md §7), one module each, found by discovery:
every module of this package that defines ``PROCEDURE`` (an instance of
:class:`~procedures.base.Procedure`) is registered under its ``name``. Adding a procedure
is adding a module."""

from __future__ import annotations

import importlib
import pkgutil

from .base import Procedure


def _discover() -> dict[str, Procedure]:
    found: dict[str, Procedure] = {}
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        module = importlib.import_module(f"{__name__}.{info.name}")
        proc = getattr(module, "PROCEDURE", None)
        if isinstance(proc, Procedure):
            if proc.name in found:
                raise RuntimeError(f"two procedures are named {proc.name!r}")
            found[proc.name] = proc
    return found


#: every procedure by its recipe name
PROCEDURES: dict[str, Procedure] = _discover()

__all__ = ["PROCEDURES", "Procedure"]
