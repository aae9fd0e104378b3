"""``bench run`` and ``bench validate``: a recipe checked, then run."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from typing import Any

from rich.text import Text

from core.net import host_port_problem, is_loopback
from devices.registry import KINDS, kind

from .common import (
    EXIT_ABORTED,
    EXIT_OK,
    UsageError,
    add_bench,
    add_can_args,
    add_db,
    add_json,
    add_out,
    add_twin_set,
    can_options,
    db_url,
    emit_json,
    err,
    exit_code,
    out,
    parse_sets,
    prepare_twin,
)


def load(args: argparse.Namespace) -> Any:
    """The recipe, on the bench of ``--rig`` / ``$BENCH_RIG`` when one is given."""
    from devices.rigfile import rig_path

    from ..recipe import load_recipe
    from ..rigs import rig_for

    part = part_of(args)
    recipe_path = args.recipe or (part.recipe if part is not None else None)
    if recipe_path is None:
        raise UsageError(
            f"part {args.part!r} names no recipe in its entry: give one"
            if part is not None
            else f"bench {getattr(args, 'command', 'run')}: give a recipe (or --part CODE)"
        )
    recipe = load_recipe(
        recipe_path,
        part.valve_ref if part is not None else getattr(args, "valve", None),
        parse_sets(getattr(args, "twin_set", []) or []),
        entered=parse_sets(getattr(args, "entered", []) or [], "--entered")
        if getattr(args, "command", "run") == "run" or getattr(args, "entered", None)
        else None,
        conditions=parse_sets(getattr(args, "condition", []) or [], "--condition"),
    )
    if part is not None:
        from ..parts import apply_limits

        recipe = apply_limits(recipe, part)
    recipe, args.rig_file = rig_for(recipe, rig_path(getattr(args, "rig", None)))
    return recipe


def part_of(args: argparse.Namespace) -> Any:
    """The parts table's entry of ``--part CODE`` (None without it); UsageError for a
    code no entry matches or several do, and with ``--valve`` too."""
    code = getattr(args, "part", None)
    if not code:
        return None
    from ..parts import PartError, load_parts

    if getattr(args, "valve", None):
        raise UsageError("--part and --valve exclude each other: the part names the valve")
    try:
        return load_parts(getattr(args, "parts", None)).match(code)
    except PartError as e:
        raise UsageError(str(e)) from None


def run_meta(args: argparse.Namespace) -> dict[str, Any]:
    """What run.json records of the command line beyond the recipe: the part's code."""
    meta: dict[str, Any] = {}
    if getattr(args, "part", None):
        meta["part"] = args.part
    order, stage = getattr(args, "order", None), getattr(args, "stage", None)
    if bool(order) != bool(stage):
        raise UsageError("--order and --stage go together (--stage as-found|as-left)")
    if order:
        from ..orders import OrderError, check_order

        try:
            meta["order"] = check_order(order)
        except OrderError as e:
            raise UsageError(f"--order: {e}") from None
        meta["stage"] = stage
    return meta


def add_part(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--part",
        metavar="CODE",
        help="the valve's ordering code: its valve, recipe (when none is given) and limits "
        "from the parts table",
    )
    p.add_argument(
        "--parts",
        metavar="FILE",
        help="the parts table (default $BENCH_PARTS, else recipes/parts.yaml)",
    )


def device_options(args: argparse.Namespace) -> dict[str, Any]:
    """The CLI's device settings: CAN (python-can's), the rig file, ``--nidaq-grpc``."""
    part = part_of(args)
    return {
        **can_options(args),
        "rig": getattr(args, "rig_file", None),
        "nidaq_grpc": getattr(args, "nidaq_grpc", None),
        "part_identity": part.expected_identity() if part is not None else {},
    }


