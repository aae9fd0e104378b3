"""``bench adjust``: the live adjustment around null (bench/adjust.py) — a live table in
the terminal, or one JSON object per reading with ``--json``; every end through the
device's ``safe()``, then the normal run (``--then-run``) or its command line."""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import shlex
import signal
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from devices.registry import kind

from .common import (
    EXIT_OK,
    UsageError,
    add_can_args,
    add_json,
    add_out,
    add_twin_set,
    err,
    exit_code,
    out,
    prepare_twin,
)
from .runs import _rig_args, add_device, add_part, device_options, load

#: the recipe of ``bench adjust --valve V`` without one
DEFAULT_RECIPE = Path(__file__).resolve().parents[2] / "recipes" / "flow.yaml"


def _number(lo: float, hi: float, unit: str, low_open: bool = True) -> Any:
    """An argparse type: a finite number in (lo, hi] (or [lo, hi])."""

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        below = v <= lo if low_open else v < lo
        if not math.isfinite(v) or below or v > hi:
            raise argparse.ArgumentTypeError(
                f"{text!r} is outside {'(' if low_open else '['}{lo:g}, {hi:g}] {unit}"
            )
        return v

    return parse


def _port(text: str) -> int:
    """A TCP port 0 … 65535 (0: any free one)."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a port number") from None
    if not 0 <= v <= 65535:
        raise argparse.ArgumentTypeError(f"{text!r} is outside 0 … 65535")
    return v


def line(doc: dict[str, Any]) -> None:
    """One strict JSON object on one line of stdout (JSON lines), flushed."""
    from ..record.format import strict

    sys.stdout.write(json.dumps(strict(doc), allow_nan=False, default=str) + "\n")
    sys.stdout.flush()


def _recipe(args: argparse.Namespace) -> Any:
    if not args.recipe and not args.part:
        if not args.valve:
            raise UsageError("bench adjust: give a recipe or --valve V (or --part CODE)")
        args.recipe = str(DEFAULT_RECIPE)
    return load(args)


def run_command(args: argparse.Namespace, recipe: Any, params: Any) -> list[str]:
    """The ``bench run`` that follows the adjustment: the same recipe, valve and device;
    on the embedded twin, with the twin's parameters as the adjustment left them."""
    path = Path(recipe.path).resolve()
    with contextlib.suppress(ValueError):
        path = path.relative_to(Path.cwd())
    cmd = ["bench", "run", str(path), "--device", args.device]
    if args.valve:
        cmd += ["--valve", args.valve]
    if args.part:
        cmd += ["--part", args.part]
    if params is not None:
        base = _catalogue(recipe)
        changed = {k: v for k, v in params.as_dict().items() if base.get(k) != v}
        cmd += [w for k, v in sorted(changed.items()) for w in ("--twin-set", f"{k}={_yaml(v)}")]
    for opt in ("can_interface", "can_channel"):
        if getattr(args, opt, None):
            cmd += [f"--{opt.replace('_', '-')}", str(getattr(args, opt))]
    cmd += [w for o in args.can_option for w in ("--can-option", o)]
    if args.rig:
        cmd += ["--rig", args.rig]
    return cmd


def _yaml(v: Any) -> str:
    """A ``--twin-set`` value as the command line reads it (YAML)."""
    return f"{v:.6g}" if isinstance(v, float) else json.dumps(v)


def _catalogue(recipe: Any) -> dict[str, Any]:
    from twin.catalogue import from_catalogue

    return dict(from_catalogue(recipe.valve).as_dict())


