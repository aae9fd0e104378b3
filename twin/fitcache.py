"""The cache of catalogue fits: the spool dynamics fitted to a valve file's figures, kept
per file content and fit version in ``$VALVEBENCH_CACHE`` (else ``$XDG_CACHE_HOME`` or
``~/.cache``)/``valvebench/fits``, so a catalogue twin is fitted once per machine. An
unreadable entry is ignored (refitted); one that cannot be written is only logged."""

from __future__ import annotations

import hashlib
import json
import logging
import os
import tempfile
from pathlib import Path
from typing import Any

from .valvefile import ValveFile

log = logging.getLogger(__name__)


def cache_dir() -> Path:
    base = (
        os.environ.get("VALVEBENCH_CACHE")
        or os.environ.get("XDG_CACHE_HOME")
        or (Path.home() / ".cache")
    )
    return Path(base) / "valvebench" / "fits"


def _path(vf: ValveFile, version: int) -> Path:
    key = hashlib.sha256(f"{vf.text_hash}:{version}".encode()).hexdigest()[:24]
    return cache_dir() / f"{vf.id}-{key}.json"


def read(vf: ValveFile, version: int) -> dict[str, Any] | None:
    """The cached fit of ``vf`` at fit ``version``, or None."""
    path = _path(vf, version)
    if not path.exists():
        return None
    try:
        doc = json.loads(path.read_text())
    except (ValueError, OSError):
        log.warning("ignoring unreadable fit cache %s", path)
        return None
    return doc if isinstance(doc, dict) else None


def write(vf: ValveFile, version: int, fit: dict[str, Any]) -> None:
    """Keep ``fit`` atomically: written to a temporary file of this writer's own (several
    processes may fit the same valve at once, e.g. parallel test workers) and renamed, so
    a reader sees the whole of one writer's file or none."""
    path = _path(vf, version)
    tmp: Path | None = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}-", suffix=".tmp")
        tmp = Path(name)
        with os.fdopen(fd, "w") as f:
            f.write(json.dumps(fit, indent=1))
        tmp.replace(path)
    except OSError as e:
        log.warning("cannot write fit cache %s: %s", path, e)
        if tmp is not None:
            tmp.unlink(missing_ok=True)
