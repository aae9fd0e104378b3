"""The twin console (``bench twin serve --ui``): the HiL server's side of a run — the
twin's live states, its real-time loop health, and controls to change twin parameters
(docs/architecture.md §5) and inject faults while the bench is running. Every change is logged with
its time."""

from __future__ import annotations

import logging
import threading
import time
from typing import Any, ClassVar

from rich.text import Text
from textual import on
from textual.app import App, ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal
from textual.css.query import NoMatches
from textual.widgets import DataTable, Footer, Input, RichLog, Static

from core.channels import BENCH_CHANNELS
from core.validate import ParameterError
from core.yamlspec import parse_value
from devices.can.protocol import STATES
from devices.faults import KINDS, Fault

log = logging.getLogger(__name__)

HELP = (
    "KEY=VALUE changes a twin parameter (e.g. hysteresis_pct=3, null_bias_pct=1.5);  "
    "null +D / null -D turns the null adjuster by D % (bench adjust shows it);  "
    "fault KIND [CHANNEL|VALUE_BAR] injects a fault now (kinds: " + ", ".join(KINDS) + ");  "
    "clear [KIND] clears faults"
)
#: served as a CANopen node, one command more
EMCY_HELP = ";  emcy CODE sends an emergency (e.g. emcy 0x5000) and faults the node"
CHANNELS = BENCH_CHANNELS