def cmd_validate(args: argparse.Namespace) -> int:
    from core.yamlspec import SpecError

    from ..budget import budget_problems, cost, device_problems, human_bytes, human_duration
    from ..sequencer import graph

    if args.graph and not args.recipe:
        out.print(graph())
        return EXIT_OK
    if not args.recipe and not args.part:
        raise UsageError("bench validate: give a recipe, --part CODE (or --graph alone)")
    recipe = load(args)
    plans = recipe.plans()
    device = kind(args.device)
    rig = device.rig_file(recipe.path, getattr(args, "rig_file", None))
    limits = None
    if device.wired and rig is not None and args.nidaq_grpc:
        from ..rigs import check_on_device

        limits = check_on_device(rig, args.nidaq_grpc)
    caps = device.capabilities_of(rig, limits)
    # seconds of block transfer per step (a DAQ that buffers and transfers after)
    transfer = [sum(caps.transfer_time_s(a) for a in p.actions) for p in plans]
    problems = device_problems(recipe, caps)
    problems += budget_problems(recipe, None, args.max_duration_s)
    wiring = None
    if device.wired and rig is not None and not problems:
        from ..rigs import nidaq_plan

        wiring = nidaq_plan(recipe, rig, limits)
    if problems:
        raise SpecError(problems)
    c = cost(recipe)
    if args.json:
        emit_json(
            {
                "valid": True,
                "recipe": recipe.name,
                "valve": recipe.valve.id,
                "device": device.name,
                "duration_s": c.duration_s,
                "record_bytes": c.record_bytes,
                **({} if wiring is None else {"rig": args.rig_file.name, "nidaq": wiring}),
                "steps": [
                    {
                        "procedure": p.procedure,
                        "duration_s": p.duration_s,
                        "actions": len(p.actions),
                        "record_bytes": sc.record_bytes,
                        "transfer_s": tr,
                        "params": p.params,
                    }
                    for p, sc, tr in zip(plans, c.steps, transfer, strict=True)
                ],
            }
        )
        return EXIT_OK
    from ..tables import Col, fitted

    columns = [
        Col("#", justify="right"),
        Col("procedure"),
        Col("circuit", wrap=True),
        Col("supply"),
        Col("acquisitions", justify="right"),
        Col("duration"),
        *([Col(device.transfer_column)] if device.transfer_column else []),
        Col("record"),
        Col("limits"),
    ]
    rows = []
    steps = zip(recipe.steps, plans, c.steps, transfer, strict=True)
    for i, (st, p, sc, tr) in enumerate(steps):
        circuits = sorted({str(a.circuit) for a in p.actions})
        rows.append(
            [
                str(i + 1),
                st.procedure,
                ", ".join(circuits),
                f"{st.supply_pressure_bar:g} bar",
                str(len(p.actions)),
                human_duration(p.duration_s),
                *([human_duration(tr) if tr else "streamed"] if device.transfer_column else []),
                human_bytes(sc.record_bytes),
                "\n".join(f"{k} {v}" for k, v in st.limits.items()),  # one limit a line
            ]
        )
    title = f"{recipe.name} — {recipe.valve.manufacturer} {recipe.valve.model}"
    out.print(fitted(columns, rows, title), crop=False)
    if wiring is not None:
        print_wiring(args.rig_file, wiring)
    blocks = f"; {human_duration(sum(transfer))} of CAN block transfer" if any(transfer) else ""
    out.print(
        f"total acquisition time: {human_duration(c.duration_s)} (plus configuring and "
        f"settling{blocks}); record about {human_bytes(c.record_bytes)}"
    )
    if args.graph:
        out.print(graph())
    out.print(Text("recipe is valid", "green"))
    return EXIT_OK


def cmd_run(args: argparse.Namespace) -> int:
    recipe = load(args)
    run_meta(args)  # a bad --order/--stage before the twin is built
    if not kind(args.device).real_rig:  # the embedded twin: its kernels compiled first
        prepare_twin(err if args.json else out)
    if kind(args.device).paced_here:  # its stream's thread keeps time in this process
        from devices.hil.process import realtime_process

        # the heap frozen before each timed stream, the GIL's switch interval left as it
        # is: at 0.5 ms the bench's own threads read a digital valve's t90 up to 1.2 ms
        # long (3 of 6 runs out of bound, none of 5 without)
        with realtime_process(switch_interval_s=None):
            return _run(args, recipe)
    return _run(args, recipe)


def _run(args: argparse.Namespace, recipe: Any) -> int:
    from ..console import ConsoleView, checks_table
    from ..record import runs_dir
    from ..runner import execute

    use_ui = args.ui if args.ui is not None else (sys.stdout.isatty() and not args.json)
    if use_ui:
        if args.json:
            raise UsageError("--ui and --json exclude each other")
        return run_with_ui(args, recipe)
    view = ConsoleView(err if args.json else out)
    db = db_url(args, runs_dir(args.out))
    result = execute(
        recipe,
        args.device,
        realtime=args.realtime,
        out=args.out,
        serial=args.serial or "",
        operator=args.operator or "",
        listeners=[view],
        handle_sigint=True,
        device_options=device_options(args),
        max_duration_s=args.max_duration_s,
        db=db,
        bench=args.bench or "",
        allow_expired_calibration=args.allow_expired_calibration,
        customer=args.customer or "",
        received=received_date(args.received),
        extra_meta=run_meta(args),
    )
    doc = result.as_dict()
    if args.json:
        emit_json(doc)
    elif result.failed_checks:
        out.print(checks_table(doc, failed_only=True), crop=False)
    return exit_code(result.status)


def received_date(text: str | None) -> str:
    """``--received`` as an ISO date (UsageError for one that is not a date)."""
    if not text:
        return ""
    import datetime

    try:
        return datetime.date.fromisoformat(text).isoformat()
    except ValueError:
        raise UsageError(f"--received {text!r}: not a date (YYYY-MM-DD)") from None


