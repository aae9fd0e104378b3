"""``bench twin export`` and ``bench twin verify --fmu``: the twin as an FMI co-simulation
FMU (docs/fmu.md)."""

from __future__ import annotations

import argparse
import time
import zipfile
from pathlib import Path
from typing import Any

from rich.table import Table

from .common import (
    EXIT_FAILED,
    EXIT_OK,
    UsageError,
    add_json,
    add_twin_set,
    emit_json,
    load_twin_params,
    out,
    parse_sets,
    styled,
)


def _check_step(step_us: float) -> None:
    if not 1 <= step_us <= 10000:  # NaN fails too
        raise UsageError(f"--step-us {step_us:g}: must be within 1 .. 10000")


def rig_file(path: str) -> tuple[dict[str, Any], Any]:
    """(sensors, hydraulics) of a rig file (docs/nidaq.md): the FMU's signal outputs emit
    what that bench's transducers emit."""
    from devices.rigfile import load_rig

    profile = load_rig(path).profile()  # SpecError (file, line, key) → exit 2
    return dict(profile.sensors), profile.hydraulics


def cmd_twin_export(args: argparse.Namespace) -> int:
    """The twin of VALVE as an FMU (C sources and a linux64 binary)."""
    from devices.rig import default_sensors
    from twin.fmu import ExportError, export_valve

    _check_step(args.step_us)
    overrides = parse_sets(args.twin_set)
    sensors, hydraulics = rig_file(args.rig) if args.rig else (default_sensors(), None)
    try:
        info = export_valve(
            args.valve,
            args.output,
            overrides=overrides,
            sensors=sensors,
            rig=hydraulics,
            fmi=args.fmi,
            step_us=args.step_us,
        )
    except ExportError as e:
        raise UsageError(str(e)) from None
    if args.json:
        emit_json(info.as_dict())
        return EXIT_OK
    out.print(
        f"FMU {info.fmu}: FMI {info.fmi} co-simulation, twin of {info.valve}, "
        f"{args.step_us:g} µs step; C sources and a {'/'.join(info.platforms)} binary; "
        f"GUID {info.guid}",
        soft_wrap=True,
    )
    return EXIT_OK


def cmd_twin_verify_fmu(args: argparse.Namespace) -> int:
    """``bench twin verify VALVE --fmu FILE``: the FMU under FMPy on every verify
    scenario against the reference and the numba twin; exit 1 if it misses a limit."""
    from core.signals import SignalRange
    from twin.valvefile import load_valve

    _check_step(args.step_us)
    path = Path(args.fmu)
    if not path.is_file():
        raise UsageError(f"--fmu {path}: no such file")
    try:
        from fmpy.fmi1 import FMICallException

        from twin.fmu.check import verify_fmu
    except ImportError as e:
        raise UsageError(f"--fmu needs FMPy (pip install 'fmpy==0.3.32'): {e}") from None
    params = load_twin_params(args.valve, args.twin_set)
    signal = SignalRange.from_dict(load_valve(args.valve).signal)
    t0 = time.monotonic()
    try:
        result = {"valve": args.valve, **verify_fmu(params, path, signal, args.step_us * 1e-6)}
    except (OSError, ValueError, KeyError, zipfile.BadZipFile, FMICallException) as e:
        # not an FMU, or not one of the twin (its variables), or one that refuses to run
        raise UsageError(f"--fmu {path}: cannot run it: {e}") from None
    result["wall_s"] = time.monotonic() - t0
    if args.json:
        emit_json(result)
        return EXIT_OK if result["passed"] else EXIT_FAILED
    t = Table(title=f"FMU {path.name} ({args.step_us:g} µs) — {args.valve}, max error % FS")
    for c in ("scenario", "circuit", "FMU vs reference", "FMU vs numba", "numba vs reference"):
        t.add_column(c, justify="left" if c in ("scenario", "circuit") else "right")
    for s in result["scenarios"]:
        t.add_row(
            s["name"],
            s["circuit"],
            f"{s['fmu_max_error_pct_fs']:.4f} ({s['fmu_worst_channel']})",
            f"{s['fmu_vs_python_max_error_pct_fs']:.2e}",
            f"{s['max_error_pct_fs']:.4f}",
        )
    out.print(t)
    for p in result["validation"]:
        out.print(styled("[red]FMPy validation:[/] ", p), soft_wrap=True)
    limits = result["limits_pct_fs"]
    verdict = styled("[green]passed[/]" if result["passed"] else "[red]failed[/]")
    out.print(
        verdict,
        f": worst {result['worst_fmu_error_pct_fs']:.4f} % FS against the reference "
        f"(limit {limits['reference']:g}), {result['worst_fmu_vs_python_pct_fs']:.2e} % FS "
        f"against the numba twin (limit {limits['python']:g}); "
        f"FMPy validation {'clean' if not result['validation'] else 'failed'} "
        f"({result['wall_s']:.1f} s)",
    )
    return EXIT_OK if result["passed"] else EXIT_FAILED


def register_export(tsub: Any) -> None:
    """Add ``export`` to the ``bench twin`` subcommands."""
    ex = tsub.add_parser("export", help="the twin as an FMI co-simulation FMU (HiL targets)")
    ex.add_argument("valve", help="catalogue id or valve file (fitted valve files included)")
    add_twin_set(ex)
    ex.add_argument("--rig", metavar="FILE", help="a rig file: its sensors and hydraulics")
    ex.add_argument("--fmi", type=int, choices=(2, 3), default=2, help="FMI version (default 2)")
    ex.add_argument(
        "--step-us", type=float, default=100.0, help="the twin's fixed step [µs] (default 100)"
    )
    ex.add_argument("-o", "--output", required=True, metavar="FILE.fmu", help="the FMU to write")
    add_json(ex)
    ex.set_defaults(func=cmd_twin_export)
