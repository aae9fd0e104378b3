"""The exported FMU run under FMPy, beside the numba twin and the variable-step reference.

``bench twin verify VALVE --fmu FILE.fmu`` (:func:`verify_fmu`): every verify scenario
(:func:`twin.verify.scenarios`) runs in the FMU, in the numba twin and in the reference
from the same settled state; the FMU's error against the reference must be within
:data:`REFERENCE_LIMIT_PCT_FS` (as for the numba twin) and against the numba twin within
:data:`PYTHON_LIMIT_PCT_FS`, both in % of full scale (spool: stroke; pressures: supply;
flows: rated flow, as :mod:`twin.verify`).

:func:`equivalence` holds the two implementations of the equations together: the verify
scenarios and :data:`EXTRA_CASES` (load, leakage and isolated circuits, a load change
mid-run), FMU against numba twin only.

The FMU is driven as a HiL target drives it: the command sampled at each communication
point and set before the doStep, which holds it to the next (a DAC's zero-order hold, the
twin's ``hold`` mode), outputs read after. :func:`equivalence` takes one doStep per
internal step; :func:`verify_fmu` one per :data:`VERIFY_COMMUNICATION_S` (a 1 kHz HiL
master), the reference integrating the same held command — the error is the solvers',
the hold being the input's.
"""

from __future__ import annotations

import logging
import math
import shutil
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from ctypes import byref, c_bool, c_double, c_uint32
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from core.channels import Circuit
from core.signals import SignalRange

from .. import model as m
from ..model import BAR, LPM
from ..params import RigHydraulics, ValveParams
from ..solver import DEFAULT_STEP_S, Twin, reference
from ..verify import scenarios
from .variables import CIRCUITS

log = logging.getLogger(__name__)

#: the FMU against the variable-step reference: the numba twin's own limit (docs)
REFERENCE_LIMIT_PCT_FS = 0.5
#: the FMU against the numba twin on the same command samples
PYTHON_LIMIT_PCT_FS = 0.1
#: verify --fmu's communication step: the command sampled and held at 1 kHz, as a HiL
#: master's DAC (the held reference integrates piece by piece, one piece a sample)
VERIFY_COMMUNICATION_S = 1e-3
#: the outputs compared, SI name → FMU name and the factor from the FMU's unit to SI
OUTPUTS = {
    "y": ("x_s", 0.01),
    "p_a": ("p_A", BAR),
    "p_b": ("p_B", BAR),
    "q_meter": ("Q_a", LPM),
    "q_tank": ("Q_t", LPM),
}
#: the FMU's circuit codes → the kernel's circuit (isolated: closed ports, no supply)
KERNEL_CIRCUIT = {
    0: Circuit.BLOCKED,
    1: Circuit.FLOW,
    2: Circuit.BLOCKED,
    3: Circuit.LEAKAGE,
    4: Circuit.LOAD,
}
FMU_CODE = {Circuit.FLOW: 1, Circuit.BLOCKED: 2, Circuit.LEAKAGE: 3, Circuit.LOAD: 4}


#: every output the runner reads, by FMU name
ALL_OUTPUTS: tuple[str, ...] = tuple(name for name, _ in OUTPUTS.values())


@dataclass(frozen=True)
class Case:
    """A command history ``command(t)`` (relative) of ``duration_s`` in the FMU circuit
    ``circuit`` (0 isolated … 4 load), from rest at ``start``; ``load(t)``: the load
    restriction's opening (None: open)."""

    name: str
    circuit: int
    duration_s: float
    command: Callable[[np.ndarray], np.ndarray]
    start: float = 0.0
    load: Callable[[np.ndarray], np.ndarray] | None = None


def verify_cases(valve: ValveParams) -> list[Case]:
    """The verify scenarios (:func:`twin.verify.scenarios`) as cases."""
    return [
        Case(s.name, FMU_CODE[s.circuit], s.duration_s, s.command, s.start)
        for s in scenarios(valve)
    ]


def _load_steps(t: np.ndarray) -> np.ndarray:
    return np.where(t < 0.05, 0.3, 0.8)


