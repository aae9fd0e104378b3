"""``bench twin verify``: the fixed-step solver against the variable-step reference.

Each scenario runs the twin from the same settled state with both solvers on the same
command samples and reports, per output channel, the error of the fixed-step run in % of
that channel's full scale (spool: stroke; pressures: supply; meter flows: rated flow);
the scenario's figure is the worst channel.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np

from core.channels import Circuit

from .model import BAR, LPM
from .params import RigHydraulics, ValveParams
from .solver import DEFAULT_STEP_S, Twin, reference

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Scenario:
    """A command history ``command(t)`` (relative) of ``duration_s`` in ``circuit``."""

    name: str
    circuit: Circuit
    duration_s: float
    command: Callable[[np.ndarray], np.ndarray]
    start: float = 0.0


@dataclass
class ScenarioResult:
    name: str
    circuit: str
    max_error_pct_fs: float
    rms_error_pct_fs: float
    worst_channel: str
    duration_s: float


def scenarios(valve: ValveParams) -> list[Scenario]:
    """The fixed verify set: steps 0→100 % and 0→5 %, sines at 5 % and 90 % at f_n
    (4 to 12 whole periods, about 50 ms), a slow ±100 % ramp in the flow circuit and a
    slow ±10 % ramp with blocked ports."""
    fn = valve.natural_frequency_hz
    periods = min(max(4, math.ceil(0.05 * fn)), 12)
    t_sine = periods / fn
    t_step = max(0.03, 4 * valve.stroke_time_ms * 1e-3, 8 / fn)

    def sine(a: float) -> Callable[[np.ndarray], np.ndarray]:
        return lambda t: a * np.sin(2 * np.pi * fn * t)

    def ramp(a: float, d: float) -> Callable[[np.ndarray], np.ndarray]:
        return lambda t: -a + 2 * a * t / d

    return [
        Scenario("step_0_100", Circuit.FLOW, t_step, lambda t: np.ones_like(t)),
        Scenario("step_0_5", Circuit.FLOW, t_step, lambda t: np.full_like(t, 0.05)),
        Scenario("sine_5_fn", Circuit.FLOW, t_sine, sine(0.05)),
        Scenario("sine_90_fn", Circuit.FLOW, t_sine, sine(0.90)),
        Scenario("ramp_flow", Circuit.FLOW, 0.5, ramp(1.0, 0.5), start=-1.0),
        Scenario("ramp_blocked", Circuit.BLOCKED, 0.5, ramp(0.1, 0.5), start=-0.1),
    ]


def run_scenario(
    valve: ValveParams,
    sc: Scenario,
    step_s: float = DEFAULT_STEP_S,
    rig: RigHydraulics | None = None,
    supply_bar: float | None = None,
    kernel: str = "numba",
) -> tuple[ScenarioResult, float]:
    """Run one scenario with both solvers; returns the result and the fixed-step wall time.
    ``kernel``: the fixed-step twin's (:class:`~twin.solver.Twin`)."""
    ps = (supply_bar if supply_bar is not None else valve.rated_dp_bar) * BAR
    twin = Twin(valve, sc.circuit, rig, step_s=step_s, kernel=kernel)
    twin.reset(sc.start, ps, 0.0)
    n = max(1, round(sc.duration_s / step_s))
    t = (np.arange(n) + 1) * step_s
    u = sc.command(t)
    ref = reference(twin, t, u, ps, command=sc.command)
    t0 = time.perf_counter()
    fixed = twin.simulate(t, u, ps)
    wall = time.perf_counter() - t0
    full_scale = {
        "y": 1.0,
        "p_a": ps,
        "p_b": ps,
        "q_meter": valve.rated_flow_lpm * LPM,
        "q_tank": valve.rated_flow_lpm * LPM,
    }
    worst = ("", 0.0, 0.0)
    for ch, fs in full_scale.items():
        err = (fixed[ch] - ref[ch]) / fs * 100.0
        mx = float(np.max(np.abs(err))) if np.all(np.isfinite(err)) else math.inf
        rms = float(np.sqrt(np.mean(err**2))) if math.isfinite(mx) else math.inf
        if mx >= worst[1]:
            worst = (ch, mx, rms)
    log.info("verify %s: max %.3g %% FS on %s", sc.name, worst[1], worst[0])
    return ScenarioResult(
        sc.name, sc.circuit.value, worst[1], worst[2], worst[0], sc.duration_s
    ), wall


def verify(
    valve: ValveParams,
    step_s: float = DEFAULT_STEP_S,
    rig: RigHydraulics | None = None,
    kernel: str = "numba",
) -> dict:
    """Run every scenario; JSON-ready ``{"step_us", "scenarios", "realtime_factor"}``.

    The real-time factor is simulated time over the fixed-step solver's wall time.
    """
    results, sim, wall = [], 0.0, 0.0
    for sc in scenarios(valve):
        r, w = run_scenario(valve, sc, step_s, rig, kernel=kernel)
        results.append(asdict(r))
        sim += sc.duration_s
        wall += w
    return {
        "step_us": round(step_s * 1e6, 6),
        "scenarios": results,
        "realtime_factor": sim / wall if wall > 0 else math.inf,
    }