def device_label(args: argparse.Namespace) -> str:
    """The kind's name, or ``hil``: a CAN bus over the twin's HiL server's own protocol
    (socketcand) to this machine."""
    device = kind(args.device)
    if device.server is None:
        return device.name
    opts = can_options(args)
    host = str(opts["options"].get("host", ""))
    return (
        "hil" if opts["interface"] == device.server.protocol and is_loopback(host) else device.name
    )


def run_with_ui(args: argparse.Namespace, recipe: Any) -> int:
    from ..record import runs_dir
    from ..runner import starter
    from ..ui.app import RunApp

    parts = PartResolver(args)
    app = RunApp(
        starter(
            recipe,
            args.device,
            for_part=parts.recipe,
            identity_for_part=parts.identity,
            realtime=args.realtime,
            out=args.out,
            device_options=device_options(args),
            max_duration_s=args.max_duration_s,
            db=db_url(args, runs_dir(args.out)),
            bench=getattr(args, "bench", None) or "",
            allow_expired_calibration=getattr(args, "allow_expired_calibration", False),
            customer=getattr(args, "customer", None) or "",
            received=received_date(getattr(args, "received", None)),
            extra_meta=run_meta(args),
        ),
        title=recipe.name,
        valve=f"{recipe.valve.manufacturer} {recipe.valve.model}",
        serial=args.serial or "",
        operator=args.operator or "",
        device=device_label(args),
        confirm_pressure=kind(args.device).real_rig and not args.yes,
        order=getattr(args, "order", None) or "",
        stage=getattr(args, "stage", None) or "",
        part=getattr(args, "part", None) or "",
        resolve_part=parts.describe,
    )
    result = app.run() or app.result
    if result is None:
        err.print("no run: cancelled before the start")
        return EXIT_ABORTED
    out.print(f"{result.status.upper()} {result.reason}  record: {result.record_dir}")
    return exit_code(result.status)


class PartResolver:
    """For the start dialog, each part number resolved once, as ``--part CODE`` on the
    command line would be: :meth:`describe` (its entry, valve and recipe; ValueError with
    the parts table's words — the close matches of an unknown or ambiguous code),
    :meth:`recipe` (the command line's recipe, else the entry's; the entry's valve and
    limits) and :meth:`identity` (the CANopen identity the entry states, the device
    options' ``part_identity``)."""

    def __init__(self, args: argparse.Namespace) -> None:
        self.args = args
        self._cache: dict[str, tuple[Any, Any]] = {}

    def _resolve(self, code: str) -> tuple[Any, Any]:
        import copy

        from core.yamlspec import SpecError

        if code not in self._cache:
            given = copy.copy(self.args)
            given.part = code
            try:
                self._cache[code] = (load(given), part_of(given))
            except (UsageError, SpecError) as e:
                raise ValueError(str(e)) from None
        return self._cache[code]

    def recipe(self, code: str) -> Any:
        return self._resolve(code)[0]

    def identity(self, code: str) -> dict[str, Any]:
        """What ``device_options`` sets for ``--part CODE``: the part's expected identity."""
        return dict(self._resolve(code)[1].expected_identity())

    def describe(self, code: str) -> str:
        r, part = self._resolve(code)
        return f"{part.name or part.pattern}: valve {r.valve.id}, recipe {r.name}"


def part_resolver(args: argparse.Namespace) -> tuple[Callable[[str], str], Callable[[str], Any]]:
    """:class:`PartResolver`'s ``describe`` and ``recipe`` of ``args``."""
    parts = PartResolver(args)
    return parts.describe, parts.recipe


def _max_duration(p: argparse.ArgumentParser) -> None:
    from ..budget import DEFAULT_MAX_DURATION_S

    p.add_argument(
        "--max-duration-s",
        type=float,
        default=DEFAULT_MAX_DURATION_S,
        metavar="S",
        help=f"refuse a plan longer than this (default {DEFAULT_MAX_DURATION_S:g} s)",
    )


def print_wiring(rig: Any, steps: list[dict[str, Any]]) -> None:
    """The rig file's wiring and what each step samples on it (``--device nidaq``)."""
    from ..tables import Col, fitted

    out.print(f"wiring — {rig.name}:")
    out.print(str(rig.path), soft_wrap=True)
    wiring = [[str(v) for v in row.values()] for row in rig.wiring_table()]
    columns = ("channel", "physical", "kind", "signal", "scale", "terminal")
    out.print(fitted([Col(c, wrap=c == "scale") for c in columns], wiring), crop=False)
    rows = []
    for st in steps:
        ai = ", ".join(st["ai"]) + (f", {st['counter']}" if st["counter"] else "")
        rows.append(
            [
                st["procedure"],
                ", ".join(st["circuits"]),
                f"{st['max_rate_hz']:g} Hz",
                f"{len(st['sampled'])}: {ai}",
                ", ".join(st["ao"]),
            ]
        )
    names = ("procedure", "circuits", "rate", "AI channels", "outputs")
    cols = [Col(c, wrap=c in ("circuits", "AI channels", "outputs")) for c in names]
    out.print(fitted(cols, rows, f"acquisitions on {rig.device}"), crop=False)