#: beyond the verify scenarios: the circuits they do not cover
EXTRA_CASES = (
    Case("load_sine", 4, 0.1, lambda t: 0.6 * np.sin(2 * np.pi * 20 * t), load=_load_steps),
    Case("leakage_ramp", 3, 0.2, lambda t: -0.05 + 0.5 * t, start=-0.05),
    Case("isolated_step", 0, 0.05, lambda t: np.full_like(t, 0.5)),
)


def full_scale(valve: ValveParams, supply_pa: float) -> dict[str, float]:
    """Full scale of each compared output (SI), as :func:`twin.verify.run_scenario`."""
    q = valve.rated_flow_lpm * LPM
    return {"y": 1.0, "p_a": supply_pa, "p_b": supply_pa, "q_meter": q, "q_tank": q}


def error_pct_fs(
    a: dict[str, np.ndarray], b: dict[str, np.ndarray], fs: dict[str, float]
) -> tuple[float, float, str]:
    """(max, RMS of the worst channel, worst channel) of ``a − b`` in % of full scale;
    infinite if anything is not finite."""
    worst = (0.0, 0.0, "")
    for ch, scale in fs.items():
        err = (np.asarray(a[ch]) - np.asarray(b[ch])) / scale * 100.0
        if not np.all(np.isfinite(err)):
            return math.inf, math.inf, ch
        mx = float(np.max(np.abs(err)))
        if mx >= worst[0]:
            worst = (mx, float(np.sqrt(np.mean(err**2))), ch)
    return worst


