"""Solvers for the twin: the fixed-step real-time :class:`Twin` and the variable-step
reference :func:`reference` (scipy ``solve_ivp``), both on the equations of
:mod:`twin.model`."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numba import njit

from core.channels import Circuit

from . import model as m
from .params import RigHydraulics, ValveParams

DEFAULT_STEP_S = 100e-6
_NO_LOAD = np.empty(0)


@dataclass
class Trace:
    """Sampled twin outputs: time [s] and one array per :data:`model.OUT_COLUMNS` (SI)."""

    t: np.ndarray
    columns: dict[str, np.ndarray]

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]


def _as_array(x: float | np.ndarray, n: int) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    return np.full(n, float(a)) if a.ndim == 0 else np.ascontiguousarray(a)


class Twin:
    """The valve in a measurement circuit, integrated with a fixed step (real-time solver).

    ``advance`` takes commands (relative, −1..1) and supply/tank pressures [Pa] for the
    next steps and returns the recorded outputs. Parameters and circuit can be changed
    between calls without losing the state (a HiL console changes them live).

    ``kernel``: ``numba`` (:func:`twin.model.run`), or ``auto`` — the FMU's C model
    (:mod:`twin.ckernel`, the same equations in the same order) where it builds, numba
    otherwise (``$VALVEBENCH_KERNEL`` may force either); :attr:`backend` says which runs.

    ``hold``: how a step takes its command. False (first-order hold): ``u[k]`` is the
    command at the end of step k, joined linearly from the previous one — a continuous
    command sampled at the steps (the verify scenarios, the truths' fine runs). True
    (zero-order hold): ``u[k]`` is the command from the start of step k, held over it — a
    DAC's output, which changes at its sample instant and holds (the twin device, the FMU).
    """

    def __init__(
        self,
        valve: ValveParams,
        circuit: Circuit = Circuit.FLOW,
        rig: RigHydraulics | None = None,
        step_s: float = DEFAULT_STEP_S,
        kernel: str = "numba",
        hold: bool = False,
    ) -> None:
        if not 1e-6 <= step_s <= 1e-2:
            raise ValueError(f"step_s: {step_s:g} s is outside 1 µs .. 10 ms")
        if kernel not in ("numba", "auto"):
            raise ValueError(f"kernel {kernel!r}: numba or auto")
        self._c = None
        if kernel == "auto":
            from .ckernel import c_kernel

            k = c_kernel()
            self._c = None if k is None else k.block()
        #: the kernel that steps this twin: "c" (the FMU's C model) or "numba"
        self.backend = "numba" if self._c is None else "c"
        self.valve = valve
        self.rig = rig or RigHydraulics()
        self.circuit = Circuit(circuit)
        self.step_s = float(step_s)
        self.P = m.pack(valve, self.circuit, self.rig)
        self.P[m.HOLD] = 1.0 if hold else 0.0
        self.S = np.zeros(m.NS)
        self.reset()

    @property
    def zero_order_hold(self) -> bool:
        """Whether a step holds its command from its start (``hold``)."""
        return bool(self.P[m.HOLD])

    @property
    def time_s(self) -> float:
        """Simulated time since the last reset [s]."""
        return float(self.S[m.TIME])

    def reset(self, u: float = 0.0, supply_pa: float = 0.0, tank_pa: float = 0.0) -> None:
        """Put the twin at rest at command ``u`` and settle the hydraulics (0.1 s)."""
        S = self.S
        S[:] = 0.0
        S[m.UC] = u
        S[m.Z] = u - self.P[m.BIAS]
        S[m.UE] = S[m.Z]
        S[m.Y] = min(max(S[m.UE], -1.0), 1.0)
        S[m.PA] = S[m.PB] = 0.5 * (supply_pa + tank_pa)
        S[m.PS], S[m.PT] = supply_pa, tank_pa
        m.refresh(S, self.P)
        self.hold(0.1, u, supply_pa, tank_pa)
        S[m.TIME] = 0.0

    def set_circuit(self, circuit: Circuit) -> None:
        """Switch the manifold; the state carries over."""
        self.circuit = Circuit(circuit)
        self._repack()

    def set_valve(self, valve: ValveParams) -> None:
        """Change the valve's parameters live; the state carries over."""
        self.valve = valve
        self._repack()

    def _repack(self) -> None:
        opening, hold = self.P[m.LOAD_OPEN], self.P[m.HOLD]
        self.P = m.pack(self.valve, self.circuit, self.rig)
        self.P[m.LOAD_OPEN] = opening  # the load valve stays where it is
        self.P[m.HOLD] = hold
        m.refresh(self.S, self.P)

    def advance(
        self,
        u: np.ndarray,
        supply_pa: float | np.ndarray,
        tank_pa: float | np.ndarray = 0.0,
        decim: int = 1,
        load: np.ndarray | None = None,
    ) -> np.ndarray:
        """Run ``len(u)`` steps; returns ``len(u)//decim`` rows of OUT_COLUMNS.
        ``load``: the load restriction's opening at each step (load circuit)."""
        u = np.ascontiguousarray(u, dtype=float)
        n = u.shape[0]
        if self._c is not None:
            lo = None if load is None else np.clip(load, 0.0, 1.0)
            return self._c.run(self.P, self.S, u, supply_pa, tank_pa, self.step_s, int(decim), lo)
        out = np.empty((n // decim, m.NOUT))
        m.run(
            self.P,
            self.S,
            u,
            _as_array(supply_pa, n),
            _as_array(tank_pa, n),
            self.step_s,
            int(decim),
            out,
            _NO_LOAD if load is None else np.clip(_as_array(load, n), 0.0, 1.0),
        )
        return out

    def hold(self, duration_s: float, u: float, supply_pa: float, tank_pa: float = 0.0) -> None:
        """Hold the inputs constant for ``duration_s`` (no output kept)."""
        n = max(1, round(duration_s / self.step_s))
        self.advance(np.full(n, float(u)), supply_pa, tank_pa, decim=n)

    def simulate(
        self,
        t: np.ndarray,
        u: np.ndarray,
        supply_pa: float | np.ndarray,
        tank_pa: float | np.ndarray = 0.0,
    ) -> Trace:
        """Outputs at the times ``t`` (a multiple of the step apart, starting one step
        after the present) for commands ``u`` at those times."""
        out = self.advance(u, supply_pa, tank_pa)
        return Trace(np.asarray(t), {c: out[:, i] for i, c in enumerate(m.OUT_COLUMNS)})


@njit(cache=True)
def _chain_array(u, S, P, out):
    for k in range(u.shape[0]):
        out[k] = m.input_chain(u[k], S, P)


def effective_command(twin: Twin, u: np.ndarray) -> np.ndarray:
    """The input chain (bias, threshold, hysteresis) applied to ``u`` from the twin's
    present play state, which is left unchanged."""
    S = twin.S.copy()
    out = np.empty(len(u))
    _chain_array(np.ascontiguousarray(u, dtype=float), S, twin.P, out)
    return out


#: the command grid of the reference: the fixed-step samples joined linearly, through the
#: input chain every microsecond
REFERENCE_GRID_S = 1e-6
#: a run of this many switching events without simulated time advancing is a defect in
#: the switching logic, reported rather than looped on
MAX_EVENTS_WITHOUT_PROGRESS = 50
MAX_GRID_POINTS = 2_000_000


def reference(
    twin: Twin,
    t: np.ndarray,
    u: np.ndarray,
    supply_pa: float,
    tank_pa: float = 0.0,
    rtol: float = 1e-9,
    method: str = "Radau",
    command: Callable[[np.ndarray], np.ndarray] | None = None,
) -> Trace:
    """Variable-step reference run from the twin's present state (left unchanged).

    The command is what the fixed-step solver sees: the samples ``u`` at the step ends
    ``t`` (after the present), joined linearly from the present command. Given the
    continuous ``command(t)`` the samples came from, the reference follows it instead
    from the first step on (the first step still ramps from the present command, as a
    sampled output plays a step): the fixed-step error then includes its first-order
    hold, and the reference is free of a kink at every sample, which would otherwise set
    its step size. The command passes through the same input chain on a grid of 1 µs
    (coarser only beyond 2·10⁶ points). The right-hand side is
    :func:`model.rhs_on_grid` (compiled, the grid read by index), integrated by
    ``solve_ivp`` (Radau, rtol 1e-9, at most 1/8 of a natural period a step) with
    absolute tolerances scaled per state; outputs at ``t``.

    A twin that holds its command (``Twin(hold=True)``) is given the command it takes:
    ``u[k]`` held from the start of step k (from the present for k = 0) to its end, a
    staircase, integrated piece by piece between its edges (each piece's effective
    command through the input chain once, constant over it; ``command`` is not used):
    the fixed-step error is then the solver's alone, the hold being the input's.
    """
    t = np.asarray(t, dtype=float)
    if twin.zero_order_hold:
        return _reference_held(
            twin, t, np.asarray(u, dtype=float), supply_pa, tank_pa, rtol, method
        )
    t_end = float(t[-1])
    n_fine = min(max(2, round(t_end / REFERENCE_GRID_S)), MAX_GRID_POINTS) + 1
    fine = np.linspace(0.0, t_end, n_fine)
    dt_fine = t_end / (n_fine - 1)
    u_now = twin.S[m.UC]
    if command is None:
        cmd = np.interp(fine, np.concatenate([[0.0], t]), np.concatenate([[u_now], u]))
    else:
        cmd = np.asarray(command(np.maximum(fine, t[0])), dtype=float)
        first = fine < t[0]
        cmd[first] = u_now + (u[0] - u_now) * fine[first] / t[0]
    ue_fine = effective_command(twin, cmd)
    P = twin.P
    dx = np.empty(m.NX)

    def fun(time: float, x: np.ndarray) -> np.ndarray:
        m.rhs_on_grid(time, x, dt_fine, ue_fine, supply_pa, tank_pa, P, dx)
        return dx.copy()

    def ue(time: float) -> float:
        return m.uniform_interp(time, dt_fine, ue_fine)

    x0 = twin.S[: m.NX].copy()
    ts, x = _integrate_hybrid(fun, ue, x0, t, P, rtol, _atol(P), method)
    return Trace(ts, _columns(x))


def _atol(P: np.ndarray) -> np.ndarray:
    q_scale = max(P[m.B_A] * 1e3, 1e-6)
    return np.array([1e-10, 1e-7, 1e-3, 1e-3, q_scale * 1e-9, q_scale * 1e-9])


def _columns(x: np.ndarray) -> dict[str, np.ndarray]:
    return {
        "y": x[m.Y],
        "v": x[m.V],
        "p_a": x[m.PA],
        "p_b": x[m.PB],
        "q_meter": x[m.QM],
        "q_tank": x[m.QT],
    }


def _reference_held(
    twin: Twin,
    t: np.ndarray,
    u: np.ndarray,
    supply_pa: float,
    tank_pa: float,
    rtol: float,
    method: str,
) -> Trace:
    """:func:`reference` for a held command: ``u[k]`` constant over (t[k−1], t[k]],
    t[−1] = 0; pieces of equal samples joined, each integrated from the state the
    previous one ended in."""
    starts = np.flatnonzero(np.concatenate([[True], np.diff(u) != 0.0]))
    ends = np.concatenate([starts[1:], [u.size]]) - 1  # the last sample of each piece
    ue_pieces = effective_command(twin, u[starts])
    P = twin.P
    atol = _atol(P)
    dx = np.empty(m.NX)
    x = twin.S[: m.NX].copy()
    t_prev, out_t, out_x = 0.0, [], []
    for a, b, ue_k in zip(starts, ends, ue_pieces, strict=True):
        local = t[a : b + 1] - t_prev

        def fun(time: float, xs: np.ndarray, ue_k: float = float(ue_k)) -> np.ndarray:
            m.rhs(xs, ue_k, supply_pa, tank_pa, P, dx)
            return dx.copy()

        ts, xs = _integrate_hybrid(
            fun, lambda _t, ue_k=float(ue_k): ue_k, x, local, P, rtol, atol, method
        )
        out_t.append(ts + t_prev)
        out_x.append(xs)
        x = xs[:, -1].copy()
        t_prev = float(t[b])
    return Trace(np.concatenate(out_t), _columns(np.concatenate(out_x, axis=1)))


def _integrate_hybrid(fun, ue, x0, t_eval, P, rtol, atol, method):
    """solve_ivp across the spool's switching surfaces.

    The velocity limit and the stops make the right-hand side non-smooth where the spool
    enters them (dv/dt jumps from a to 0). A step across such a switch would be integrated
    with the wrong law, so entering (v = ±v_max, y = ±1) is a terminal event: the state is
    put exactly on the surface and the integration restarts, with that entry disabled
    until the matching exit (the unclamped acceleration changing sign, or the velocity
    leaving the stop), which is itself continuous.

    An exit fires only once its quantity has moved a hair (``1e-9`` of its scale) past
    zero. A spool resting on a surface (at the stop with v = 0 and no force) would
    otherwise meet an event function that is exactly 0 at the restart, which solve_ivp
    counts as a crossing at that very instant: enter, exit, enter… without time
    advancing. The offset moves the switch by a negligible amount; the right-hand side
    itself is not changed by the modes, only which events are armed.
    """
    vmax = P[m.VMAX]
    w, z = P[m.OMEGA], P[m.ZETA]
    eps_v = 1e-9 * max(vmax, 1.0)
    eps_a = 1e-9 * max(w * w, 1.0)
    max_step = 0.125 * 2 * np.pi / w  # 1/8 of a natural period: no switch is stepped over

    def accel(t, x):
        return w * w * (ue(t) - x[m.Y]) - 2 * z * w * x[m.V]

    def event(fn, direction):
        fn.terminal = True
        fn.direction = direction
        return fn

    t_end = float(t_eval[-1])
    t0, x = 0.0, x0.copy()
    # on a surface only while pressed into it (a held command's new piece may pull away)
    a0 = accel(0.0, x)
    v_mode = 1 if x[m.V] >= vmax and a0 >= 0 else (-1 if x[m.V] <= -vmax and a0 <= 0 else 0)
    y_mode = 1 if x[m.Y] >= 1.0 and x[m.V] >= 0 else (-1 if x[m.Y] <= -1.0 and x[m.V] <= 0 else 0)
    out_t, out_x = [], []
    stalled = 0
    while t0 < t_end:
        events, kinds = [], []
        if v_mode == 0:
            events += [event(lambda t, x: x[m.V] - vmax, 1), event(lambda t, x: x[m.V] + vmax, -1)]
            kinds += ["v+", "v-"]
        else:
            s = v_mode
            events.append(event(lambda t, x, s=s: s * accel(t, x) + eps_a, -1))
            kinds.append("v0")
        if y_mode == 0:
            events += [event(lambda t, x: x[m.Y] - 1.0, 1), event(lambda t, x: x[m.Y] + 1.0, -1)]
            kinds += ["y+", "y-"]
        else:
            s = y_mode
            events.append(event(lambda t, x, s=s: s * x[m.V] + eps_v, -1))
            kinds.append("y0")
        sel = t_eval[(t_eval > t0) & (t_eval <= t_end)]
        from scipy.integrate import solve_ivp  # 0.7 s to import: the reference only

        sol = solve_ivp(
            fun,
            (t0, t_end),
            x,
            method=method,
            t_eval=sel,
            rtol=rtol,
            atol=atol,
            max_step=max_step,
            events=events,
        )
        if sol.status < 0:
            raise RuntimeError(f"reference solver failed: {sol.message}")
        if len(sol.t):
            out_t.append(sol.t)
            out_x.append(sol.y)
        if sol.status == 0:
            break
        hit = next(i for i, te in enumerate(sol.t_events) if te.size)
        t_hit = float(sol.t_events[hit][0])
        stalled = stalled + 1 if t_hit <= t0 else 0
        if stalled > MAX_EVENTS_WITHOUT_PROGRESS:
            raise RuntimeError(
                f"reference solver: {stalled} switching events at t = {t0:.9g} s without "
                "time advancing"
            )
        t0 = t_hit
        x = sol.y_events[hit][0].copy()
        kind = kinds[hit]
        if kind == "v+":
            x[m.V], v_mode = vmax, 1
        elif kind == "v-":
            x[m.V], v_mode = -vmax, -1
        elif kind == "v0":
            v_mode = 0
        elif kind == "y+":
            x[m.Y], y_mode = 1.0, 1
        elif kind == "y-":
            x[m.Y], y_mode = -1.0, -1
        else:
            y_mode = 0
    return np.concatenate(out_t), np.concatenate(out_x, axis=1)


def _kernels() -> tuple:
    """The compiled kernels a run steps through (numba dispatchers)."""
    return (m.run, m.refresh, m.spool_only, _chain_array)


def kernels_cached() -> bool:
    """Whether numba's on-disk cache holds every kernel of :func:`_kernels` — else the
    first use compiles them, which takes tens of seconds (the first run after install,
    or after a change to :mod:`twin.model`)."""
    from pathlib import Path

    try:
        return all(Path(k._cache._cache_file._index_path).exists() for k in _kernels())
    except AttributeError:  # a numba that keeps its cache otherwise: assume compiled
        return True


def compile_kernels() -> None:
    """Compile (or load from numba's cache) every kernel a run uses, on a tiny input."""
    valve = ValveParams(
        natural_frequency_hz=100.0,
        damping=0.7,
        stroke_time_ms=8.0,
        rated_flow_lpm=10.0,
        rated_dp_bar=70.0,
    )
    tw = Twin(valve)
    tw.reset(0.0, 70e5)
    u = np.zeros(4)
    tw.advance(u, 70e5)
    effective_command(tw, u)
    out = np.empty((4, 1))
    m.spool_only(tw.P, tw.S.copy(), u, tw.step_s, 1, out)
