"""The twin's C kernel (the FMU's C model, twin/ckernel.py) against its numba kernel and
against the variable-step reference; its build cache and the fallback to numba."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from core.channels import Circuit
from twin import ckernel
from twin import model as m
from twin.catalogue import from_catalogue
from twin.solver import Twin
from twin.valvefile import list_valves
from twin.verify import verify

#: C kernel against numba kernel, relative to each output's full scale over the run.
#: valve_model.c repeats the numba kernel's operations in the same order, compiled
#: without contraction of a*b+c (-ffp-contract=off, as numba), and sqrt is exact in
#: IEEE 754 on both: the only rounding that may differ is libm's exp (the smooth play),
#: at most an ulp a call. Measured here: 0 (bit for bit) on every catalogue valve and
#: circuit. 1e-12 allows ulp-level libm differences elsewhere and still catches any
#: change of the equations, which moves outputs by ≥ 1e-8 of full scale (see
#: tests/twin/test_fmu.py SAME_EQUATIONS_PCT_FS, a ppm change of a parameter).
SAME_KERNEL_REL_FS = 1e-12

need_c = pytest.mark.skipif(
    shutil.which("gcc") is None and shutil.which("cc") is None, reason="no C compiler"
)


def _pair(valve, circuit: Circuit, step_s: float = 100e-6, hold: bool = False) -> tuple[Twin, Twin]:
    a = Twin(valve, circuit, step_s=step_s, hold=hold)
    b = Twin(valve, circuit, step_s=step_s, kernel="auto", hold=hold)
    assert (a.backend, b.backend) == ("numba", "c")
    for t in (a, b):
        t.reset(0.0, 210e5, 2e5)
    return a, b


def _assert_same(oa: np.ndarray, ob: np.ndarray) -> None:
    scale = np.maximum(np.abs(oa).max(axis=0), 1e-30)
    worst = float((np.abs(oa - ob) / scale).max())
    assert worst <= SAME_KERNEL_REL_FS, worst


@need_c
@pytest.mark.parametrize("hold", [False, True], ids=["first-order-hold", "dac-hold"])
@pytest.mark.parametrize("valve_id", [p.stem for p in list_valves()])
def test_c_kernel_gives_the_numba_kernels_samples_in_every_circuit(valve_id, hold):
    valve = from_catalogue(valve_id)
    rng = np.random.default_rng(7)
    n = 6000
    k = np.arange(n)
    # a random walk through the whole stroke and past the stops (the play, the velocity
    # limit and the stops all switch), a varying supply, the load valve moving
    u = np.clip(np.cumsum(rng.normal(0.0, 0.03, n)), -1.2, 1.2)
    ps = 210e5 + 20e5 * np.sin(k / 150.0)
    for circuit in Circuit:
        a, b = _pair(valve, circuit, hold=hold)
        load = 0.5 + 0.5 * np.sin(k / 300.0) if circuit is Circuit.LOAD else None
        oa = a.advance(u, ps, 2e5, decim=2, load=load)
        ob = b.advance(u, ps, 2e5, decim=2, load=load)
        assert oa.shape == ob.shape == (n // 2, m.NOUT)
        _assert_same(oa, ob)
        np.testing.assert_allclose(b.S, a.S, rtol=SAME_KERNEL_REL_FS, atol=0)
        assert b.P[m.LOAD_OPEN] == a.P[m.LOAD_OPEN]


@need_c
def test_c_kernel_follows_live_changes_and_step_sizes(servo):
    """Parameters, circuit, a stuck spool (P edited in place) and the step size changed
    between blocks, as the served twin does: the two kernels stay together."""
    a, b = _pair(servo, Circuit.FLOW)
    rng = np.random.default_rng(3)
    outs: list[tuple[np.ndarray, np.ndarray]] = []
    for i, step_s in enumerate((100e-6, 50e-6, 25e-6, 100e-6)):
        u = np.clip(0.3 * np.sin(np.arange(800) / 40.0) + rng.normal(0, 0.01, 800), -1, 1)
        for t in (a, b):
            t.step_s = step_s
            if i == 1:
                t.set_circuit(Circuit.LOAD)
            if i == 2:
                t.P[m.VMAX] = 0.0  # the twin device's spool_stuck fault
                t.S[m.V] = 0.0
            if i == 3:
                t.set_valve(from_catalogue("moog-d661-20"))
        outs.append((a.advance(u, 180e5, 1e5), b.advance(u, 180e5, 1e5)))
    for oa, ob in outs:
        _assert_same(oa, ob)


@need_c
def test_fixed_step_c_kernel_within_half_a_percent_of_the_variable_step_reference(servo):
    """The real-time solver's check (tests/twin/test_twin_solver.py) holds on the C
    kernel: every verify scenario within 0.5 % FS of the Radau reference at 100 µs."""
    result = verify(servo, step_s=100e-6, kernel="auto")
    for s in result["scenarios"]:
        assert s["max_error_pct_fs"] < 0.5, s


def test_numba_is_the_fallback_without_a_compiler(monkeypatch, tmp_path, servo):
    monkeypatch.setenv("VALVEBENCH_KERNEL_CACHE", str(tmp_path))
    monkeypatch.setenv("CC", "no-such-compiler-here")
    monkeypatch.setattr(ckernel, "_loaded", None)
    monkeypatch.setattr(ckernel, "_tried", False)
    assert Twin(servo, kernel="auto").backend == "numba"
    monkeypatch.setattr(ckernel, "_tried", False)
    monkeypatch.setenv("VALVEBENCH_KERNEL", "c")
    with pytest.raises(ckernel.KernelError, match="no-such-compiler-here"):
        Twin(servo, kernel="auto")
    monkeypatch.setenv("VALVEBENCH_KERNEL", "numba")
    assert Twin(servo, kernel="auto").backend == "numba"
    monkeypatch.setenv("VALVEBENCH_KERNEL", "fortran")
    with pytest.raises(ValueError, match="VALVEBENCH_KERNEL"):
        Twin(servo, kernel="auto")


@need_c
def test_the_library_is_built_once_and_then_loaded_from_the_cache(monkeypatch, tmp_path):
    monkeypatch.setenv("VALVEBENCH_KERNEL_CACHE", str(tmp_path))
    monkeypatch.delenv("CC", raising=False)
    monkeypatch.delenv("VALVEBENCH_KERNEL", raising=False)
    for _ in range(2):
        monkeypatch.setattr(ckernel, "_loaded", None)
        monkeypatch.setattr(ckernel, "_tried", False)
        k = ckernel.c_kernel()
        assert k is not None and k.path.parent == tmp_path
    libs = list(tmp_path.glob("twin-kernel-*.so"))
    assert len(libs) == 1 and libs[0].stat().st_size > 0
    assert not list(tmp_path.glob(".twin-kernel-*"))  # no partial build left behind


@need_c
def test_a_parameter_the_c_kernel_does_not_map_is_refused_not_ignored(servo):
    """A slot of P the C kernel does not read (a parameter added to the numba kernel,
    not yet to twin_block.c) set non-zero: the C kernel refuses, naming it."""
    tw = Twin(servo, kernel="auto")
    tw.reset(0.0, 100e5)
    for i in ckernel.UNMAPPED_P:
        tw.P[i] = 1.0
        with pytest.raises(ValueError, match=rf"P\[{i}\].*twin_block.c"):
            tw.advance(np.zeros(4), 100e5)
        tw.P[i] = 0.0
    assert tw.advance(np.zeros(4), 100e5).shape == (4, m.NOUT)
