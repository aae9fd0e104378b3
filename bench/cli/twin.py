"""``bench twin verify | characterize | serve`` and ``bench valves``: the digital twin."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from rich.table import Table
from rich.text import Text

from devices.registry import KINDS

from .common import (
    EXIT_OK,
    UsageError,
    add_db,
    add_json,
    add_out,
    add_twin_set,
    emit_json,
    err,
    load_twin_params,
    out,
    prepare_kernel,
    prepare_twin,
    styled,
)


def cmd_valves(args: argparse.Namespace) -> int:
    """Every catalogue file that loads, and each one that does not with its problems."""
    from core.yamlspec import SpecError
    from twin.valvefile import list_valves, load_valve

    rows, bad = [], []
    for p in list_valves():
        try:
            vf = load_valve(p)
        except SpecError as e:
            bad.append({"file": str(p), "problems": [str(x) for x in e.problems]})
            continue
        rows.append(
            {
                "id": vf.id,
                "manufacturer": vf.manufacturer,
                "model": vf.model,
                "kind": vf.kind,
                "rated_flow_lpm": vf.rated_flow_lpm,
                "rated_dp_bar": vf.figures["rated_dp_bar"],
                "assumed": sorted(vf.assumed_keys),
                "source": vf.source,
            }
        )
    if args.json:
        emit_json({"valves": rows, "invalid": bad})
        return EXIT_OK
    from ..tables import Col, fitted

    table = []
    for r in rows:
        flow = f"{r['rated_flow_lpm']:g} l/min @ {r['rated_dp_bar']:g} bar"
        if "rated_flow_lpm" in r["assumed"]:
            flow += " (assumed)"
        table.append([r["id"], f"{r['manufacturer']} {r['model']}", r["kind"], flow, r["source"]])
    columns: list[Col | str] = ["id", Col("model", wrap=True), "kind"]
    columns += [Col("rated flow", wrap=True), Col("source", wrap=True)]
    out.print(fitted(columns, table, "Catalogue valves"), crop=False)
    for b in bad:
        for problem in b["problems"]:
            err.print(styled("[bold red]invalid valve file:[/] ", problem), soft_wrap=True)
    return EXIT_OK


def cmd_twin_verify(args: argparse.Namespace) -> int:
    from twin.verify import verify

    if args.fmu:  # the exported FMU under FMPy instead (bench/cli/fmu.py)
        from .fmu import cmd_twin_verify_fmu

        return cmd_twin_verify_fmu(args)
    if not 1 <= args.step_us <= 10000:  # NaN fails too
        raise UsageError(f"--step-us {args.step_us:g}: must be within 1 .. 10000")
    params = load_twin_params(args.valve, args.twin_set)
    t0 = time.monotonic()
    result = {"valve": args.valve, **verify(params, step_s=args.step_us * 1e-6)}
    result["wall_s"] = time.monotonic() - t0
    if args.json:
        emit_json(result)
        return EXIT_OK
    t = Table(title=f"Fixed-step ({args.step_us:g} µs) vs variable-step reference — {args.valve}")
    for c in ("scenario", "circuit", "max error % FS", "RMS error % FS", "worst channel"):
        t.add_column(c, justify="right" if "%" in c else "left")
    for s in result["scenarios"]:
        t.add_row(
            s["name"],
            s["circuit"],
            f"{s['max_error_pct_fs']:.4f}",
            f"{s['rms_error_pct_fs']:.4f}",
            s["worst_channel"],
        )
    out.print(t)
    out.print(
        f"real-time factor of the fixed-step solver: {result['realtime_factor']:.0f}× "
        f"(verified in {result['wall_s']:.1f} s)"
    )
    return EXIT_OK


def cmd_twin_characterize(args: argparse.Namespace) -> int:
    from twin.valvefile import load_valve

    from ..characterize import characterize, worst_error_pct

    vf = load_valve(args.valve)
    params = load_twin_params(args.valve, args.twin_set)
    from ..record import runs_dir

    plot_dir = None if args.no_plots else Path(args.plots or runs_dir(args.out) / "characterize")
    result = characterize(vf, params, plot_dir)
    if args.json:
        emit_json(result)
        return EXIT_OK
    from ..tables import Col, fitted

    rows: list[list[str | Text]] = []
    for r in result["rows"]:
        twin = "not reached" if r["twin"] is None else f"{r['twin']:.4g}"
        e = r["error_pct"]
        text = Text("—") if e is None else Text(f"{e:+.2f}", "green" if abs(e) <= 5 else "red")
        rows.append([r["quantity"], f"{r['amplitude_pct']:g}", f"{r['catalogue']:g}", twin, text])
    names = ("quantity", "amplitude %", "catalogue", "twin", "error %")
    cols = [Col(c, justify="left" if c == "quantity" else "right") for c in names]
    title = f"Catalogue vs twin — {vf.manufacturer} {vf.model}"
    out.print(fitted(cols, rows, title), crop=False)
    for p in result["plots"]:
        out.print(f"plot: {p}", soft_wrap=True)
    out.print(f"worst error: {worst_error_pct(result):.2f} %")
    return EXIT_OK


def cmd_twin_serve(args: argparse.Namespace) -> int:
    """The HiL server in the foreground, or under the twin console with ``--ui``."""
    from devices.registry import server
    from twin.valvefile import load_valve

    if not 0 <= args.port <= 65535:
        raise UsageError(f"--port {args.port}: must be within 0 .. 65535")
    served = server(args.protocol).server
    assert served is not None  # --protocol takes the kinds with a server only
    if served.protocol != "canopen":
        given = [
            flag
            for flag, value in (
                ("--node-id", args.node_id),
                ("--fault", args.fault),
                ("--eds", args.eds),
                ("--daq-port", args.daq_port),
                ("--serial-number", args.serial_number != 1 or None),
            )
            if value
        ]
        if given:
            raise UsageError(f"{', '.join(given)}: for --protocol canopen only")
    else:
        from .canopen_serve import check_args

        check_args(args)
    if args.cpu is not None and args.cpu < 0:
        raise UsageError(f"--cpu {args.cpu}: a CPU number is 0 or more")
    if args.latency_test and args.seconds is not None and not 0 < args.seconds <= 600:
        raise UsageError(f"--seconds {args.seconds:g}: the self-test takes 0 < S <= 600 per rate")
    vf = load_valve(args.valve)
    params = load_twin_params(args.valve, args.twin_set)
    prepare_twin(err)
    from twin.ckernel import KernelError

    try:
        prepare_kernel(err)
    except (ValueError, KernelError) as e:  # $VALVEBENCH_KERNEL: no such kernel, or none
        raise UsageError(str(e)) from None
    from devices.hil.latency import apply_realtime

    settings, refused = apply_realtime(
        priority=args.realtime_priority, lock_memory=args.lock_memory, cpu=args.cpu
    )
    for message in refused:
        err.print(styled("[yellow]not permitted:[/] ", message), soft_wrap=True)
    if args.latency_test:
        return _latency_test(args, vf, params, settings, refused)
    return served.serve_function()(args, vf, params)


def _latency_test(
    args: argparse.Namespace, vf: Any, params: Any, settings: dict, refused: list[str]
) -> int:
    """``--latency-test``: the sample loop at 1 kHz and 20 kHz, no client, and its figures."""
    from core.signals import SignalRange
    from devices.hil.latency import latency_test
    from devices.hil.process import realtime_process

    seconds = 3.0 if args.seconds is None else args.seconds
    if not args.json:
        err.print(f"latency self-test of the sample loop: {seconds:g} s per rate …")
    with realtime_process():
        doc = latency_test(params, SignalRange.from_dict(vf.signal), seconds=seconds)
    doc = {"valve": vf.id, "realtime": settings, "not_permitted": refused, **doc}
    if args.json:
        emit_json(doc)
        return EXIT_OK
    t = Table(
        title=f"Sample-loop latency, no client — {vf.id}, {seconds:g} s per rate, "
        f"{doc['kernel']} kernel"
    )
    for c in ("rate", "samples", "p50 ms", "p99 ms", "p99.9 ms", "max ms", "within"):
        t.add_column(c, justify="right")
    for c in ("wakes", "wake p99 ms", "overruns"):
        t.add_column(c, justify="right")
    for r in doc["rates"]:
        late, wake = r["sample_lateness_ms"], r["lateness_ms"]
        t.add_row(
            f"{r['rate_hz'] / 1000:g} kHz",
            str(r["samples"]),
            *(f"{late[k]:.3f}" for k in ("p50", "p99", "p999", "max")),
            f"{100 * r['within_period']:.3f} %",
            str(r["wakes"]),
            f"{wake['p99']:.3f}",
            str(r["overruns"]),
        )
    out.print(t)
    out.print(
        "lateness: how late each sample became readable after it was due by the "
        "acquisition's clock; within: share of samples readable within one period of the "
        "loop (1 ms, one sample at 1 kHz); wakes: the loop's (every 1 ms), overruns: wakes "
        "later than one period"
    )
    return EXIT_OK


def serve_socketcand(args: argparse.Namespace, vf: Any, params: Any) -> int:
    """``--protocol socketcand``: the twin as the rig's CAN DAQ over socketcand."""
    from core.signals import SignalRange
    from devices.hil.can_server import HilServer
    from devices.hil.process import realtime_process

    try:
        hil = HilServer(
            params,
            SignalRange.from_dict(vf.signal),
            host=args.host,
            port=args.port,
            allow_remote=args.allow_remote,
            identity={"valve_id": vf.id},
        )
    except ValueError as e:  # a non-loopback address without --allow-remote
        raise UsageError(str(e)) from None
    from .serving import StopSignals, write_stats

    ended_by = "seconds"
    with realtime_process(), StopSignals() as signals:
        try:
            port = hil.start()
        except OSError as e:
            raise UsageError(str(e)) from None
        where = {"listening": True, "valve": vf.id, "host": args.host, "port": port}
        if args.json:
            sys.stdout.write(json.dumps({**where, "channel": "can0"}) + "\n")
            sys.stdout.flush()
        else:
            err.print(
                f"twin of {vf.id} serving the rig's CAN protocol (socketcand) on "
                f"{args.host}:{port}, channel can0 — "
                f"{'ctrl+q' if args.ui else 'Ctrl-C'} to stop",
                soft_wrap=True,
            )
        try:
            ended_by = signals.serve(
                args.ui,
                hil.daq,
                hil.server,
                f"twin console — {vf.id} on {args.host}:{port}",
                args.seconds,
            )
        finally:
            try:
                hil.close()  # tasks stopped, outputs safe, sockets closed
            finally:
                write_stats(args.stats, ended_by, hil.stats())
    return EXIT_OK


