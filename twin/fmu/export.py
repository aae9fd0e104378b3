"""``bench twin export``: the twin as an FMI 2.0 / 3.0 co-simulation FMU.

The FMU holds the C sources (``sources/``: the equations in ``valve_model.c``, the
variables in ``valve_fmu.c``, the FMI wrapper, the standard's headers and the generated
``fmu_config.h`` with this valve's start values), so that a real-time target compiles
them itself, and a binary for x86_64 Linux compiled here (``binaries/linux64`` for FMI 2,
``binaries/x86_64-linux`` for FMI 3) with gcc or cc (or ``$CC``). The model description
is made from :func:`twin.fmu.variables.variables`, as is the C variable table.

The GUID (FMI 3: instantiation token) is a UUID of the FMU's content: the same valve,
parameters, sensors and sources give the same GUID.
"""

from __future__ import annotations

import hashlib
import logging
import os
import platform
import re
import shlex
import shutil
import subprocess
import tempfile
import uuid
import xml.etree.ElementTree as ET
import zipfile
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from core.sensors import Sensor
from core.signals import SignalRange

from ..params import RigHydraulics, ValveParams
from .variables import (
    PARAMETERS,
    SUPPLY_MAX_BAR,
    TANK_MAX_BAR,
    UNITS,
    Variable,
    variables,
)

log = logging.getLogger(__name__)

SRC = Path(__file__).parent / "src"
#: the C sources every FMU carries, compiled in this order
C_SOURCES = {
    2: ("valve_model.c", "valve_fmu.c", "fmi2_cs.c"),
    3: ("valve_model.c", "valve_fmu.c", "fmi3_cs.c"),
}
HEADERS = ("valve_model.h", "valve_fmu.h")
FMI_HEADERS = {
    2: ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h"),
    3: ("fmi3Functions.h", "fmi3FunctionTypes.h", "fmi3PlatformTypes.h"),
}
#: the binary's folder in the FMU (FMI 2 platform name, FMI 3 platform tuple)
BINARY_DIR = {2: "binaries/linux64", 3: "binaries/x86_64-linux"}
#: how the binary is compiled: C99, no contraction of a*b+c into one rounding (the numba
#: kernel does not contract either, and the two are held to agree closely), no errno
#: from libm (sqrt becomes one instruction; results are the same)
CFLAGS = (
    "-std=c99",
    "-O3",
    "-fPIC",
    "-shared",
    "-fvisibility=hidden",
    "-ffp-contract=off",
    "-fno-math-errno",
    "-Wall",
)
GENERATOR = "ValveBench twin export"
#: the rig's sensors (devices/rig.py names) behind the FMU's signal outputs
SENSOR_OF = {"x_s": "spool", "Q_a": "flow", "p_A": "p_a", "p_B": "p_b"}
SENSOR_UNIT = {"x_s": ("rel", "%"), "Q_a": ("l/min",), "p_A": ("bar",), "p_B": ("bar",)}
#: a fixed time stamp for the archive's members: the same content, the same file
ZIP_TIME = (2024, 1, 1, 0, 0, 0)


class ExportError(Exception):
    """The FMU cannot be made (no compiler, a compiler error, an unsupported platform or
    setting); the message says what is missing."""


@dataclass
class FmuInfo:
    """What ``bench twin export --json`` prints (docs/fmu.md)."""

    fmu: str
    fmi: str
    valve: str
    guid: str
    platforms: list[str] = field(default_factory=lambda: ["linux64"])
    sources: bool = True

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def find_compiler() -> list[str]:
    """The C compiler: ``$CC`` (with its own flags), else gcc, else cc."""
    cc = os.environ.get("CC", "").strip()
    if cc:
        words = shlex.split(cc)
        if shutil.which(words[0]):
            return words
        raise ExportError(f"$CC is {cc!r}, which is not on PATH")
    for name in ("gcc", "cc"):
        path = shutil.which(name)
        if path:
            return [path]
    raise ExportError(
        "no C compiler: neither gcc nor cc is on PATH and $CC is not set; the FMU's "
        "linux64 binary is compiled at export (install gcc, e.g. `apt-get install gcc`)"
    )


