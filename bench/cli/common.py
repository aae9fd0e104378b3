"""What every command shares: the consoles, exit codes, errors, strict JSON output, and
the ``KEY=VALUE`` and CAN options. Library code logs; the CLI prints."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, NoReturn

from rich.console import Console
from rich.text import Text

if TYPE_CHECKING:
    from core.yamlspec import Problem

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_ABORTED = 0, 1, 2, 3  # docs/architecture.md §8
#: the results database server could not be reached: nothing wrong with the input, retry
EXIT_UNREACHABLE = 4

#: text is printed as written: no markup, no emoji codes (a path ``recipes/[red]x.yaml``, a
#: ``file:100:`` or a ``[nan, 20]`` in a message stays what it is); intended styling is a
#: :class:`~rich.text.Text` (:func:`styled`)
out = Console(highlight=False, markup=False, emoji=False)
err = Console(stderr=True, highlight=False, markup=False, emoji=False)


def styled(markup: str, *text: object) -> Text:
    """``markup`` (our own, e.g. ``[bold red]error:[/]``) then ``text`` literally."""
    return Text.from_markup(markup, emoji=False).append(" ".join(str(t) for t in text))


class UsageError(Exception):
    """Bad usage: printed as one line (or the JSON error object), exit 2."""


class Parser(argparse.ArgumentParser):
    """argparse that raises UsageError instead of printing and exiting, so that bad
    usage gets the same one-line (or JSON) answer as every other error."""

    def error(self, message: str) -> NoReturn:
        raise UsageError(f"{self.prog}: {message}")


def emit_json(doc: Any) -> None:
    """One strict JSON document on stdout (no NaN, no Infinity)."""
    from ..record.format import strict

    sys.stdout.write(json.dumps(strict(doc), indent=1, allow_nan=False, default=str) + "\n")
    sys.stdout.flush()


def error_doc(status: str, code: int, reason: str, problems: Sequence[Problem] = ()) -> dict:
    """The JSON object of an outcome that is not a result (the CLI contract)."""
    return {
        "status": status,
        "exit_code": code,
        "reason": reason,
        "problems": [
            {"file": p.file, "line": p.line, "key": p.key, "message": p.message} for p in problems
        ],
    }


def fail(args: Any, status: str, code: int, reason: str, problems: Sequence[Problem] = ()) -> int:
    """Report an error: the JSON error object with ``--json``, else one line on stderr
    (or one line per problem)."""
    if getattr(args, "json", False):
        emit_json(error_doc(status, code, reason, problems))
    elif problems:
        for p in problems:
            err.print(styled("[bold red]error:[/] ", p), soft_wrap=True)
    else:
        err.print(styled("[bold red]error:[/] ", reason), soft_wrap=True)
    return code


def parse_sets(items: Sequence[str], option: str = "--twin-set") -> dict[str, Any]:
    """``KEY=VALUE`` pairs; values are read as YAML (numbers, mappings, lists), with the
    same protections as files."""
    from core.yamlspec import SpecError, parse_value

    values: dict[str, Any] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not key.strip():
            raise UsageError(f"{option} {item!r}: expected KEY=VALUE")
        try:
            values[key.strip()] = parse_value(raw, f"{option} {key.strip()}")
        except SpecError as e:
            raise UsageError(f"{option} {item!r}: {e.problems[0].message}") from None
    return values


def add_json(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--json", action="store_true", help="one JSON document on stdout, errors included"
    )


def add_twin_set(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--twin-set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a twin parameter (e.g. hysteresis_pct=0.8); repeatable",
    )


def add_out(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", help="runs folder (default ./runs or $BENCH_RUNS)")


def add_db(p: argparse.ArgumentParser) -> None:
    """``--db URL``: the results database (docs/architecture.md §14)."""
    p.add_argument(
        "--db",
        metavar="URL",
        help="results database: sqlite:///PATH (default: the runs folder's index.sqlite) "
        "or postgresql://USER@HOST[:PORT]/DB (the password from ~/.pgpass or $PGPASSWORD); "
        "default $VALVEBENCH_DB",
    )


def add_bench(p: argparse.ArgumentParser, recorded: bool = False) -> None:
    """``--bench NAME``: the bench a run is recorded on (``recorded``), else a filter."""
    p.add_argument(
        "--bench",
        metavar="NAME",
        help="the name of this bench, recorded with the run (default: the host name)"
        if recorded
        else "only runs of this bench",
    )


def db_url(args: argparse.Namespace | None, root: Any) -> Any:
    """The :class:`~bench.record.db.DbUrl` of ``--db`` / ``$VALVEBENCH_DB`` / the runs
    folder's index; UsageError (address masked) if it is not a database's."""
    from ..record.db import UrlError, resolve

    try:
        return resolve(getattr(args, "db", None), root)
    except UrlError as e:
        raise UsageError(str(e)) from None


def _key_values(option: str, kind: type = str) -> Any:
    """An argparse ``type`` for one ``KEY=VALUE`` word whose value is of ``kind``."""

    def parse(word: str) -> tuple[str, Any]:
        key, sep, raw = word.partition("=")
        if not sep or not key.strip():
            raise argparse.ArgumentTypeError(f"{option} {word!r}: expected KEY=VALUE")
        try:
            return key.strip(), kind(raw)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{option} {word!r}: {raw!r} is not {'an integer' if kind is int else kind}"
            ) from None

    return parse


def add_can_args(p: argparse.ArgumentParser) -> None:
    """The CAN bus of ``--device can``: python-can's bus arguments under the prefix
    ``can`` (as ``can.cli.add_bus_arguments`` names them, without importing python-can
    at start: ``--can-interface``, ``--can-channel``, ``--can-bitrate``, ``--can-fd``,
    ``--can-data-bitrate``, ``--can-timing``, ``--can-bus-kwargs``), our repeatable
    ``--can-option KEY=VALUE`` (YAML values), and ``--can-trace``. Unset, python-can's
    own configuration applies (its config file, ``$CAN_INTERFACE``, ``$CAN_CHANNEL``)."""
    g = p.add_argument_group(
        "CAN bus (python-can; unset: its config file, $CAN_INTERFACE, $CAN_CHANNEL)"
    )
    g.add_argument(
        "--can-interface",
        metavar="NAME",
        default=argparse.SUPPRESS,
        help="python-can interface: socketcan, socketcand, pcan, kvaser, vector, slcan, "
        "virtual, … (the HiL server: socketcand)",
    )
    g.add_argument(
        "--can-channel",
        metavar="CHANNEL",
        default=argparse.SUPPRESS,
        help="the interface's channel, e.g. can0 (socketcand, socketcan) or PCAN_USBBUS1",
    )
    g.add_argument(
        "--can-bitrate", type=int, metavar="BIT/S", default=argparse.SUPPRESS,
        help="nominal bit rate, e.g. 1000000",
    )  # fmt: skip
    g.add_argument(
        "--can-fd", action="store_true", default=argparse.SUPPRESS, help="use CAN FD frames"
    )
    g.add_argument(
        "--can-data-bitrate", type=int, metavar="BIT/S", default=argparse.SUPPRESS,
        help="CAN FD data-phase bit rate",
    )  # fmt: skip
    g.add_argument(
        "--can-timing",
        nargs="+",
        type=_key_values("--can-timing", int),
        metavar="KEY=INT",
        default=argparse.SUPPRESS,
        help="bit timing instead of a bit rate, as python-can's BitTiming (f_clock, brp, "
        "tseg1, tseg2, sjw, nof_samples) or BitTimingFd (nom_*, data_*) take it",
    )
    g.add_argument(
        "--can-bus-kwargs",
        nargs="+",
        type=_key_values("--can-bus-kwargs"),
        metavar="KEY=VALUE",
        default=argparse.SUPPRESS,
        help="further can.Bus keywords, as strings (e.g. receive_own_messages=True)",
    )
    g.add_argument(
        "--can-option",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a python-can bus option with a YAML value, e.g. host=127.0.0.1 port=29536; "
        "repeatable",
    )
    g.add_argument(
        "--can-trace",
        choices=("blf", "asc", "none"),
        help="record the bus traffic in the run folder as bus.blf (default) or bus.asc",
    )


#: python-can's bus arguments that become can.Bus keywords as they are
_CAN_BUS_KEYS = ("bitrate", "fd", "data_bitrate")


def _bit_timing(values: dict[str, Any]) -> Any:
    """python-can's ``BitTiming`` (classic CAN) or ``BitTimingFd`` (``nom_*``/``data_*``
    keys) of ``--can-timing``; UsageError naming what python-can rejects."""
    import can

    try:
        if any(k.startswith(("nom_", "data_")) for k in values):
            return can.BitTimingFd(**values)
        return can.BitTiming(**values)
    except (TypeError, ValueError) as e:
        raise UsageError(f"--can-timing: {e}") from None


def can_options(args: argparse.Namespace) -> dict[str, Any]:
    """The CAN settings of the command line: interface, channel, the bus ``options``
    (python-can's ``--can-bitrate``/``--can-fd``/… and ``--can-bus-kwargs``, then
    ``--can-option``), and ``trace``."""
    options = {
        key: getattr(args, f"can_{key}") for key in _CAN_BUS_KEYS if hasattr(args, f"can_{key}")
    }
    if getattr(args, "can_timing", None):
        options["timing"] = _bit_timing(dict(args.can_timing))
    if getattr(args, "can_bus_kwargs", None):
        from can.util import cast_from_string  # python-can's own reading of these values

        options.update({k: cast_from_string(v) for k, v in args.can_bus_kwargs})
    options.update(parse_sets(getattr(args, "can_option", []) or [], "--can-option"))
    interface = getattr(args, "can_interface", None)
    if interface is not None:
        import can

        if interface not in can.VALID_INTERFACES:
            raise UsageError(
                f"--can-interface: invalid choice: {interface!r} (choose from "
                f"{', '.join(sorted(can.VALID_INTERFACES))})"
            )
    return {
        "interface": interface,
        "channel": getattr(args, "can_channel", None),
        "options": options,
        "trace": getattr(args, "can_trace", None),
    }


def exit_code(status: str) -> int:
    """0 passed, 1 failed, 3 anything else (aborted, error)."""
    from ..outcome import Outcome

    return Outcome(status).exit_code


def load_twin_params(valve: str, sets: Sequence[str] = ()) -> Any:
    """The catalogue twin of ``valve`` with ``--twin-set`` overrides."""
    from twin.catalogue import from_catalogue

    params = from_catalogue(valve)
    overrides = parse_sets(sets)
    return params.replace(**overrides) if overrides else params


def prepare_twin(console: Console) -> None:
    """Make the twin's compiled kernels ready before a run starts, saying what happens:
    numba compiles them once after install (tens of seconds, silent otherwise) and keeps
    them in its on-disk cache, from which later runs load them at once."""
    import time

    with console.status("loading the twin…"):
        from twin.solver import compile_kernels, kernels_cached

        if kernels_cached():
            return
    t0 = time.monotonic()
    with console.status(
        "compiling the twin's kernels (numba) — once after install or an update; "
        "about a minute on two cores…"
    ):
        compile_kernels()
    console.print(
        f"compiled the twin's kernels in {time.monotonic() - t0:.0f} s; "
        "later runs load them from numba's cache",
        highlight=False,
    )


def prepare_kernel(console: Console) -> str:
    """Make the real-time twin's C kernel ready (:mod:`twin.ckernel`), saying so when it is
    built (once, a few seconds) or when there is none (numba's kernel runs); which runs."""
    from twin import ckernel

    if ckernel.backend_wanted() == "numba" or ckernel.built():
        return ckernel.backend()
    with console.status("building the twin's C kernel (the FMU's C model) — once…"):
        kernel = ckernel.backend()
    if kernel == "c":
        console.print("built the twin's C kernel; later runs load it from the cache")
    else:
        console.print("no C kernel (no compiler, or it failed): the twin runs numba's kernel")
    return kernel