def _protocol_name(name: str) -> str:
    """The server protocol of ``name`` (a protocol, or its kind's name or alias, any case);
    ``name`` as given when it names none, for argparse's ``invalid choice``."""
    from devices.registry import server

    try:
        served = server(name).server
    except ValueError:
        return name
    return served.protocol if served else name


def _records(args: argparse.Namespace, refs: list[str]) -> list[Any]:
    from .records import open_run

    return [open_run(args, ref) for ref in refs]


def cmd_twin_fit(args: argparse.Namespace) -> int:
    """The twin of the valve measured in the runs, as a valve file."""
    from ..fit import FitError, fit_runs, write_valve_file

    records = _records(args, args.runs)
    try:
        fit = fit_runs(records)
    except FitError as e:
        raise UsageError(str(e)) from None
    target = Path(args.output or f"{fit.valve_id}-{fit.serial or fit.runs[-1][-4:]}.yaml")
    if target.suffix not in (".yaml", ".yml"):
        raise UsageError(f"-o {target}: a valve file ends in .yaml")
    path = write_valve_file(fit, target)
    doc: dict[str, Any] = {
        "valve_file": str(path),
        "valve": fit.valve_id,
        "serial": fit.serial,
        "runs": fit.runs,
        "parameters": {k: v for k, v in fit.params.as_dict().items() if k != "flow_curve"},
        "uncertainty": fit.uncertainty,
        "from": fit.sources,
        "kept_from_catalogue": fit.kept,
        "correlations": fit.correlations,
        "residuals": fit.residuals,
        "wall_s": fit.wall_s,
    }
    if args.json:
        emit_json(doc)
        return EXIT_OK
    t = Table(title=f"The twin of {fit.valve_id} {fit.serial} from {len(fit.runs)} run(s)")
    for c in ("parameter", "value", "standard uncertainty", "from"):
        t.add_column(c, overflow="fold")
    for k, v in doc["parameters"].items():
        u = fit.uncertainty.get(k)
        t.add_row(
            k,
            f"{v:.5g}" if isinstance(v, float) else str(v),
            "—" if u is None else f"{u:.2g}",
            fit.sources.get(k) or Text("kept from the catalogue", "dim"),
        )
    out.print(t)
    if fit.correlations:
        out.print(
            "strongly correlated: "
            + ", ".join(f"{k} {v:+.2f}" for k, v in fit.correlations.items())
        )
    out.print(f"valve file: {path}  ({fit.wall_s:.1f} s)")
    return EXIT_OK