def _check_platform() -> None:
    system, machine = platform.system(), platform.machine().lower()
    if system != "Linux" or machine not in ("x86_64", "amd64"):
        raise ExportError(
            f"the FMU's binary is built for x86_64 Linux; this is {system} {machine} (the "
            "sources in the FMU build elsewhere: see docs/fmu.md)"
        )


def fmu_sensors(sensors: dict[str, Sensor]) -> dict[str, Sensor]:
    """The sensors behind ``x_s_signal``, ``Q_a_signal``, ``p_A_signal``, ``p_B_signal``,
    from a rig's sensors (devices/rig.py names), their units checked."""
    out = {}
    for name, rig_name in SENSOR_OF.items():
        if rig_name not in sensors:
            raise ExportError(f"the rig has no {rig_name!r} sensor (for {name}_signal)")
        s = sensors[rig_name]
        if s.unit not in SENSOR_UNIT[name]:
            raise ExportError(
                f"sensor {rig_name!r}: unit {s.unit!r}; {name}_signal needs one of "
                f"{', '.join(SENSOR_UNIT[name])}"
            )
        out[name] = s
    return out


def _c_double(x: float | None) -> str:
    """A C double literal (an open end of a range: the largest double, signed)."""
    if x is None:
        raise ValueError("every FMU parameter has a bounded range")
    text = repr(float(x))
    return text if any(c in text for c in ".en") else text + ".0"