class FmuSession:
    """An FMU under FMPy's low-level API, instantiated once and reset between runs.

    ``logger(status, category, message)`` receives the FMU's log messages (default: the
    module's logger)."""

    def __init__(
        self, path: str | Path, logger: Callable[[int, str, str], None] | None = None
    ) -> None:
        from fmpy import extract, read_model_description

        self.path = str(path)
        self.md = read_model_description(self.path)
        self.fmi = int(self.md.fmiVersion[0])
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.start = {v.name: v.start for v in self.md.modelVariables}
        self.messages: list[tuple[int, str, str]] = []
        self._logger = logger
        self.dir = extract(self.path)
        try:
            self.fmu = self._instantiate()
        except Exception:
            shutil.rmtree(self.dir, ignore_errors=True)
            raise
        self._initialised = False

    def _log(self, status: int, category: bytes, message: bytes) -> None:
        entry = (int(status), category.decode(), message.decode(errors="replace"))
        self.messages.append(entry)
        if self._logger:
            self._logger(*entry)
        else:
            log.log(logging.ERROR if status >= 3 else logging.INFO, "FMU: %s", entry[2])

    def _instantiate(self) -> Any:
        kw = {
            "guid": self.md.guid,
            "unzipDirectory": self.dir,
            "modelIdentifier": self.md.coSimulation.modelIdentifier,
            "instanceName": "valvebench",
        }
        if self.fmi == 2:
            from fmpy import calloc, free
            from fmpy.fmi2 import (
                FMU2Slave,
                fmi2CallbackAllocateMemoryTYPE,
                fmi2CallbackFreeMemoryTYPE,
                fmi2CallbackFunctions,
                fmi2CallbackLoggerTYPE,
            )
            from fmpy.logging import addLoggerProxy

            fmu = FMU2Slave(**kw)
            cb = fmi2CallbackFunctions()
            cb.logger = fmi2CallbackLoggerTYPE(
                lambda env, name, st, cat, msg: self._log(st, cat, msg)
            )
            cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
            cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
            addLoggerProxy(byref(cb))  # FMPy's C proxy formats the message (a format string)
            self._callbacks = cb  # kept alive as long as the instance
            fmu.instantiate(callbacks=cb)
            self._set_real = fmu.fmi2SetReal
            self._get_real = fmu.fmi2GetReal
        else:
            from fmpy.fmi3 import FMU3Slave

            fmu = FMU3Slave(**kw)
            fmu.instantiate(logMessage=lambda env, st, cat, msg: self._log(st, cat, msg))
        return fmu

    # ---- typed access by name --------------------------------------------------------------
    def set(self, **values: float | int | bool) -> None:
        """Set variables by name (reals, integers, booleans)."""
        for name, value in values.items():
            vr = [self.vr[name]]
            if isinstance(value, bool):
                self.fmu.setBoolean(vr, [value])
            elif isinstance(value, int):
                (self.fmu.setInteger if self.fmi == 2 else self.fmu.setInt32)(vr, [value])
            else:
                (self.fmu.setReal if self.fmi == 2 else self.fmu.setFloat64)(vr, [float(value)])

    def get(self, *names: str) -> list[float]:
        """Real variables by name."""
        vrs = [self.vr[n] for n in names]
        return list((self.fmu.getReal if self.fmi == 2 else self.fmu.getFloat64)(vrs))

    def initialize(self, **values: float | int | bool) -> None:
        """Back to the instantiated state (reset after a run), set ``values``, initialise:
        the FMU settles at those inputs."""
        if self._initialised:
            self.fmu.reset()
        self.set(**values)
        if self.fmi == 2:
            self.fmu.setupExperiment(startTime=0.0)
            self.fmu.enterInitializationMode()
        else:
            self.fmu.enterInitializationMode(startTime=0.0)
        self.fmu.exitInitializationMode()
        self._initialised = True

    def run(
        self,
        u: np.ndarray,
        h: float,
        load: np.ndarray | None = None,
        outputs: tuple[str, ...] = ALL_OUTPUTS,
        from_step: int = 0,
    ) -> dict[str, np.ndarray]:
        """One doStep of ``h`` per command sample ``u`` (signal units; set before the
        step), the first at t = ``from_step``·h; the outputs after each step, by FMU name."""
        n = len(u)
        vr_u = (c_uint32 * 1)(self.vr["u"])
        vr_load = (c_uint32 * 1)(self.vr["load"])
        vr_out = (c_uint32 * len(outputs))(*[self.vr[o] for o in outputs])
        val = (c_double * 1)()
        got = (c_double * len(outputs))()
        rows = np.empty((n, len(outputs)))
        comp = self.fmu.component
        if self.fmi == 2:
            set_real, get_real = self.fmu.fmi2SetReal, self.fmu.fmi2GetReal
        else:
            set_real = lambda c, vr, k, v: self.fmu.fmi3SetFloat64(c, vr, k, v, k)  # noqa: E731
            get_real = lambda c, vr, k, v: self.fmu.fmi3GetFloat64(c, vr, k, v, k)  # noqa: E731
            flags = [c_bool(), c_bool(), c_bool()]
            last = c_double()
        for k in range(n):
            val[0] = u[k]
            set_real(comp, vr_u, 1, val)
            if load is not None:
                val[0] = load[k]
                set_real(comp, vr_load, 1, val)
            if self.fmi == 2:
                self.fmu.fmi2DoStep(comp, (from_step + k) * h, h, 1)
            else:
                self.fmu.fmi3DoStep(
                    comp,
                    (from_step + k) * h,
                    h,
                    True,
                    byref(flags[0]),
                    byref(flags[1]),
                    byref(flags[2]),
                    byref(last),
                )
            get_real(comp, vr_out, len(outputs), got)
            rows[k] = got[:]
        return {o: rows[:, i] for i, o in enumerate(outputs)}

    def rig(self) -> RigHydraulics:
        """The rig hydraulics the FMU was exported with (its parameters' start values)."""
        import dataclasses

        names = [f.name for f in dataclasses.fields(RigHydraulics)]
        return RigHydraulics(**{n: float(self.start[n]) for n in names})

    def close(self) -> None:
        try:
            self.fmu.terminate()
        except Exception:  # terminating an instance in error is allowed to fail
            pass
        self.fmu.freeInstance()
        shutil.rmtree(self.dir, ignore_errors=True)