@contextlib.contextmanager
def _signals(session: Any) -> Iterator[None]:
    """Ctrl-C (SIGINT, SIGTERM, SIGHUP) once: end the session (through safe()); twice:
    safe at once."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    presses = {"n": 0}

    def handler(signum: int, frame: Any) -> None:
        presses["n"] += 1
        name = signal.Signals(signum).name
        if presses["n"] == 1:
            session.stop(f"ended by {name}")
        else:
            session.emergency(f"{name} twice: safe at once")

    stops = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
    before = {s: signal.getsignal(s) for s in stops}
    for s in stops:
        signal.signal(s, handler)
    try:
        yield
    finally:
        for s, h in before.items():
            signal.signal(s, h)


#: the embedded twin's null adjuster on the live view's keys: a turn moves it this much [%]
NULL_STEP_PCT = 0.05


@contextlib.contextmanager
def _keys(session: Any, nudge: Any = None) -> Iterator[None]:
    """On a terminal: ``q`` (or Esc) ends the session; with ``nudge`` (the embedded
    twin's null adjuster), ``+``/``-`` turn it by NULL_STEP_PCT — stdin in cbreak mode,
    read by a daemon thread; restored after."""
    if not sys.stdin.isatty():
        yield
        return
    import select
    import termios
    import tty

    fd = sys.stdin.fileno()
    saved = termios.tcgetattr(fd)
    done = threading.Event()

    def reader() -> None:
        while not done.is_set():
            ready, _, _ = select.select([fd], [], [], 0.1)
            if not ready:
                continue
            key = sys.stdin.read(1)
            if key in ("q", "Q", "\x1b"):
                session.stop("ended by the operator (q)")
                return
            if nudge is not None and key in ("+", "=", "-"):
                nudge(NULL_STEP_PCT if key in ("+", "=") else -NULL_STEP_PCT)

    tty.setcbreak(fd)
    t = threading.Thread(target=reader, daemon=True, name="adjust-keys")
    t.start()
    try:
        yield
    finally:
        done.set()
        t.join(timeout=0.5)
        termios.tcsetattr(fd, termios.TCSADRAIN, saved)


def _null_adjuster(dev: Any) -> Any:
    """The embedded twin's null adjuster (its Tunable API): a function of the turn [%]."""
    from devices.protocols import Tunable

    if not (isinstance(dev, Tunable) and getattr(dev, "kind", "") == "twin"):
        return None

    def turn(step_pct: float) -> None:
        dev.set_valve(dev.valve.replace(null_bias_pct=dev.valve.null_bias_pct + step_pct))  # type: ignore[attr-defined]

    return turn


def cmd_adjust(args: argparse.Namespace) -> int:
    from procedures.null_adjust import Excitation

    from ..adjust import AdjustError, AdjustSession, flow_step, windows_of
    from ..device_setup import make_device

    recipe = _recipe(args)
    try:
        step = flow_step(recipe)
    except AdjustError as e:
        raise UsageError(str(e)) from None
    device_kind = kind(args.device)
    if device_kind.real_rig and not args.yes:
        if args.json or not sys.stdin.isatty():
            raise UsageError(
                f"--device {device_kind.name}: a rig that moves oil — confirm with --yes "
                "that the valve is mounted and pressure may start"
            )
        if input("valve mounted — start pressure? [y/N] ").strip().lower() not in ("y", "yes"):
            err.print("no adjustment: not confirmed")
            return 3
    if not device_kind.real_rig:
        prepare_twin(err if args.json else out)
    exc = Excitation(
        args.amplitude_pct, args.period_s / 2, args.sample_rate_hz, step.supply_pressure_bar
    )
    dev = make_device(recipe, args.device, realtime=True, options=device_options(args))
    windows = windows_of(step.limits)
    view = None if args.json else _view(args, recipe, windows, exc)
    web = _web(args, recipe, windows) if args.web else None
    shows: list[Any] = [lambda r: line(r.as_dict())] if args.json else [view.update]  # type: ignore[union-attr]
    if web is not None:
        shows.append(lambda r: web[0].publish(r.as_dict()))

    def show(reading: Any) -> None:
        for f in shows:
            f(reading)

    session = AdjustSession(
        dev,
        recipe.info,
        exc,
        windows,
        sensors=recipe.rig.sensors,
        command=recipe.rig.command,
        on_reading=show,
    )
    from devices.protocols import Tunable

    nudge = None if args.json else _null_adjuster(dev)
    if view is not None:
        view.nudge = nudge is not None
    try:
        with _signals(session), _keys(session, nudge), view or contextlib.nullcontext():
            summary = session.run(args.duration_s)
    except BaseException:
        if web is not None:
            web[1].close()
        raise
    params = dev.valve if isinstance(dev, Tunable) and hasattr(dev, "valve") else None
    cmd = run_command(args, recipe, params)
    doc: dict[str, Any] = {
        "event": "end",
        "t": summary.wall_s,
        "null_bias_pct": summary.last.values["null_bias_pct"] if summary.last else None,
        "reason": summary.reason,
        "readings": summary.readings,
        "rate_per_s": summary.readings / summary.wall_s if summary.wall_s > 0 else None,
        "safe": summary.safe,
        "u_type_b": summary.u_type_b,
        "last": summary.last.as_dict() if summary.last else None,
        "then": shlex.join(cmd),
        **({"web": web[1].url} if web is not None else {}),
    }
    if web is not None:  # the page shows the end, then stops being served
        web[0].end(doc)
        time.sleep(0.3)  # a poll or two of its event streams
        web[1].close()
    code = EXIT_OK
    if args.then_run:
        result = _then_run(args, recipe, params)
        doc["run"] = {
            "status": result.status,
            "run_id": result.run_id,
            "record_dir": result.record_dir,
            "reason": result.reason,
        }
        code = exit_code(result.status)
    if args.json:
        line(doc)
    else:
        out.print(
            f"adjustment ended ({summary.reason}): {summary.readings} readings in "
            f"{summary.wall_s:.1f} s; the device is safe"
        )
        if "run" in doc:
            r = doc["run"]
            out.print(f"{r['status'].upper()} {r['reason']}  record: {r['record_dir']}")
        else:
            out.print("the normal run: " + doc["then"], soft_wrap=True)
    return code


def _web(args: argparse.Namespace, recipe: Any, windows: Any) -> tuple[Any, Any]:
    """The session's live page (bench/web/adjust.py) on loopback: (feed, server), its
    address said on stderr before the first reading; UsageError when the port cannot be
    had."""
    from ..web.adjust import AdjustFeed, PageServer, create_adjust_app

    feed = AdjustFeed()
    title = f"adjust — {recipe.valve.manufacturer} {recipe.valve.model} on {args.device}"
    app = create_adjust_app(feed, title, {k: str(v) for k, v in windows.items()})
    try:
        server = PageServer(app, args.web_port).start()
    except OSError as e:
        raise UsageError(
            f"--web-port {args.web_port}: cannot listen on 127.0.0.1: {e.strerror or e}"
        ) from None
    err.print(f"adjust page on {server.url}", soft_wrap=True)
    return feed, server


def _then_run(args: argparse.Namespace, recipe: Any, params: Any) -> Any:
    """The recipe run at once on a fresh device (the embedded twin: as adjusted)."""
    from ..console import ConsoleView
    from ..record import runs_dir
    from ..runner import execute
    from .common import db_url

    options = device_options(args)
    if params is not None:
        options["twin"] = params
    return execute(
        recipe,
        args.device,
        out=args.out,
        listeners=[ConsoleView(err if args.json else out)],
        handle_sigint=True,
        device_options=options,
        db=db_url(args, runs_dir(args.out)),
    )


def _view(args: argparse.Namespace, recipe: Any, windows: Any, exc: Any) -> Any:
    from ..adjust_view import LiveView

    title = (
        f"adjust — {recipe.valve.manufacturer} {recipe.valve.model} on {args.device}: "
        f"±{exc.amplitude_pct:g} % triangle, {exc.period_s:g} s a period, "
        f"{exc.supply_bar:g} bar"
    )
    return LiveView(out, title, windows, live=sys.stdout.isatty())


def register(sub: Any) -> None:
    p = sub.add_parser(
        "adjust",
        help="live adjustment around null: null bias, flow gain, symmetry, hysteresis "
        "with U and the recipe's windows",
    )
    p.add_argument(
        "recipe", nargs="?", help="the recipe whose flow step gives supply and windows "
        "(default recipes/flow.yaml with --valve)",
    )  # fmt: skip
    p.add_argument("--valve", help="catalogue id or valve file (overrides the recipe's)")
    add_part(p)
    add_device(p)
    add_twin_set(p)
    p.add_argument(
        "--duration-s",
        type=_number(0, 86400, "s"),
        metavar="S",
        help="end after S seconds (default: when the operator ends it: q, Ctrl-C)",
    )
    p.add_argument(
        "--amplitude-pct",
        type=_number(0, 20, "% of rated signal"),
        default=5.0,
        metavar="A",
        help="the triangle's amplitude around null (default 5 %%)",
    )
    p.add_argument(
        "--period-s",
        type=_number(0.2, 10, "s", low_open=False),
        default=1.0,
        metavar="S",
        help="one period of the triangle (default 1 s; a change shows within a period plus 0.25 s)",
    )
    p.add_argument(
        "--sample-rate-hz",
        type=_number(50, 1000, "Hz", low_open=False),
        default=500.0,
        metavar="HZ",
        help="sample rate of the acquisition (default 500 Hz)",
    )
    p.add_argument(
        "--then-run",
        action="store_true",
        help="after the adjustment, run the recipe (on the twin: as adjusted)",
    )
    p.add_argument("--yes", action="store_true", help="a real rig: the pressure may start")
    p.add_argument(
        "--web",
        action="store_true",
        help="also show the live figures on a page in the browser (loopback; its address "
        "on stderr)",
    )
    p.add_argument(
        "--web-port",
        type=_port,
        default=0,
        metavar="PORT",
        help="the page's port with --web (default: any free one)",
    )
    add_out(p)
    add_json(p)
    add_can_args(p)
    _rig_args(p)
    p.set_defaults(func=cmd_adjust, twin_set=[], entered=[], condition=[])