class TwinConsole(App):
    """``daq``: the TwinDaq being served (the NI server's TwinRig; a CANopen node's
    :class:`~devices.hil.canopen_server.NodeConsoleView`, whose ``emergency`` adds the
    ``emcy CODE`` command); ``server``: the socketcand server (for clients);
    ``seconds``: how long it runs (None: until ctrl+q); ``stop``: an event that ends it
    once set (the server's SIGTERM/SIGINT, :class:`bench.cli.serving.StopSignals`).
    :attr:`ended_by` says what ended it: "ui" (ctrl+q), "seconds" or "signal"."""

    CSS = """
    #top { height: 14; }
    #states, #health { border: round $primary; width: 1fr; }
    #log { height: 1fr; border: round $primary; }
    #help { height: 2; color: $text-muted; padding: 0 1; }
    """
    BINDINGS: ClassVar = [Binding("ctrl+q", "quit", "quit", priority=True)]

    def __init__(
        self,
        daq: Any,
        server: Any = None,
        title: str = "",
        seconds: float | None = None,
        stop: threading.Event | None = None,
    ) -> None:
        super().__init__()
        self.daq, self.server, self.console_title = daq, server, title
        self.seconds = seconds
        self.stop = stop
        self.ended_by = "ui"
        self._frames = (time.monotonic(), daq.frames_sent)
        self.changes: list[str] = []
        self._adjusted = 0  # the adjust channel's entries already logged

    def compose(self) -> ComposeResult:
        yield Static(Text(self.console_title or "twin console", style="bold"), id="title")
        with Horizontal(id="top"):
            yield DataTable(id="states")
            yield DataTable(id="health")
        yield Static(HELP + (EMCY_HELP if hasattr(self.daq, "emergency") else ""), id="help")
        yield Input(placeholder="hysteresis_pct=3   ·   fault spool_stuck", id="command")
        yield RichLog(id="log", markup=False)
        yield Footer()

    def on_mount(self) -> None:
        st = self.query_one("#states", DataTable)
        st.add_column("channel", key="channel")
        st.add_column("value", key="value", width=40)
        state_row = getattr(self.daq, "state_row", "DAQ state")
        for ch in (*CHANNELS, "circuit", "DAQ state", "faults"):
            st.add_row(state_row if ch == "DAQ state" else ch, "", key=ch)
        h = self.query_one("#health", DataTable)
        h.add_column("loop health", key="name")
        h.add_column("value", key="value", width=30)
        for k in (
            "frames out /s",
            "clients",
            "frames in",
            "last acquisition",
            "lateness p50 / p99 / max",
            "overruns",
        ):
            h.add_row(k, "", key=k)
        self.set_interval(0.1, self.refresh_view)
        if self.stop is not None:
            self.set_interval(0.05, self._watch_stop)
        if self.seconds is not None:
            self.set_timer(self.seconds, self._time_up)
        self.query_one("#command", Input).focus()

    def _watch_stop(self) -> None:
        if self.stop is not None and self.stop.is_set():
            self.ended_by = "signal"
            self.exit()

    def _time_up(self) -> None:
        self.ended_by = "seconds"
        self.exit()

    def refresh_view(self) -> None:
        try:
            st = self.query_one("#states", DataTable)
            h = self.query_one("#health", DataTable)
        except NoMatches:  # the console is closing and its widgets are gone already
            return
        try:
            s = self.daq.device.read().values
        except Exception as e:  # a device that no longer answers
            s = {}
            st.update_cell("faults", "value", str(e))
        for ch in CHANNELS:
            if ch in s:
                v = s[ch] * (100 if ch in ("command", "spool") else 1)
                st.update_cell(ch, "value", f"{v:+.3f}")
        dev = self.daq.device
        for t_s, param, value, why in getattr(self.daq, "adjustments", [])[self._adjusted :]:
            self._adjusted += 1
            what = f"refused: {why}" if why else "applied"
            self._logged(f"adjust channel: {param} = {value:g} {what} (t = {t_s:.3f} s)")
        st.update_cell("circuit", "value", str(dev.circuit or "isolated"))
        states = getattr(self.daq, "states", STATES)  # None: the state as the daq says it
        state = self.daq.state
        st.update_cell("DAQ state", "value", state if states is None or state in states else "?")
        active = [f.kind + (f" {f.channel}" if f.channel else "") for f in dev.faults.active]
        st.update_cell("faults", "value", ", ".join(sorted(self.daq.faults) + active) or "none")
        t, n = time.monotonic(), self.daq.frames_sent
        t0, n0 = self._frames
        if t - t0 >= 1.0:
            h.update_cell("frames out /s", "value", f"{(n - n0) / (t - t0):.0f}")
            self._frames = (t, n)
        if self.server is not None:
            h.update_cell("clients", "value", str(len(self.server.clients)))
            h.update_cell("frames in", "value", str(self.server.counters["frames_in"]))
        if self.daq.pacing:
            p = self.daq.pacing[-1]
            h.update_cell("last acquisition", "value", f"{p.sim_s:.2f} s in {p.wall_s:.2f} s")
            h.update_cell(
                "lateness p50 / p99 / max",
                "value",
                f"{p.p50_s * 1e3:.2f} / {p.p99_s * 1e3:.2f} / {p.max_s * 1e3:.2f} ms",
            )
            h.update_cell("overruns", "value", f"{p.overruns} of {p.wakes}")

    @on(Input.Submitted, "#command")
    def command(self, event: Input.Submitted) -> None:
        text = event.value.strip()
        event.input.value = ""
        if text:
            self.apply(text)

    def apply(self, text: str) -> str:
        """Apply one console command; returns the log line written."""
        try:
            if text.startswith("fault"):
                line = self._fault(text)
            elif text.split()[0] == "null":
                line = self._null(text)
            elif text.split()[0] == "clear":
                line = self._clear(text)
            elif text.split()[0] == "emcy" and hasattr(self.daq, "emergency"):
                line = self._emcy(text)
            else:
                line = self._set(text)
        except (ValueError, ParameterError) as e:  # SpecError is a ValueError
            line = f"rejected {text!r}: {e}"
        return self._logged(line)

    def _logged(self, line: str) -> str:
        stamped = f"{time.strftime('%H:%M:%S')}  {line}"
        self.changes.append(stamped)
        self.query_one("#log", RichLog).write(stamped)
        log.warning("twin console: %s", line)
        return stamped

    def _null(self, text: str) -> str:
        """``null +D`` / ``null -D``: the null adjuster turned — the twin's null bias moved
        by D [% of rated signal]."""
        parts = text.split()
        if len(parts) != 2:
            raise ValueError("expected 'null +D' or 'null -D' (D in % of rated signal)")
        step = parse_value(parts[1], "twin console null")
        if not isinstance(step, int | float) or isinstance(step, bool) or step != step:
            raise ValueError(f"null {parts[1]!r}: not a number")
        dev = self.daq.device
        value = dev.valve.null_bias_pct + float(step)
        dev.set_valve(dev.valve.replace(null_bias_pct=value))
        return f"null adjuster: null_bias_pct {value:+.3f} (t = {dev.time_s:.3f} s on the twin)"

    def _set(self, text: str) -> str:
        key, sep, raw = text.partition("=")
        if not sep:
            raise ValueError("expected KEY=VALUE or 'fault KIND ...'")
        value = parse_value(raw, f"twin console {key.strip()}")
        dev = self.daq.device
        dev.set_valve(dev.valve.replace(**{key.strip(): value}))
        return f"set {key.strip()} = {value!r} (t = {dev.time_s:.3f} s on the twin)"

    def _emcy(self, text: str) -> str:
        """``emcy CODE`` (a served CANopen node): that emergency sent now, the node FAULT."""
        parts = text.split()
        if len(parts) != 2:
            raise ValueError("expected 'emcy CODE' (e.g. emcy 0x5000)")
        try:
            code = int(parts[1], 0)
        except ValueError:
            raise ValueError(f"emcy {parts[1]!r}: not an integer (0x5000 or 20480)") from None
        return str(self.daq.emergency(code))

    def _clear(self, text: str) -> str:
        parts = text.split()
        kind = parts[1] if len(parts) > 1 else None
        if kind is not None and kind not in KINDS:
            raise ValueError(f"no fault kind {kind!r} (kinds: {', '.join(KINDS)})")
        gone = self.daq.device.clear_faults(kind)
        what = ", ".join(f.kind + (f" {f.channel}" if f.channel else "") for f in gone)
        return f"cleared {what or 'nothing'} (t = {self.daq.device.time_s:.3f} s on the twin)"

    def _fault(self, text: str) -> str:
        parts = text.split()
        if len(parts) < 2:
            raise ValueError("fault needs a kind")
        kind, arg = parts[1], (parts[2] if len(parts) > 2 else None)
        channel = arg if kind in ("sensor_dropout", "sensor_stuck") else None
        value = float(arg) if kind == "overpressure" and arg else None
        self.daq.device.inject(Fault(kind, 0.0, channel, value))
        return (
            f"fault {kind}{' ' + arg if arg else ''} injected (t = {self.daq.device.time_s:.3f} s)"
        )