@contextmanager
def fmu_session(
    path: str | Path, logger: Callable[[int, str, str], None] | None = None
) -> Iterator[FmuSession]:
    """:class:`FmuSession` that is freed (and its extracted folder removed) on exit."""
    s = FmuSession(path, logger)
    try:
        yield s
    finally:
        s.close()


# ---- one case, three ways ------------------------------------------------------------------
@dataclass
class Inputs:
    """A case's samples, one per communication step of ``h`` [s]: times ``t`` (the steps'
    ends), the command as the FMU gets it at each step's start (``u_signal``) and as the
    numba twin gets the same value (``u``, relative: the signal scaled back as the FMU
    scales it), load openings; both hold each sample over its step."""

    t: np.ndarray
    u: np.ndarray
    u_signal: np.ndarray
    start: float
    start_signal: float
    load: np.ndarray | None
    h: float


def case_inputs(case: Case, h: float, signal: SignalRange) -> Inputs:
    n = max(1, round(case.duration_s / h))
    t = (np.arange(n) + 1) * h
    u_sig = np.asarray(signal.from_relative(case.command(t - h)), dtype=float)
    start_sig = float(signal.from_relative(case.start))
    back = lambda s: np.clip(signal.to_relative(s), -1.0, 1.0)  # noqa: E731
    load = None if case.load is None else np.clip(case.load(t - h), 0.0, 1.0)
    return Inputs(t, back(u_sig), u_sig, float(back(start_sig)), start_sig, load, h)


def twin_for(
    valve: ValveParams, case: Case, step_s: float, rig: RigHydraulics, supply_pa: float, inp: Inputs
) -> tuple[Twin, float]:
    """The numba twin of a case, settled as the FMU settles (load opening included);
    returns it and its supply pressure [Pa] (the tank's when isolated)."""
    twin = Twin(valve, KERNEL_CIRCUIT[case.circuit], rig, step_s=step_s, hold=True)
    ps = 0.0 if case.circuit == 0 else supply_pa
    if inp.load is not None:
        twin.P[m.LOAD_OPEN] = inp.load[0]
    twin.reset(inp.start, ps, 0.0)
    return twin, ps


def substeps(inp: Inputs, step_s: float) -> int:
    """Internal steps a communication step takes: as many equal ones as keep each within
    ``step_s`` (the FMU's doStep)."""
    return max(1, math.ceil(inp.h / step_s - 1e-6))


def python_trace(twin: Twin, ps: float, inp: Inputs) -> dict[str, np.ndarray]:
    """The numba twin's run of the case (SI outputs at the communication points), each
    sample held over its communication step in equal internal steps, as the FMU does."""
    sub = substeps(inp, twin.step_s)
    base = twin.step_s
    twin.step_s = inp.h / sub
    try:
        load = None if inp.load is None else np.repeat(inp.load, sub)
        rows = twin.advance(np.repeat(inp.u, sub), ps, 0.0, decim=sub, load=load)
    finally:
        twin.step_s = base
    return {c: rows[:, i] for i, c in enumerate(m.OUT_COLUMNS)}


def held_reference(twin: Twin, ps: float, inp: Inputs) -> dict[str, np.ndarray]:
    """The variable-step reference on the held command the FMU gets (SI outputs at the
    communication points)."""
    return reference(twin, inp.t, inp.u, ps).columns


def fmu_trace(
    session: FmuSession, case: Case, step_s: float, supply_bar: float, inp: Inputs
) -> dict[str, np.ndarray]:
    """The FMU's run of the case (SI outputs)."""
    init: dict[str, Any] = {
        "step_us": step_s * 1e6,
        "circuit": case.circuit,
        "supply_pressure_bar": supply_bar,
        "tank_pressure_bar": 0.0,
        "u": inp.start_signal,
        "load": 1.0 if inp.load is None else float(inp.load[0]),
    }
    session.initialize(**init)
    got = session.run(inp.u_signal, inp.h, inp.load)
    return {ch: got[name] * factor for ch, (name, factor) in OUTPUTS.items()}