def cmd_twin_compare(args: argparse.Namespace) -> int:
    """A run beside the twin of a valve file."""
    from twin.valvefile import load_valve

    from ..compare import compare

    (record,) = _records(args, [args.run_ref])
    if not record.completed or not record.recipe_text:
        raise UsageError(
            f"{record.path} is not a completed run record (it ended {record.status.value})"
        )
    load_valve(args.valve)  # a clear error for a bad valve file, before anything runs
    doc = compare(record, Path(args.valve), args.out and Path(args.out))
    if args.json:
        emit_json(doc)
        return EXIT_OK
    t = Table(title=f"Run {doc['run_id']} and the twin of {args.valve}")
    for c in (
        "procedure",
        "characteristic",
        "measured",
        "twin",
        "difference",
        "accuracy",
        "source",
        "",
    ):
        t.add_column(c, overflow="fold")
    for r in doc["rows"]:

        def f(v: Any) -> str:
            return "—" if v is None else f"{v:.4g}"

        mark = (
            Text("")
            if r["within"] is None
            else (Text("✓", "green") if r["within"] else Text("✗", "red"))
        )
        t.add_row(
            r["procedure"],
            f"{r['title']} [{r['unit']}]",
            f(r["measured"]),
            f(r["twin"]),
            f(r["difference"]),
            f(r["accuracy"]),
            r.get("accuracy_source") or "",
            mark,
        )
    out.print(t)
    out.print(f"{doc['within']} of {doc['judged']} within their accuracy; page: {doc['page']}")
    return EXIT_OK


