"""The ``bench`` command line (docs/architecture.md §8). One module per command group; this one
builds the parser and turns every outcome into an exit code — and, with ``--json``, into
one strict JSON object on stdout, errors included.

Exit codes: 0 all checks passed; 1 a check failed; 2 bad usage, invalid recipe or valve,
or a record that cannot be created; 3 aborted, fault or device error; 4 the results
database server is unreachable (the input is fine: retry later).
"""

from __future__ import annotations

import argparse
import logging
import sys
import warnings
from collections.abc import Sequence

from . import adjust, campaign, can, db, orders, records, runs, spc, twin, ui, uncertainty, web
from .common import EXIT_ABORTED, EXIT_UNREACHABLE, EXIT_USAGE, Parser, UsageError, fail

GROUPS = (runs, adjust, records, orders, spc, campaign, twin, ui, can, db, web, uncertainty)


def build_parser() -> Parser:
    p = Parser(
        prog="bench", description="ValveBench: valve test bench with a real-time digital twin"
    )
    p.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    sub = p.add_subparsers(dest="command", required=True)
    for group in GROUPS:
        group.register(sub)
    return p


class _Args:
    """What the error path knows of the command line when parsing itself failed."""

    def __init__(self, argv: Sequence[str]) -> None:
        self.json = "--json" in argv


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except UsageError as e:
        return fail(_Args(argv), "invalid", EXIT_USAGE, str(e))
    except SystemExit as e:  # --help, --version
        return int(e.code or 0)
    logging.basicConfig(
        level=logging.WARNING - 10 * min(args.verbose, 2),
        format="%(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    logging.captureWarnings(True)
    warnings.simplefilter("default")
    warnings.filterwarnings("ignore", category=ResourceWarning)  # third-party sockets at exit
    try:
        return int(args.func(args))
    except KeyboardInterrupt:
        return fail(args, "error", EXIT_ABORTED, "interrupted")
    except Exception as e:
        return _failure(args, e)


def _failure(args: argparse.Namespace, e: Exception) -> int:
    """The exit code and message of an error the command raised (re-raised when it is
    none the CLI knows: a bug keeps its traceback). The error types are imported here,
    not at start, so that ``bench --help`` loads none of the modules that define them."""
    from core.validate import ParameterError
    from core.yamlspec import SpecError
    from devices.base import DeviceFault

    from ..events import StoreError
    from ..record import RecordError
    from ..record.db import Unreachable
    from ..record.filters import FilterError

    if isinstance(e, SpecError):
        what = "invalid input" if len(e.problems) != 1 else str(e.problems[0])
        return fail(args, "invalid", EXIT_USAGE, what, e.problems)
    if isinstance(e, ParameterError | UsageError | FilterError):
        return fail(args, "invalid", EXIT_USAGE, str(e))
    if isinstance(e, Unreachable):  # the server, not the input: worth a retry
        return fail(args, "unreachable", EXIT_UNREACHABLE, str(e))
    if isinstance(e, StoreError):  # found before anything moved: the record cannot be made
        return fail(args, "error", EXIT_USAGE, str(e))
    if isinstance(e, RecordError):  # a run that is not there, or a damaged record
        return fail(args, "invalid", EXIT_USAGE, str(e))
    if isinstance(e, DeviceFault):
        return fail(args, "error", EXIT_ABORTED, f"device: {e.reason}")
    raise e