def _kind_name(name: str) -> str:
    """The kind's own name for ``name`` or an alias (any case); ``name`` as given when it
    names none, for argparse's ``invalid choice`` to list the kinds."""
    try:
        return kind(name).name
    except ValueError:
        return name


def add_device(p: argparse.ArgumentParser, help: str | None = None) -> None:
    """``--device KIND``: a kind of :data:`devices.registry.KINDS` by name or alias."""
    kinds = "; ".join(
        f"{k.name}{' (' + ', '.join(k.aliases) + ')' if k.aliases else ''}: {k.summary}"
        for k in KINDS.values()
    )
    p.add_argument(
        "--device",
        type=_kind_name,
        choices=tuple(KINDS),
        default="twin",
        help=f"{help or 'the device the run drives (default twin)'} — {kinds}",
    )


def _host_port(text: str) -> str:
    """``--nidaq-grpc``'s HOST:PORT, checked as the command line is read (exit 2)."""
    bad = host_port_problem(text)
    if bad:
        raise argparse.ArgumentTypeError(bad)
    return text


def _rig_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--rig", metavar="FILE", help="the bench's rig file (default $BENCH_RIG)")
    p.add_argument(
        "--nidaq-grpc",
        metavar="HOST:PORT",
        type=_host_port,
        help="--device nidaq through NI's gRPC device API (NI's server, or the twin)",
    )


def _entries(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--entered",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a value the operator measured, for a step that asks for it "
        "(e.g. coil_resistance_ohm=205.3); repeatable",
    )
    p.add_argument(
        "--condition",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a test condition for the certificate (fluid, viscosity_mm2_s, oil_temp_c, "
        "cleanliness, notes); repeatable",
    )


def register(sub: Any) -> None:
    r = sub.add_parser("run", help="run a recipe")
    _entries(r)
    r.add_argument("recipe", nargs="?", help="the recipe (optional with --part: the part's)")
    add_device(r)
    r.add_argument("--valve", help="catalogue id or valve file (overrides the recipe's)")
    add_part(r)
    r.add_argument("--order", metavar="ORDER", help="the repair order this run belongs to")
    r.add_argument(
        "--stage", choices=("as-found", "as-left"), help="the order's stage (with --order)"
    )
    add_twin_set(r)
    r.add_argument("--realtime", action="store_true", help="pace the twin to the wall clock")
    add_out(r)
    r.add_argument("--serial", help="the valve's serial number, recorded with the run")
    r.add_argument("--operator", help="who runs the test, recorded with the run")
    add_db(r)
    add_bench(r, recorded=True)
    add_json(r)
    _max_duration(r)
    ui = r.add_mutually_exclusive_group()
    ui.add_argument(
        "--ui",
        action="store_true",
        default=None,
        help="operator terminal UI (default when stdout is a terminal)",
    )
    ui.add_argument(
        "--no-ui",
        dest="ui",
        action="store_false",
        help="plain progress lines instead of the terminal UI (default in a pipe)",
    )
    r.add_argument("--yes", action="store_true", help="skip operator confirmations (twin)")
    r.add_argument("--customer", metavar="NAME", help="the customer, for the certificate")
    r.add_argument(
        "--received",
        metavar="YYYY-MM-DD",
        help="the date the valve was received, for the certificate",
    )
    r.add_argument(
        "--allow-expired-calibration",
        action="store_true",
        help="run although a transducer's calibration is past its due date (the "
        "certificate states it); without it such a run is refused before anything moves",
    )
    add_can_args(r)
    _rig_args(r)
    r.set_defaults(func=cmd_run)

    va = sub.add_parser("validate", help="check a recipe and print its plan")
    _entries(va)
    va.add_argument("recipe", nargs="?")
    va.add_argument("--valve", help="catalogue id or valve file (overrides the recipe's)")
    add_part(va)
    add_twin_set(va)
    add_device(
        va,
        "check sample rates against this device (can: the CAN DAQ's limits; nidaq: "
        "the rig file's wiring, and the device's with --nidaq-grpc)",
    )
    _rig_args(va)
    _max_duration(va)
    va.add_argument("--graph", action="store_true", help="print the sequencer's states")
    add_json(va)
    va.set_defaults(func=cmd_validate)
