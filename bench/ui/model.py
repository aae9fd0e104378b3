"""What the run screen shows, kept up to date by a listener on the sequencer's thread.

The listener only updates this model (under a lock, cheaply); the app reads a snapshot
at most 20 times a second, so the UI never slows the run down."""

from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from procedures import PROCEDURES
from procedures.base import LiveView

from ..events import Event

LIVE = ("command", "spool", "flow", "p_a", "p_b", "p_p", "tank_flow")
UNITS = {
    "command": "%",
    "spool": "%",
    "flow": "l/min",
    "p_a": "bar",
    "p_b": "bar",
    "p_p": "bar",
    "tank_flow": "l/min",
}


@dataclass
class StepView:
    procedure: str
    duration_s: float
    done_s: float = 0.0
    status: str = "pending"
    started: float | None = None


@dataclass
class RunModel:
    """Run state for the screen. ``critical = False``: a UI error never stops a run."""

    critical: bool = False
    state: str = "idle"
    recipe: str = ""
    device: str = ""
    steps: list[StepView] = field(default_factory=list)
    live: dict[str, float] = field(default_factory=dict)
    history: dict[str, deque] = field(default_factory=lambda: {c: deque(maxlen=120) for c in LIVE})
    plot: dict[str, Any] = field(default_factory=dict)
    checks: list[dict[str, Any]] = field(default_factory=list)
    log: deque = field(default_factory=lambda: deque(maxlen=500))
    result: dict[str, Any] | None = None
    version: int = 0
    lock: threading.Lock = field(default_factory=threading.Lock)
    _acq: dict[str, Any] = field(default_factory=dict)

    def note(self, text: str) -> None:
        self.log.append(f"{time.strftime('%H:%M:%S')}  {text}")

    def on_event(self, e: Event) -> None:
        with self.lock:
            getattr(self, f"_on_{e.kind}", lambda e: None)(e)
            self.version += 1

    def _on_run_started(self, e: Event) -> None:
        self.recipe = e.data["recipe"]
        self.device = e.data["device"].get("kind", "")
        self.steps = [StepView(p["procedure"], p["duration_s"]) for p in e.data["plans"]]
        self.note(f"run {e.run_id} started")

    def _on_state(self, e: Event) -> None:
        self.state = e.data["state"]
        self.note(f"state → {self.state}")

    def _on_step_started(self, e: Event) -> None:
        s = self.steps[e.data["index"]]
        s.status, s.started = "running", time.monotonic()
        proc = PROCEDURES.get(s.procedure)
        view = proc.live if proc else LiveView()
        self.plot = {
            "procedure": s.procedure,
            "view": view,
            "x": [],
            "series": {},
            "f": [],
            "mag": [],
        }
        self.note(f"step {e.data['index'] + 1}: {s.procedure}")

    def _on_configured(self, e: Event) -> None:
        self.note(f"manifold {e.data['circuit']} at {e.data['supply_pressure_bar']:g} bar")

    def _on_acquisition_started(self, e: Event) -> None:
        self._acq = {
            "step": e.data["step"],
            "base": self.steps[e.data["step"]].done_s,
            "duration": e.data["duration_s"],
            "waveform": e.data["waveform"],
        }

    def _on_chunk(self, e: Event) -> None:
        c = e.data["chunk"]
        if not len(c):
            return
        for ch in LIVE:
            v = float(c[ch][-1]) * (100 if ch in ("command", "spool") else 1)
            self.live[ch] = v
            self.history[ch].append(v)
        s = self.steps[e.data["step"]]
        s.done_s = self._acq.get("base", 0.0) + float(c.t[-1])
        view = self.plot.get("view")
        if view is None:
            return
        if view.kind == "bode":
            buf = self._acq.setdefault("buf", [])
            buf.append((c.t, c["command"], c[view.series[0]]))
            return
        stride = max(1, len(c) // 20)
        xs = self.plot["x"]
        xs.extend((c[view.x][::stride] * view.scale.get(view.x, 1)).tolist())
        for ch in view.series:
            ys = self.plot["series"].setdefault(ch, [])
            ys.extend((c[ch][::stride] * view.scale.get(ch, 1)).tolist())
        if len(xs) > 6000:
            del xs[: len(xs) - 6000]
            for ys in self.plot["series"].values():
                del ys[: len(ys) - 6000]

    def _on_acquisition_done(self, e: Event) -> None:
        s = self.steps[e.data["step"]]
        s.done_s = self._acq.get("base", 0.0) + self._acq.get("duration", 0.0)
        wf = self._acq.get("waveform", {})
        view = self.plot.get("view")
        if view is not None and view.kind == "bode" and wf.get("kind") == "sine":
            from procedures.analysis import harmonic

            t, u, y = (np.concatenate(a) for a in zip(*self._acq.get("buf", []), strict=True))
            f = wf["frequency_hz"]
            keep = t >= t[-1] / 2  # the second half: settled
            h = abs(harmonic(t[keep], y[keep], f) / harmonic(t[keep], u[keep], f))
            self.plot["f"].append(f)
            self.plot["mag"].append(20 * np.log10(max(h, 1e-9)))

    def _on_acquisition_discarded(self, e: Event) -> None:
        self.steps[e.data["step"]].done_s = self._acq.get("base", 0.0)
        self.note("acquisition interrupted by the pause; it is repeated on resume")

    def _on_step_done(self, e: Event) -> None:
        r = e.data["result"]
        s = self.steps[e.data["index"]]
        s.status, s.done_s = r["status"], s.duration_s
        for c in r["checks"]:
            self.checks.append({"procedure": r["name"], **c})
        view = self.plot.get("view")
        if view is not None and view.kind == "bode":
            curves = {k: v for k, v in e.data["curves"].items() if "f_hz" in v}
            self.plot["bode"] = {
                k: (np.asarray(v["f_hz"]), np.asarray(v["magnitude_db"])) for k, v in curves.items()
            }
        self.note(f"step {e.data['index'] + 1} {r['name']}: {r['status']}")

    def _on_interlock(self, e: Event) -> None:
        self.note(f"INTERLOCK: {e.data['reason']}")

    def _on_operator(self, e: Event) -> None:
        self.note(f"operator: {e.data['request']}")

    def _on_run_finished(self, e: Event) -> None:
        self.result = e.data["result"]
        self.note(f"run finished: {self.result['status']} {self.result['reason']}")
