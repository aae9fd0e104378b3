"""The run screen: what a technician watches while a valve is tested.

Header (device, valve, serial, operator, recipe), a coloured state badge, the steps with
progress and ETA, live channels with sparklines, a live plot of the characteristic being
measured, the checks as they come in, and the event log. Keys (priority bindings, so they
work whatever has focus): p pause/resume, a abort (asks first), e emergency stop (at once,
always), q quit once finished.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from rich.text import Text
from textual import on
from textual.app import App, ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal, Vertical
from textual.css.query import NoMatches
from textual.screen import ModalScreen
from textual.widgets import (
    Button,
    DataTable,
    Footer,
    Input,
    Label,
    ProgressBar,
    RichLog,
    Sparkline,
    Static,
)

from ..outcome import Outcome
from .model import LIVE, UNITS, RunModel
from .plot import braille

STATE_COLOURS = {
    "idle": "grey50",
    "ready": "blue",
    "precheck": "cyan",
    "running": "green",
    "paused": "yellow",
    "aborting": "dark_orange",
    "safe": "magenta",
    "done": "green",
    "failed": "red",
    "aborted": "dark_orange",
    "fault": "red",
}
REFRESH_HZ = 20


@dataclass(frozen=True)
class StartAnswer:
    """What the start dialog was answered with ('' where left empty): the part's
    ordering code and what it resolved to, serial, repair order, its stage, operator."""

    serial: str
    operator: str
    order: str = ""
    stage: str = ""
    part: str = ""
    part_label: str = ""


#: the start dialog's fields, in the order a barcode scanner fills them
FIELDS = (
    ("part", "part number (ordering code)"),
    ("serial", "serial number"),
    ("order", "repair order"),
    ("stage", "stage: as-found | as-left"),
    ("operator", "operator"),
)


class StartDialog(ModalScreen[StartAnswer | None]):
    """Part number, serial number, repair order and stage, operator — pre-filled from
    the command line. Made for a barcode scanner (it types a code and Enter): Enter on a
    field with text checks it (a part number resolves through ``resolve_part``: its valve
    and recipe are shown, an unknown or ambiguous one is refused with the close matches)
    and moves to the next empty field; Enter on an empty field, or with no empty field
    after it, starts once every field is valid (an order needs its stage). The focus
    starts on the first empty field."""

    def __init__(
        self,
        serial: str,
        operator: str,
        order: str = "",
        stage: str = "",
        part: str = "",
        resolve_part: Callable[[str], str] | None = None,
    ) -> None:
        super().__init__()
        self.values = {
            "serial": serial,
            "operator": operator,
            "order": order,
            "stage": stage,
            "part": part,
        }
        self.resolve_part = resolve_part
        self.part_label = ""

    def compose(self) -> ComposeResult:
        with Vertical(id="dialog"):
            yield Label("Valve under test")
            for key, hint in FIELDS:
                if key == "part" and self.resolve_part is None:
                    continue
                yield Input(self.values[key], placeholder=hint, id=key)
                if key == "part":
                    yield Label("", id="part-info")
            yield Label("", id="problem")
            with Horizontal():
                yield Button("Start", variant="success", id="start")
                yield Button("Cancel", id="cancel")

    def on_mount(self) -> None:
        """The focus on the first empty field (where the scanner's first code goes; an
        Enter there starts a dialog the command line filled), else the first."""
        fields = self._fields()
        next((f for f in fields if not f.value.strip()), fields[0]).focus()

    def _fields(self) -> list[Input]:
        return list(self.query(Input))

    def _value(self, key: str) -> str:
        try:
            return self.query_one(f"#{key}", Input).value.strip()
        except NoMatches:
            return ""

    def _problem(self, key: str) -> str | None:
        """Why the field ``key`` is not valid (None: it is); a part shows what it is."""
        v = self._value(key)
        if key == "part":
            info = self.query_one("#part-info", Label)
            if not v or self.resolve_part is None:
                info.update("")
                self.part_label = ""
                return None
            try:
                self.part_label = self.resolve_part(v)
            except Exception as e:  # the resolver's refusal, in its own words
                self.part_label = ""
                info.update("")
                return str(e)
            info.update(Text(self.part_label, "green"))
            return None
        if key == "stage" and v not in ("", "as-found", "as-left"):
            return f"stage {v!r}: as-found or as-left"
        if key == "order" and v:
            from ..orders import OrderError, check_order

            try:
                check_order(v)
            except OrderError as e:
                return str(e)
        return None

    def _show(self, problem: str | None) -> bool:
        self.query_one("#problem", Label).update(Text(problem or "", "bold red"))
        return problem is None

    @on(Input.Submitted)
    def submitted(self, event: Input.Submitted) -> None:
        key = event.input.id or ""
        if not self._show(self._problem(key)):
            return
        fields = self._fields()
        later = fields[fields.index(event.input) + 1 :]
        empty = [f for f in later if not f.value.strip()]
        if event.input.value.strip() and empty:
            empty[0].focus()  # the scanner's next code goes there
            return
        self.start()

    @on(Button.Pressed, "#start")
    def start(self) -> None:
        for f in self._fields():
            if not self._show(self._problem(f.id or "")):
                f.focus()
                return
        order, stage = self._value("order"), self._value("stage")
        if bool(order) != bool(stage):
            self._show("a repair order and its stage go together (as-found or as-left)")
            self.query_one("#stage" if order else "#order", Input).focus()
            return
        self.dismiss(
            StartAnswer(
                self._value("serial"),
                self._value("operator"),
                order,
                stage,
                self._value("part"),
                self.part_label,
            )
        )

    @on(Button.Pressed, "#cancel")
    def cancel(self) -> None:
        self.dismiss(None)


class Confirm(ModalScreen[bool]):
    """A yes/no question (abort? valve mounted, start pressure?)."""

    BINDINGS: ClassVar = [
        Binding("y", "yes", "yes", priority=True),
        Binding("n", "no", "no", priority=True),
    ]

    def __init__(self, question: str) -> None:
        super().__init__()
        self.question = question

    def compose(self) -> ComposeResult:
        with Vertical(id="dialog"):
            yield Label(self.question)
            with Horizontal():
                yield Button("Yes (y)", variant="warning", id="yes")
                yield Button("No (n)", id="no")

    @on(Button.Pressed, "#yes")
    def action_yes(self) -> None:
        self.dismiss(True)

    @on(Button.Pressed, "#no")
    def action_no(self) -> None:
        self.dismiss(False)


class RunApp(App):
    """``start(serial, operator, model, order=, stage=, part=)`` builds and returns the
    sequencer (the start dialog's answers; :func:`bench.runner.starter` makes one); the
    app runs it in a worker thread. If the app ends while the run is active, the run is
    aborted to the safe state."""

    CSS = """
    #header { height: 3; padding: 0 1; background: $boost; }
    #badge { width: 14; content-align: center middle; text-style: bold; }
    #body { height: 1fr; }
    #left { width: 60; }
    #steps, #live { height: auto; border: round $primary; padding: 0 1; }
    #overall { padding: 0 2; }
    .step { height: 1; }
    .step Label { width: 14; }
    .step ProgressBar { width: 1fr; }
    .step ProgressBar Bar { width: 1fr; }
    .step .eta { width: 16; }
    .chan { height: 1; }
    .chan Label { width: 28; }
    #plot { height: 1fr; border: round $primary; padding: 0 1; }
    #checks { height: 10; border: round $primary; }
    #log { height: 8; border: round $primary; }
    #dialog { width: 60; height: auto; padding: 1 2; border: thick $accent; background: $panel; }
    StartDialog, Confirm { align: center middle; }
    """
    BINDINGS: ClassVar = [
        Binding("e", "estop", "EMERGENCY STOP", priority=True),
        Binding("p", "pause", "pause/resume", priority=True),
        Binding("a", "abort", "abort", priority=True),
        Binding("q", "quit_when_done", "quit", priority=True),
    ]

    def __init__(
        self,
        start: Callable[..., Any],
        *,
        title: str,
        valve: str,
        serial: str = "",
        operator: str = "",
        device: str = "twin",
        confirm_pressure: bool = False,
        ask_start: bool = True,
        order: str = "",
        stage: str = "",
        part: str = "",
        resolve_part: Callable[[str], str] | None = None,
    ) -> None:
        super().__init__()
        self.start_run = start
        self.run_title, self.valve, self.device_kind = title, valve, device
        self.serial, self.operator = serial, operator
        self.answer = StartAnswer(serial, operator, order, stage, part)
        self.resolve_part = resolve_part
        self.confirm_pressure, self.ask_start = confirm_pressure, ask_start
        self.model = RunModel()
        self.sequencer: Any = None
        self.result: Any = None
        self._thread: threading.Thread | None = None
        self._seen = -1
        self._paused = False

    # ---- layout --------------------------------------------------------------------------
    def compose(self) -> ComposeResult:
        with Horizontal(id="header"):
            yield Static(id="badge")
            yield Static(id="title")
        with Horizontal(id="body"):
            with Vertical(id="left"):
                with Horizontal(classes="step", id="overall"):
                    yield Label(Text("overall", style="bold"))
                    yield ProgressBar(total=1.0, show_percentage=False, show_eta=False, id="p-all")
                    yield Label("", id="e-all", classes="eta")
                yield Vertical(id="steps")
                with Vertical(id="live"):
                    for ch in LIVE:
                        with Horizontal(classes="chan"):
                            yield Label(id=f"v-{ch}")
                            yield Sparkline([], id=f"s-{ch}")
            with Vertical():
                yield Static(id="plot")
                yield DataTable(id="checks")
        yield RichLog(id="log", markup=False)
        yield Footer()

    def on_mount(self) -> None:
        t = self.query_one("#checks", DataTable)
        t.add_columns("procedure", "characteristic", "value", "limit", "result")
        self._header()
        self.set_interval(1 / REFRESH_HZ, self._refresh)
        a = self.answer
        if self.ask_start:
            dialog = StartDialog(a.serial, a.operator, a.order, a.stage, a.part, self.resolve_part)
            self.push_screen(dialog, self._started)
        else:
            self._started(a)

    def _header(self) -> None:
        dev = {"twin": "embedded twin", "can": "CAN DAQ", "hil": "HiL (twin server over CAN)"}.get(
            self.device_kind, self.device_kind
        )
        self.query_one("#title", Static).update(
            Text.assemble(
                (self.run_title, "bold"),
                "   ",
                f"valve {self.valve}",
                "   ",
                f"serial {self.serial or '—'}",
                "   ",
                f"operator {self.operator or '—'}",
                "   ",
                (f"device {dev}", "italic"),
            )
        )

    def _started(self, answer: StartAnswer | None) -> None:
        if answer is None:
            self.model.note("cancelled before the start")
            self.exit()
            return
        self.answer = answer
        self.serial, self.operator = answer.serial, answer.operator
        if answer.part_label:
            self.valve = answer.part_label
        self._header()
        if self.confirm_pressure:
            self.push_screen(Confirm("Valve mounted — start pressure?"), self._pressure_ok)
        else:
            self._launch()

    def _pressure_ok(self, ok: bool | None) -> None:
        if ok:
            self._launch()
        else:
            self.model.note("not started: the operator declined to pressurise")
            self.exit()

    def _launch(self) -> None:
        a = self.answer
        extra = {"order": a.order, "stage": a.stage, "part": a.part}
        self.sequencer = self.start_run(self.serial, self.operator, self.model, **extra)
        self._thread = threading.Thread(target=self._run, daemon=True, name="sequencer")
        self._thread.start()

    def _run(self) -> None:
        self.result = self.sequencer.run()

    # ---- refresh (≤ 20 Hz) -------------------------------------------------------------
    def _refresh(self) -> None:
        try:
            self._redraw()
        except NoMatches:  # the app is closing and its widgets are gone already
            return

    def _redraw(self) -> None:
        m = self.model
        with m.lock:
            if m.version == self._seen:
                return
            self._seen = m.version
            state, steps = (
                m.state,
                [(s.procedure, s.duration_s, s.done_s, s.status, s.started) for s in m.steps],
            )
            live = dict(m.live)
            hist = {k: list(v) for k, v in m.history.items()}
            plot = {k: (list(v) if isinstance(v, list) else v) for k, v in m.plot.items()}
            plot["series"] = {k: list(v) for k, v in m.plot.get("series", {}).items()}
            checks = list(m.checks)
            log = list(m.log)
        badge = self.query_one("#badge", Static)
        badge.update(
            Text(state.upper(), style=f"bold white on {STATE_COLOURS.get(state, 'grey50')}")
        )
        self._steps(steps)
        for ch in LIVE:
            if ch in live:
                self.query_one(f"#v-{ch}", Label).update(f"{ch:9s} {live[ch]:+8.2f} {UNITS[ch]:5s}")
                self.query_one(f"#s-{ch}", Sparkline).data = hist[ch]
        self._plot(plot)
        t = self.query_one("#checks", DataTable)
        for c in checks[t.row_count :]:
            v = "—" if c["value"] is None else f"{c['value']:.4g}"
            ok = Text("pass", style="green") if c["passed"] else Text("FAIL", style="bold red")
            t.add_row(c["procedure"], c["name"], v, c["limit"], ok)
        lg = self.query_one("#log", RichLog)
        for line in log[getattr(self, "_logged", 0) :]:
            lg.write(line)
        self._logged = len(log)

    def _steps(self, steps: list[tuple]) -> None:
        box = self.query_one("#steps", Vertical)
        if len(box.children) != len(steps):
            box.remove_children()
            for i, (proc, dur, *_rest) in enumerate(steps):
                row = Horizontal(classes="step")
                box.mount(row)
                row.mount(
                    Label(f"{i + 1}. {proc}", id=f"l-{i}"),
                    ProgressBar(
                        total=max(dur, 1e-9), show_percentage=False, show_eta=False, id=f"p-{i}"
                    ),
                    Label("", id=f"e-{i}", classes="eta"),
                )
            return
        for i, (proc, _dur, done, status, _started) in enumerate(steps):
            colour = {Outcome.PASSED: "green", Outcome.FAILED: "red", Outcome.RUNNING: "cyan"}.get(
                status, "dim"
            )
            self.query_one(f"#l-{i}", Label).update(Text(f"{i + 1}. {proc}", style=colour))
            self.query_one(f"#p-{i}", ProgressBar).update(progress=done)
            self.query_one(f"#e-{i}", Label).update(_eta(done, _dur, _started, status))
        total, done_all = sum(s[1] for s in steps), sum(s[2] for s in steps)
        self.query_one("#p-all", ProgressBar).update(total=max(total, 1e-9), progress=done_all)
        started = next((s[4] for s in steps if s[4] is not None), None)
        state = (
            Outcome.PASSED
            if done_all >= total > 0
            else (Outcome.RUNNING if started else Outcome.PENDING)
        )
        self.query_one("#e-all", Label).update(_eta(done_all, total, started, state))

    def _plot(self, plot: dict[str, Any]) -> None:
        w = max(20, self.query_one("#plot").size.width - 4)
        h = max(4, self.query_one("#plot").size.height - 4)
        view = plot.get("view")
        colours = ("cyan", "magenta", "yellow", "green")
        if view is not None and view.kind == "bode":
            series = [(np.array(plot.get("f", [])), np.array(plot.get("mag", [])), "cyan")]
            text = braille(series, w, h, logx=True, title=view.title)
        elif view is not None:
            x = np.array(plot["x"])
            series = [
                (x[: len(ys)], np.array(ys), colours[i % len(colours)])
                for i, ys in enumerate(plot["series"].values())
            ]
            names = ", ".join(
                f"{ch} ({colours[i % len(colours)]})" for i, ch in enumerate(plot["series"])
            )
            title = view.title + (f" — {names}" if len(series) > 1 else "")
            text = braille(series, w, h, title=title)
        else:
            text = Text("waiting for the first acquisition", style="dim")
        self.query_one("#plot", Static).update(text)

    # ---- actions -------------------------------------------------------------------------
    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def action_estop(self) -> None:
        if self.sequencer is not None and self.running:
            self.sequencer.emergency_stop("emergency stop (operator UI)")
            self.model.note("EMERGENCY STOP")

    def action_pause(self) -> None:
        if not self.running:
            return
        if self._paused:
            self.sequencer.request_resume()
        else:
            self.sequencer.request_pause()
        self._paused = not self._paused

    def action_abort(self) -> None:
        if not self.running:
            return

        def answer(ok: bool | None) -> None:
            if ok and self.running and self.sequencer is not None:
                self.sequencer.request_abort("aborted by the operator (UI)")

        self.push_screen(Confirm("Abort the run? The rig goes to the safe state."), answer)

    def action_quit_when_done(self) -> None:
        if self.running:
            self.notify(
                "the run is still active: abort (a) or emergency stop (e) first", severity="warning"
            )
            return
        self.exit(self.result)

    def on_unmount(self) -> None:
        abort_if_running(self)


def _eta(done: float, total: float, started: float | None, status: str) -> str:
    """``" 42 %  0:13"``: share done and the time left, from the pace so far."""
    frac = min(done / total, 1.0) if total > 0 else 0.0
    if status in (Outcome.PASSED, Outcome.FAILED) or frac >= 1.0:
        return f"{frac * 100:3.0f} %  done"
    if not started or frac <= 0:
        return f"{frac * 100:3.0f} %"
    left = (time.monotonic() - started) * (1 - frac) / frac
    return f"{frac * 100:3.0f} %  {int(left // 60)}:{int(left % 60):02d}"


def abort_if_running(app: RunApp, timeout_s: float = 10.0) -> None:
    """The UI is gone while the run is active: the operator has lost control, so the run
    aborts to the safe state (and the record is closed)."""
    thread = app._thread
    if app.sequencer is not None and app.running and thread is not None:
        app.sequencer.request_abort("the operator UI closed during the run")
        thread.join(timeout_s)
        if thread.is_alive():
            app.sequencer.emergency_stop("the operator UI closed; the run did not end")
            thread.join(timeout_s)