def register(sub: Any) -> None:
    v = sub.add_parser("valves", help="list the catalogue valves")
    add_json(v)
    v.set_defaults(func=cmd_valves)

    tw = sub.add_parser("twin", help="the digital twin: verify, characterize, serve")
    tsub = tw.add_subparsers(dest="twin_command", required=True)
    ver = tsub.add_parser("verify", help="fixed-step solver against the reference")
    ver.add_argument("valve")
    ver.add_argument(
        "--step-us", type=float, default=100.0, help="the fixed step [µs] (default 100)"
    )
    add_twin_set(ver)
    ver.add_argument("--fmu", metavar="FILE.fmu", help="verify this exported FMU (FMPy)")
    add_json(ver)
    ver.set_defaults(func=cmd_twin_verify)

    ch = tsub.add_parser("characterize", help="catalogue figures vs the twin's, side by side")
    ch.add_argument("valve")
    add_twin_set(ch)
    ch.add_argument(
        "--plots",
        metavar="DIR",
        help="folder for the Bode and step plots (SVG; default RUNS/characterize, RUNS the "
        "runs folder)",
    )
    add_out(ch)
    ch.add_argument("--no-plots", action="store_true", help="do not write the SVG plots")
    add_json(ch)
    ch.set_defaults(func=cmd_twin_characterize)

    ft = tsub.add_parser("fit", help="the twin of the valve measured in runs, as a valve file")
    ft.add_argument("runs", nargs="+", metavar="RUN", help="run ids (or their start) or folders")
    ft.add_argument(
        "-o", "--output", metavar="FILE", help="the valve file (default VALVE-SERIAL.yaml)"
    )
    ft.add_argument("--out", help="runs folder (default ./runs or $BENCH_RUNS)")
    add_db(ft)
    add_json(ft)
    ft.set_defaults(func=cmd_twin_fit)

    cp = tsub.add_parser("compare", help="a measured run beside the twin of a valve file")
    cp.add_argument("run_ref", metavar="RUN")
    cp.add_argument("--valve", required=True, metavar="FILE", help="a (fitted) valve file")
    cp.add_argument("--out", help="runs folder (default ./runs or $BENCH_RUNS)")
    add_db(cp)
    add_json(cp)
    cp.set_defaults(func=cmd_twin_compare)

    sv = tsub.add_parser(
        "serve", help="the twin as the rig's DAQ (socketcand or NI-DAQmx gRPC, real time)"
    )
    sv.add_argument("valve")
    sv.add_argument("--host", default="127.0.0.1", help="address to listen on (default loopback)")
    sv.add_argument("--port", type=int, default=29536, help="0: any free port (--json tells)")
    sv.add_argument(
        "--protocol",
        type=_protocol_name,
        choices=tuple(k.server.protocol for k in KINDS.values() if k.server),
        default="socketcand",
        help="the rig's CAN DAQ over socketcand (default), an NI-DAQmx device on NI's "
        "gRPC device API behind the rig file's channels (--rig), or a CiA 408 valve over "
        "CANopen (socketcand; with --rig the rig's DAQ too)",
    )
    sv.add_argument("--rig", metavar="FILE", help="the rig file (default $BENCH_RIG)")
    sv.add_argument(
        "--node-id", type=int, metavar="N", help="canopen: the node id, 1 … 127 (default 1)"
    )
    sv.add_argument(
        "--daq-port",
        type=int,
        metavar="N",
        help="canopen with --rig: the rig's DAQ server's port (default 0: any free one)",
    )
    sv.add_argument(
        "--eds", metavar="FILE", help="canopen: write the node's EDS here (default: a temp file)"
    )
    sv.add_argument(
        "--serial-number",
        type=int,
        default=1,
        metavar="N",
        help="canopen: the node's serial number, 0x1018:04 (default 1)",
    )
    sv.add_argument(
        "--fault",
        action="append",
        default=[],
        metavar="KIND[:CHANNEL]@S",
        help="canopen: a twin fault at S seconds of the twin's clock (e.g. spool_stuck@5); "
        "the node sends its emergency message; repeatable",
    )
    sv.add_argument(
        "--allow-remote", action="store_true", help="allow binding a non-loopback address"
    )
    add_twin_set(sv)
    sv.add_argument("--seconds", type=float, help="stop after this long (default: Ctrl-C)")
    sv.add_argument(
        "--stats",
        metavar="FILE",
        help="write the statistics at exit (however it ends: --seconds, SIGTERM, SIGINT)",
    )
    sv.add_argument(
        "--latency-test",
        action="store_true",
        help="no server: run the sample loop at 1 kHz and 20 kHz without a client for "
        "--seconds each (default 3) and print its lateness, overruns and on-time share",
    )
    sv.add_argument(
        "--realtime-priority",
        action="store_true",
        help="run under SCHED_FIFO (needs CAP_SYS_NICE or an rtprio limit; else a message)",
    )
    sv.add_argument(
        "--lock-memory",
        action="store_true",
        help="lock the process's memory (mlockall; needs CAP_IPC_LOCK or a memlock limit)",
    )
    sv.add_argument("--cpu", type=int, metavar="N", help="pin the process to CPU N")
    sv.add_argument(
        "--ui",
        action="store_true",
        help="the twin console: live states, loop health, parameter changes and fault injection",
    )
    add_json(sv)
    sv.set_defaults(func=cmd_twin_serve)

    from .fmu import register_export

    register_export(tsub)