def equivalence(
    valve: ValveParams,
    session: FmuSession,
    signal: SignalRange,
    step_s: float = DEFAULT_STEP_S,
    cases: list[Case] | None = None,
) -> list[dict[str, Any]]:
    """FMU against numba twin on every verify scenario and :data:`EXTRA_CASES`: per case
    the worst error in % FS and its channel."""
    rig = session.rig()
    supply_bar = valve.rated_dp_bar
    out = []
    for case in cases if cases is not None else [*verify_cases(valve), *EXTRA_CASES]:
        inp = case_inputs(case, step_s, signal)
        twin, ps = twin_for(valve, case, step_s, rig, supply_bar * BAR, inp)
        py = python_trace(twin, ps, inp)
        fm = fmu_trace(session, case, step_s, supply_bar, inp)
        mx, rms, ch = error_pct_fs(fm, py, full_scale(valve, supply_bar * BAR))
        out.append(
            {
                "name": case.name,
                "circuit": CIRCUITS[case.circuit],
                "max_error_pct_fs": mx,
                "rms_error_pct_fs": rms,
                "worst_channel": ch,
                "steps": len(inp.t),
            }
        )
    return out


def verify_fmu(
    valve: ValveParams,
    fmu: str | Path,
    signal: SignalRange,
    step_s: float = DEFAULT_STEP_S,
) -> dict[str, Any]:
    """``bench twin verify --fmu``: validation, then every verify scenario in the FMU, the
    numba twin and the reference. JSON-ready; ``passed`` when FMPy's validation finds
    nothing and every scenario is within both limits."""
    from fmpy.validation import validate_fmu

    problems = validate_fmu(str(fmu))
    results = []
    t0 = time.monotonic()
    with fmu_session(fmu) as session:
        rig = session.rig()
        supply_bar = valve.rated_dp_bar
        fs = full_scale(valve, supply_bar * BAR)
        for sc, case in zip(scenarios(valve), verify_cases(valve), strict=True):
            inp = case_inputs(case, max(step_s, VERIFY_COMMUNICATION_S), signal)
            twin, ps = twin_for(valve, case, step_s, rig, supply_bar * BAR, inp)
            ref = held_reference(twin, ps, inp)
            py = python_trace(twin, ps, inp)
            fm = fmu_trace(session, case, step_s, supply_bar, inp)
            py_ref = error_pct_fs(py, ref, fs)
            fm_ref = error_pct_fs(fm, ref, fs)
            fm_py = error_pct_fs(fm, py, fs)
            log.info(
                "verify --fmu %s: FMU vs reference %.3g %% FS, vs numba %.3g %% FS",
                case.name,
                fm_ref[0],
                fm_py[0],
            )
            results.append(
                {
                    "name": case.name,
                    "circuit": sc.circuit.value,
                    "max_error_pct_fs": py_ref[0],
                    "rms_error_pct_fs": py_ref[1],
                    "worst_channel": py_ref[2],
                    "duration_s": sc.duration_s,
                    "fmu_max_error_pct_fs": fm_ref[0],
                    "fmu_rms_error_pct_fs": fm_ref[1],
                    "fmu_worst_channel": fm_ref[2],
                    "fmu_vs_python_max_error_pct_fs": fm_py[0],
                    "fmu_vs_python_worst_channel": fm_py[2],
                }
            )
        fmi = session.md.fmiVersion
    worst_ref = float(max(r["fmu_max_error_pct_fs"] for r in results))
    worst_py = float(max(r["fmu_vs_python_max_error_pct_fs"] for r in results))
    return {
        "fmu": str(fmu),
        "fmi": fmi,
        "step_us": round(step_s * 1e6, 6),
        "validation": problems,
        "scenarios": results,
        "worst_fmu_error_pct_fs": worst_ref,
        "worst_fmu_vs_python_pct_fs": worst_py,
        "limits_pct_fs": {"reference": REFERENCE_LIMIT_PCT_FS, "python": PYTHON_LIMIT_PCT_FS},
        "passed": not problems
        and worst_ref <= REFERENCE_LIMIT_PCT_FS
        and worst_py <= PYTHON_LIMIT_PCT_FS,
        "wall_s": time.monotonic() - t0,
    }