def _c_string(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def config_header(
    vs: list[Variable],
    valve: ValveParams,
    signal: SignalRange,
    sensors: dict[str, Sensor],
    token: str,
    valve_id: str,
) -> str:
    """``fmu_config.h``: the variable table, start values and ranges of this FMU."""
    by_name = {v.name: v for v in vs}
    lines = [
        f"/* fmu_config.h: generated by {GENERATOR} for {valve_id}; do not edit. */",
        "#ifndef FMU_CONFIG_H",
        "#define FMU_CONFIG_H",
        "",
        f"#define CFG_TOKEN {_c_string(token)}",
        f"#define CFG_NVARS {len(vs)}",
        "static const fmu_var CFG_VARS[CFG_NVARS] = {",
    ]
    for i, v in enumerate(vs):
        t = {"Real": "FMU_REAL", "Integer": "FMU_INTEGER", "Boolean": "FMU_BOOLEAN"}[v.type]
        lines.append(f"    {{{t}, {v.role}, {v.index}, {_c_string(v.name)}}}, /* {i} */")
    lines.append("};")

    def table(ctype: str, name: str, values: dict[str, str]) -> None:
        lines.append(f"static const {ctype} {name}[VM_NPARAM] = {{")
        lines.extend(f"    [{p.enum}] = {values[p.name]}," for p in PARAMETERS)
        lines.append("};")

    table(
        "double", "CFG_PARAM_START", {p.name: _c_double(by_name[p.name].start) for p in PARAMETERS}
    )
    table("double", "CFG_PARAM_MIN", {p.name: _c_double(p.range.low) for p in PARAMETERS})
    table("double", "CFG_PARAM_MAX", {p.name: _c_double(p.range.high) for p in PARAMETERS})
    table(
        "unsigned char",
        "CFG_PARAM_OPEN",
        {p.name: str(int(p.range.low_open) | 2 * int(p.range.high_open)) for p in PARAMETERS},
    )
    table("unsigned char", "CFG_PARAM_TUNABLE", {p.name: str(int(p.tunable)) for p in PARAMETERS})
    table("char *const", "CFG_PARAM_NAME", {p.name: _c_string(p.name) for p in PARAMETERS})
    # "1" (dimensionless) is not printed after a range: "0 < damping <= 5", not "... 5 1"
    units = {p.name: _c_string("" if p.unit == "1" else p.unit) for p in PARAMETERS}
    table("char *const", "CFG_PARAM_UNIT", units)
    curve = list(valve.flow_curve) + [(0.0, 0.0)] * (16 - len(valve.flow_curve))
    lines += [
        f"#define CFG_CURVE_N {len(valve.flow_curve)}",
        "static const double CFG_CURVE_SIGNAL_PCT[VM_MAX_CURVE] = {"
        + ", ".join(_c_double(s) for s, _ in curve)
        + "};",
        "static const double CFG_CURVE_FLOW_PCT[VM_MAX_CURVE] = {"
        + ", ".join(_c_double(q) for _, q in curve)
        + "};",
        f"#define CFG_U_MIN {_c_double(signal.min)}",
        f"#define CFG_U_MAX {_c_double(signal.max)}",
        "/* low, high (engineering units; the spool relative), signal min, signal max */",
        "static const double CFG_SENSOR[S_NSENSOR][4] = {",
    ]
    for name in ("x_s", "Q_a", "p_A", "p_B"):
        s = sensors[name]
        scale = 0.01 if s.unit == "%" else 1.0
        vals = (s.low * scale, s.high * scale, s.signal.min, s.signal.max)
        lines.append("    {" + ", ".join(_c_double(x) for x in vals) + f"}}, /* {name} */")
    lines += [
        "};",
        f"#define CFG_START_U {_c_double(by_name['u'].start)}",
        f"#define CFG_START_CIRCUIT {by_name['circuit'].start}",
        f"#define CFG_START_SUPPLY_BAR {_c_double(by_name['supply_pressure_bar'].start)}",
        f"#define CFG_START_TANK_BAR {_c_double(by_name['tank_pressure_bar'].start)}",
        f"#define CFG_START_LOAD {_c_double(by_name['load'].start)}",
        f"#define CFG_START_STEP_US {_c_double(by_name['step_us'].start)}",
        f"#define CFG_START_SETTLE_S {_c_double(by_name['settle_s'].start)}",
        f"#define CFG_SUPPLY_MAX_BAR {_c_double(SUPPLY_MAX_BAR)}",
        f"#define CFG_TANK_MAX_BAR {_c_double(TANK_MAX_BAR)}",
        "",
        "#endif",
        "",
    ]
    return "\n".join(lines)


# ---- model description ---------------------------------------------------------------------
def _xml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    return repr(float(v))


def _units(parent: ET.Element, vs: list[Variable]) -> None:
    used = sorted({v.unit for v in vs if v.unit})
    defs = ET.SubElement(parent, "UnitDefinitions")
    for name in used:
        exps, factor = UNITS[name]
        unit = ET.SubElement(defs, "Unit", name=name)
        attrs = {k: str(e) for k, e in exps.items()}
        if factor != 1.0:
            attrs["factor"] = repr(factor)
        ET.SubElement(unit, "BaseUnit", attrs)


def _log_categories(parent: ET.Element) -> None:
    cats = ET.SubElement(parent, "LogCategories")
    for name, text in (
        ("logStatusError", "errors: bad values, calls in the wrong state (always logged)"),
        ("logStatusWarning", "warnings (always logged)"),
        ("logEvents", "initialisation, circuit changes, faults on and off"),
    ):
        ET.SubElement(cats, "Category", name=name, description=text)


def _experiment(parent: ET.Element, step_us: float) -> None:
    ET.SubElement(
        parent,
        "DefaultExperiment",
        startTime="0.0",
        stopTime="1.0",
        stepSize=repr(step_us / 1e6),
    )


def model_description(
    fmi: int,
    vs: list[Variable],
    guid: str,
    model_identifier: str,
    valve_id: str,
    step_us: float,
) -> bytes:
    """modelDescription.xml (FMI 2.0 or 3.0) of the variables ``vs`` (value reference =
    position; FMI 2 leaves out the time)."""
    description = (
        f"ValveBench digital twin of the valve {valve_id} on the test rig (fixed step "
        f"{step_us:g} us): command in, spool, flows and port pressures out, as quantities "
        "and as the rig's transducers emit them"
    )
    common: dict[str, str] = {
        "modelName": f"ValveBench twin {valve_id}",
        "description": description,
        "generationTool": GENERATOR,
        "variableNamingConvention": "flat",
    }
    if fmi == 2:
        root = ET.Element(
            "fmiModelDescription",
            {"fmiVersion": "2.0", "guid": guid, "numberOfEventIndicators": "0", **common},
        )
        cs = ET.SubElement(
            root,
            "CoSimulation",
            modelIdentifier=model_identifier,
            canHandleVariableCommunicationStepSize="true",
            canInterpolateInputs="false",
            canBeInstantiatedOnlyOncePerProcess="false",
            canNotUseMemoryManagementFunctions="false",
            canGetAndSetFMUstate="false",
            canSerializeFMUstate="false",
            providesDirectionalDerivative="false",
        )
        files = ET.SubElement(cs, "SourceFiles")
        for name in C_SOURCES[2]:
            ET.SubElement(files, "File", name=name)
    else:
        root = ET.Element(
            "fmiModelDescription",
            {"fmiVersion": "3.0", "instantiationToken": guid, **common},
        )
        ET.SubElement(
            root,
            "CoSimulation",
            modelIdentifier=model_identifier,
            canHandleVariableCommunicationStepSize="true",
            fixedInternalStepSize=repr(step_us / 1e6),
            canBeInstantiatedOnlyOncePerProcess="false",
            canGetAndSetFMUState="false",
            canSerializeFMUState="false",
            providesDirectionalDerivative="false",
            providesAdjointDerivatives="false",
            hasEventMode="false",
            providesIntermediateUpdate="false",
            canReturnEarlyAfterIntermediateUpdate="false",
        )
    _units(root, vs)
    _log_categories(root)
    _experiment(root, step_us)
    mv = ET.SubElement(root, "ModelVariables")
    listed: list[tuple[int, Variable]] = []
    for vr, v in enumerate(vs):
        if fmi == 2 and v.causality == "independent":
            continue
        listed.append((vr, v))
        attrs: dict[str, str] = {"name": v.name, "valueReference": str(vr)}
        if v.description:
            attrs["description"] = v.description
        attrs["causality"] = v.causality
        attrs["variability"] = v.variability
        if v.causality == "parameter":
            attrs["initial"] = "exact"
        values: dict[str, str] = {}
        if v.unit and v.type == "Real":
            values["unit"] = v.unit
        if v.start is not None:
            values["start"] = _xml_value(v.start)
        if v.type != "Boolean":
            if v.min is not None:
                values["min"] = _xml_value(v.min if v.type == "Real" else int(v.min))
            if v.max is not None:
                values["max"] = _xml_value(v.max if v.type == "Real" else int(v.max))
        if fmi == 2:
            sv = ET.SubElement(mv, "ScalarVariable", attrs)
            ET.SubElement(sv, v.type, values)
        else:
            tag = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean"}[v.type]
            ET.SubElement(mv, tag, {**attrs, **values})
    ms = ET.SubElement(root, "ModelStructure")
    outputs = [(i, vr) for i, (vr, v) in enumerate(listed, start=1) if v.causality == "output"]
    if fmi == 2:
        outs = ET.SubElement(ms, "Outputs")
        for i, _ in outputs:
            ET.SubElement(outs, "Unknown", index=str(i))
        init = ET.SubElement(ms, "InitialUnknowns")
        for i, _ in outputs:
            ET.SubElement(init, "Unknown", index=str(i))
    else:
        for _, vr in outputs:
            ET.SubElement(ms, "Output", valueReference=str(vr))
        for _, vr in outputs:
            ET.SubElement(ms, "InitialUnknown", valueReference=str(vr))
    ET.indent(root)
    return b'<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="utf-8") + b"\n"


def build_description(model_identifier: str) -> bytes:
    """sources/buildDescription.xml (FMI 3): how to compile the sources."""
    root = ET.Element("fmiBuildDescription", fmiVersion="3.0")
    bc = ET.SubElement(root, "BuildConfiguration", modelIdentifier=model_identifier)
    sfs = ET.SubElement(bc, "SourceFileSet", language="C99")
    for name in C_SOURCES[3]:
        ET.SubElement(sfs, "SourceFile", name=name)
    ET.SubElement(bc, "Library", name="m", description="libm (sqrt, exp, pow, ceil, floor)")
    ET.indent(root)
    return b'<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="utf-8") + b"\n"


# ---- the FMU ---------------------------------------------------------------------------------
def model_identifier(valve_id: str) -> str:
    """A C identifier and file name for the valve: ``vb_`` + the id, other characters ``_``."""
    return "vb_" + re.sub(r"[^0-9A-Za-z_]", "_", valve_id)


def compile_binary(src: Path, fmi: int, target: Path, cc: list[str] | None = None) -> None:
    """Compile the FMU's sources in ``src`` into the shared library ``target``."""
    cc = cc or find_compiler()
    cmd = [
        *cc,
        *CFLAGS,
        f"-I{src}",
        *(str(src / f) for f in C_SOURCES[fmi]),
        "-o",
        str(target),
        "-lm",
        "-Wl,--no-undefined",
    ]
    log.info("compiling the FMU: %s", " ".join(cmd))
    try:
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    except OSError as e:
        raise ExportError(f"cannot run the C compiler {cc[0]}: {e}") from None
    if done.returncode != 0:
        raise ExportError(f"the C compiler {cc[0]} failed:\n{done.stderr.strip()}")
    if done.stderr.strip():
        log.warning("compiler warnings:\n%s", done.stderr.strip())


def _partial(output: Path) -> Path:
    return output.with_name(output.name + ".partial")


def check_output(output: str | Path) -> Path:
    """``output`` as the path of an FMU that can be written, checked before the build:
    it ends in ``.fmu``, is not a folder, and its folder exists (made if it can be) and
    takes a file; ExportError naming the path and why otherwise. Leaves nothing behind."""
    output = Path(output)
    if output.suffix != ".fmu":
        raise ExportError(f"-o {output}: an FMU file ends in .fmu")
    if output.is_dir():
        raise ExportError(f"-o {output}: is a folder; give the FMU file's path")
    try:
        output.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ExportError(
            f"-o {output}: its folder {output.parent} cannot be made: {e.strerror or e}"
        ) from None
    partial = _partial(output)
    try:
        with open(partial, "xb"):
            pass
    except FileExistsError:
        pass  # a previous export's leftover: replaced by this one
    except OSError as e:
        raise ExportError(f"-o {output}: cannot be written: {e.strerror or e}") from None
    partial.unlink(missing_ok=True)
    return output


def export_fmu(
    valve: ValveParams,
    output: str | Path,
    *,
    valve_id: str,
    signal: SignalRange,
    sensors: dict[str, Sensor],
    rig: RigHydraulics | None = None,
    fmi: int = 2,
    step_us: float = 100.0,
    supply_bar: float | None = None,
) -> FmuInfo:
    """Write the co-simulation FMU of ``valve`` to ``output``.

    ``signal``: the valve's command signal range (the input ``u``); ``sensors``: the rig's
    sensors (devices/rig.py names, e.g. :func:`devices.rig.default_sensors` — ``twin``
    does not import ``devices``, so the caller passes them) behind the ``*_signal``
    outputs; ``rig``: the rig's hydraulics (parameters of the FMU);
    ``step_us``: the fixed internal step [µs]; ``supply_bar``: the start value of the
    supply pressure (default the valve's rated pressure drop).
    """
    if fmi not in (2, 3):
        raise ExportError(f"--fmi {fmi}: FMI 2 or 3")
    if not 1.0 <= step_us <= 10000.0:  # NaN fails too
        raise ExportError(f"--step-us {step_us:g}: must be within 1 .. 10000")
    output = check_output(output)
    _check_platform()
    cc = find_compiler()
    chosen = fmu_sensors(sensors)
    rig = rig or RigHydraulics()
    vs = variables(
        valve,
        rig,
        signal,
        chosen,
        step_us,
        valve.rated_dp_bar if supply_bar is None else supply_bar,
    )
    ident = model_identifier(valve_id)
    sources = {name: (SRC / name).read_bytes() for name in (*C_SOURCES[fmi], *HEADERS)}
    fmi_dir = SRC / f"fmi{fmi}"
    for name in FMI_HEADERS[fmi]:
        sources[name] = (fmi_dir / name).read_bytes()
    # the GUID: a UUID of everything that makes this FMU what it is
    digest = hashlib.sha256()
    digest.update(config_header(vs, valve, signal, chosen, "", valve_id).encode())
    digest.update(model_description(fmi, vs, "", ident, valve_id, step_us))
    for name in sorted(sources):
        digest.update(name.encode() + sources[name])
    guid = "{" + str(uuid.UUID(bytes=digest.digest()[:16], version=5)) + "}"
    sources["fmu_config.h"] = config_header(vs, valve, signal, chosen, guid, valve_id).encode()
    members = {"modelDescription.xml": model_description(fmi, vs, guid, ident, valve_id, step_us)}
    for name in sorted(sources):
        members[f"sources/{name}"] = sources[name]
    if fmi == 3:
        members["sources/buildDescription.xml"] = build_description(ident)
    with tempfile.TemporaryDirectory(prefix="valvebench-fmu-") as tmp:
        src = Path(tmp)
        for name, data in sources.items():
            (src / name).write_bytes(data)
        lib = src / f"{ident}.so"
        compile_binary(src, fmi, lib, cc)
        members[f"{BINARY_DIR[fmi]}/{ident}.so"] = lib.read_bytes()
    partial = _partial(output)
    try:
        with zipfile.ZipFile(partial, "w", zipfile.ZIP_DEFLATED) as zf:
            for name, data in members.items():
                info = zipfile.ZipInfo(name, ZIP_TIME)
                info.compress_type = zipfile.ZIP_DEFLATED
                info.external_attr = 0o644 << 16
                zf.writestr(info, data)
        partial.replace(output)
    except OSError as e:
        raise ExportError(f"-o {output}: cannot be written: {e.strerror or e}") from None
    finally:
        partial.unlink(missing_ok=True)  # never left behind (gone already once replaced)
    log.info("FMU %s (FMI %d.0, %s): %d variables", output, fmi, guid, len(vs))
    return FmuInfo(str(output), f"{fmi}.0", valve_id, guid)


def export_valve(
    valve: str | Path,
    output: str | Path,
    *,
    sensors: dict[str, Sensor],
    overrides: dict[str, Any] | None = None,
    rig: RigHydraulics | None = None,
    fmi: int = 2,
    step_us: float = 100.0,
) -> FmuInfo:
    """:func:`export_fmu` for a catalogue id or valve file (fitted files included), with
    §5 ``overrides``; an invalid valve raises SpecError naming file, line and key."""
    from ..catalogue import from_catalogue
    from ..valvefile import load_valve

    vf = load_valve(valve)
    params = from_catalogue(vf)
    if overrides:
        params = params.replace(**overrides)
    return export_fmu(
        params,
        output,
        valve_id=vf.id,
        signal=SignalRange.from_dict(vf.signal),
        sensors=sensors,
        rig=rig,
        fmi=fmi,
        step_us=step_us,
    )
