"""Reading a valve's EDS (CiA 306) before anything talks to it: every problem at its file,
line and key (``[6300sub1].DataType``), then the object dictionary as ``canopen`` builds
it. ``canopen``'s own importer (configparser) reports neither the line of a bad value
nor most bad values at all (it skips what it cannot convert), so the file is checked
here first, line by line.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from core.yamlspec import Problem, SpecError

from . import profile as p

#: the objects the bench's CiA 408 driver needs of a valve's EDS, ``(index, sub)``
REQUIRED = (
    (p.DEVICE_TYPE, None),
    (p.IDENTITY, 1),
    (p.IDENTITY, 2),
    (p.HEARTBEAT, None),
    (p.CONTROL_WORD, None),
    (p.STATUS_WORD, None),
    (p.SETPOINT, 1),
    (p.ACTUAL, 1),
)
#: an EDS larger than this is not a valve's [bytes]
MAX_BYTES = 4_000_000
_INDEX = re.compile(r"^[0-9A-Fa-f]{4}$")
_SUB = re.compile(r"^([0-9A-Fa-f]{4})sub([0-9A-Fa-f]{1,2})$", re.IGNORECASE)
_INT = re.compile(r"^(\$NODEID\+)?(0x[0-9A-Fa-f]+|-?[0-9]+)(\+\$NODEID)?$", re.IGNORECASE)
_RANGES = {
    p.INTEGER8: (-(2**7), 2**7 - 1),
    p.INTEGER16: (-(2**15), 2**15 - 1),
    0x4: (-(2**31), 2**31 - 1),
    p.UNSIGNED8: (0, 2**8 - 1),
    p.UNSIGNED16: (0, 2**16 - 1),
    p.UNSIGNED32: (0, 2**32 - 1),
    0x1: (0, 1),
}


def _sections(path: str, text: str, problems: list[Problem]) -> dict[str, dict[str, Any]]:
    """``{section: {key: (value, line), "": line}}``; duplicate sections and keys, and
    lines that are neither, are problems."""
    out: dict[str, dict[str, Any]] = {}
    current: dict[str, Any] | None = None
    name = ""
    for n, raw in enumerate(text.splitlines(), 1):
        line = raw.split(";", 1)[0].strip() if not raw.lstrip().startswith("[") else raw.strip()
        if not line or line.startswith("#"):
            continue
        if line.startswith("["):
            if not line.endswith("]"):
                problems.append(Problem(path, n, line, "a section header ends with ]"))
                current = None
                continue
            name = line[1:-1].strip()
            if name in out:
                problems.append(
                    Problem(
                        path, n, f"[{name}]", f"section repeated (first at line {out[name]['']})"
                    )
                )
                current = None
                continue
            current = out[name] = {"": n}
            continue
        if "=" not in line:
            problems.append(Problem(path, n, line[:40], "not a section, key=value or comment"))
            continue
        key, value = (s.strip() for s in line.split("=", 1))
        if current is None:
            problems.append(Problem(path, n, key, "a key before any section"))
        elif key in current:
            problems.append(
                Problem(
                    path, n, f"[{name}].{key}", f"key repeated (first at line {current[key][1]})"
                )
            )
        else:
            current[key] = (value, n)
    return out


def _int(value: str) -> int | None:
    m = _INT.match(value.replace(" ", ""))
    if not m:
        return None
    return int(m.group(2), 0)


def _check_variable(path: str, name: str, sec: dict[str, Any], problems: list[Problem]) -> None:
    line0 = sec[""]

    def need(key: str) -> tuple[str, int] | None:
        if key not in sec:
            problems.append(Problem(path, line0, f"[{name}].{key}", "missing"))
            return None
        return sec[key]  # type: ignore[no-any-return]

    need("ParameterName")
    dt = need("DataType")
    data_type = None
    if dt is not None:
        data_type = _int(dt[0])
        if data_type is None or data_type not in p.DATA_TYPES:
            known = ", ".join(f"0x{k:04X}" for k in p.DATA_TYPES)
            problems.append(
                Problem(path, dt[1], f"[{name}].DataType", f"{dt[0]!r}: not a data type ({known})")
            )
            data_type = None
    acc = need("AccessType")
    if acc is not None and acc[0].lower() not in p.ACCESS:
        problems.append(
            Problem(
                path, acc[1], f"[{name}].AccessType", f"{acc[0]!r}: one of {', '.join(p.ACCESS)}"
            )
        )
    for key in ("DefaultValue", "ParameterValue", "LowLimit", "HighLimit"):
        if key not in sec or data_type is None or data_type not in _RANGES:
            continue
        value, line = sec[key]
        if value == "":
            continue
        v = _int(value)
        lo, hi = _RANGES[data_type]
        if v is None:
            problems.append(Problem(path, line, f"[{name}].{key}", f"{value!r} is not an integer"))
        elif not lo <= v <= hi and "$NODEID" not in value.upper():
            problems.append(
                Problem(
                    path,
                    line,
                    f"[{name}].{key}",
                    f"{value} is outside the data type's range {lo} … {hi}",
                )
            )
    if "PDOMapping" in sec and sec["PDOMapping"][0] not in ("0", "1", "0x0", "0x1"):
        problems.append(Problem(path, sec["PDOMapping"][1], f"[{name}].PDOMapping", "0 or 1"))


def check_eds(path: str | Path) -> list[Problem]:
    """Every problem of the EDS at ``path`` (file, line, key): unreadable, malformed
    lines, repeated sections or keys, objects without a name, data type or access, values
    that are not numbers or do not fit their type, sub-objects without their object, and
    the CiA 408 objects the driver needs (:data:`REQUIRED`) missing."""
    name = str(path)
    try:
        data = Path(path).read_bytes()
    except OSError as e:
        return [Problem(name, None, "eds", f"cannot read: {e.strerror or e}")]
    if len(data) > MAX_BYTES:
        return [Problem(name, None, "eds", f"{len(data)} bytes: not an EDS (> {MAX_BYTES})")]
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        text = data.decode("latin-1")
    problems: list[Problem] = []
    secs = _sections(name, text, problems)
    objects: dict[int, dict[str, Any]] = {}
    subs: dict[tuple[int, int], dict[str, Any]] = {}
    for sec_name, sec in secs.items():
        if _INDEX.match(sec_name):
            index = int(sec_name, 16)
            objects[index] = sec
            otype = _int(sec["ObjectType"][0]) if "ObjectType" in sec else 7
            if otype is None or otype not in (2, 7, 8, 9):
                problems.append(
                    Problem(
                        name,
                        sec["ObjectType"][1],
                        f"[{sec_name}].ObjectType",
                        f"{sec['ObjectType'][0]!r}: 0x7 (VAR), 0x8 (ARRAY), 0x9 (RECORD) or 0x2",
                    )
                )
            elif otype in (2, 7):
                _check_variable(name, sec_name, sec, problems)
            elif "ParameterName" not in sec:
                problems.append(Problem(name, sec[""], f"[{sec_name}].ParameterName", "missing"))
        elif m := _SUB.match(sec_name):
            subs[(int(m.group(1), 16), int(m.group(2), 16))] = sec
            _check_variable(name, sec_name, sec, problems)
    for (index, sub), sec in subs.items():
        if index not in objects:
            problems.append(
                Problem(
                    name,
                    sec[""],
                    f"[{index:04X}sub{sub:X}]",
                    f"sub-object of [{index:04X}], which is not in the file",
                )
            )
    if "DeviceInfo" not in secs:
        problems.append(Problem(name, None, "[DeviceInfo]", "missing (mandatory, CiA 306)"))
    for index, want in REQUIRED:
        present = index in objects if want is None else (index, want) in subs
        if not present:
            key = f"[{index:04X}]" if want is None else f"[{index:04X}sub{want:X}]"
            problems.append(
                Problem(name, None, key, "missing: the CiA 408 driver needs this object")
            )
    return problems


def load_eds(path: str | Path, node_id: int) -> Any:
    """The ``canopen`` object dictionary of the EDS at ``path`` for ``node_id``;
    SpecError with every problem (file, line, key) first."""
    problems = check_eds(path)
    if problems:
        raise SpecError(problems)
    import canopen

    try:
        return canopen.import_od(str(path), node_id)
    except Exception as e:  # what configparser or canopen still refuse
        raise SpecError([Problem(str(path), None, "eds", f"not readable as an EDS: {e}")]) from None
