"""The twin as an FMI co-simulation FMU: ``bench twin export`` and ``verify --fmu``.

FMPy is the client throughout (its low-level API, or ``simulate_fmu`` alone where the
test is what a user of the FMU sees); the references are the numba twin and the
variable-step reference solver. Speed is the benchmark's business (benchmarks/fmu_speed.py).
"""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import zipfile
from pathlib import Path

import numpy as np
import pytest

fmpy = pytest.importorskip("fmpy")

from conftest import ROOT, bench, need  # noqa: E402
from fmpy import simulate_fmu  # noqa: E402
from fmpy.fmi1 import FMICallException  # noqa: E402
from fmpy.validation import validate_fmu  # noqa: E402

from core.channels import Circuit  # noqa: E402
from core.signals import SignalRange  # noqa: E402
from devices.rig import default_sensors  # noqa: E402
from twin import model as m  # noqa: E402
from twin.catalogue import from_catalogue  # noqa: E402
from twin.fmu import export_valve  # noqa: E402
from twin.fmu.check import (  # noqa: E402
    EXTRA_CASES,
    Case,
    equivalence,
    error_pct_fs,
    fmu_session,
    full_scale,
)
from twin.fmu.driver import build_driver, run_driver, unpack_binary  # noqa: E402
from twin.model import BAR  # noqa: E402
from twin.response import step_time  # noqa: E402
from twin.solver import Twin  # noqa: E402
from twin.valvefile import list_valves, load_valve  # noqa: E402

# one worker builds this module's shared runs once (pyproject: --dist loadgroup)
pytestmark = pytest.mark.xdist_group("fmu")

FITTED = ROOT / "tests" / "data" / "fitted-servo-40.yaml"
VALVES = [p.stem for p in list_valves()] + [str(FITTED)]

#: FMU against numba twin, % FS. The C model repeats the kernel's operations in the same
#: order, so they agree to the last bits: what differs is the outputs' unit conversions
#: (x_s in %, bar, l/min: a few ulp, measured ≤ 1e-12 % FS). A change of one part per
#: million in any of the kernel's packed parameters moves some verify scenario by at
#: least 1.7e-8 % FS (the smooth play's shape constant, the weakest; most move 1e-6 …
#: 5e-5), so this catches drift of either implementation at the ppm level with a margin
#: of 100 above the rounding seen.
SAME_EQUATIONS_PCT_FS = 1e-10


def valve_id(ref: str) -> str:
    return Path(ref).stem


@pytest.fixture(scope="module")
def fmus(tmp_path_factory) -> dict[tuple[str, int], Path]:
    """Every catalogue valve and the fitted valve file as FMI 2 FMUs, the servovalve and
    the fitted file as FMI 3 too."""
    d = tmp_path_factory.mktemp("fmus")
    out = {}
    for ref in VALVES:
        for fmi in (2, 3) if ref in ("example-servo-40", str(FITTED)) else (2,):
            path = d / f"{valve_id(ref)}-{fmi}.fmu"
            export_valve(ref, path, sensors=default_sensors(), fmi=fmi)
            out[valve_id(ref), fmi] = path
    return out


def signal_of(ref: str) -> SignalRange:
    return SignalRange.from_dict(load_valve(ref).signal)


# ---- the export ----------------------------------------------------------------------------
def test_export_json_contract_and_archive(fmus, tmp_path):
    for fmi in (2, 3):
        target = tmp_path / f"servo{fmi}.fmu"
        r = bench("twin", "export", "example-servo-40", "--fmi", fmi, "-o", target, "--json")
        assert r.returncode == 0, r.stderr
        doc = json.loads(r.stdout)
        assert set(doc) == {"fmu", "fmi", "valve", "guid", "platforms", "sources"}
        assert doc["fmi"] == f"{fmi}.0" and doc["valve"] == "example-servo-40"
        assert doc["platforms"] == ["linux64"] and doc["sources"] is True
        assert doc["guid"].startswith("{") and Path(doc["fmu"]) == target
        names = set(zipfile.ZipFile(target).namelist())
        binary = "linux64" if fmi == 2 else "x86_64-linux"
        assert f"binaries/{binary}/vb_example_servo_40.so" in names
        assert {"modelDescription.xml", "sources/valve_model.c", "sources/fmu_config.h"} <= names
        assert (fmi == 3) == ("sources/buildDescription.xml" in names)
        # the same valve and sources: the same GUID (a hash of the content)
        md = fmpy.read_model_description(str(fmus["example-servo-40", fmi]))
        assert md.guid == doc["guid"]


@pytest.mark.parametrize("fmi", [2, 3])
def test_model_description_carries_the_variable_contract(fmus, fmi):
    md = fmpy.read_model_description(str(fmus["example-servo-40", fmi]))
    v = {x.name: x for x in md.modelVariables}
    for name in ("u", "supply_pressure_bar", "tank_pressure_bar", "load"):
        assert v[name].causality == "input" and v[name].start is not None
    assert v["circuit"].causality == "input" and v["circuit"].type in ("Integer", "Int32")
    outputs = {"x_s", "Q_a", "Q_t", "p_A", "p_B", "p_P", "p_T"}
    signals = {"x_s_signal", "Q_a_signal", "p_A_signal", "p_B_signal"}
    assert {x.name for x in md.modelVariables if x.causality == "output"} == outputs | signals
    units = {"u": "V", "x_s": "%", "Q_a": "l/min", "Q_t": "l/min", "p_A": "bar", "p_B": "bar"}
    units |= {"x_s_signal": "V", "Q_a_signal": "V", "p_A_signal": "mA", "p_B_signal": "mA"}
    for name, unit in units.items():
        assert v[name].unit == unit, name
    assert {u.name for u in md.unitDefinitions} >= set(units.values())
    assert all(x.description for x in md.modelVariables)
    # §5 parameters by name; the input side tunable, the geometry fixed
    for name in ("null_bias_pct", "hysteresis_pct", "threshold_pct", "leakage_lpm"):
        assert (v[name].causality, v[name].variability) == ("parameter", "tunable")
    for name in ("rated_flow_lpm", "overlap_pa_pct", "overlap_bt_pct", "flow_ratio_b"):
        assert (v[name].causality, v[name].variability) == ("parameter", "fixed")
    assert (
        float(v["natural_frequency_hz"].start)
        == from_catalogue("example-servo-40").natural_frequency_hz
    )
    assert v["fault_spool_stuck"].causality == v["fault_sensor_dropout"].causality == "input"
    assert float(md.defaultExperiment.stepSize) == 1e-4
    if fmi == 3:
        assert float(md.coSimulation.fixedInternalStepSize) == 1e-4


def test_invalid_valve_file_exits_2_naming_file_line_key(tmp_path):
    text = (ROOT / "recipes" / "valves" / "example-servo-40.yaml").read_text()
    bad = tmp_path / "example-servo-40.yaml"
    bad.write_text(text.replace("rated_flow_lpm: 40", "rated_flow_lpm: -40"))
    line = next(i for i, t in enumerate(bad.read_text().splitlines(), 1) if "rated_flow_lpm" in t)
    r = bench("twin", "export", bad, "-o", tmp_path / "x.fmu")
    assert r.returncode == 2
    assert f"{bad}:{line}: rated_flow_lpm" in r.stderr.replace("\n", "")
    assert not (tmp_path / "x.fmu").exists()
    r = bench("twin", "export", "example-servo-40", "--twin-set", "damping=0", "-o", "x.fmu")
    assert r.returncode == 2 and "damping" in r.stderr
    r = bench("twin", "export", "example-servo-40", "--step-us", "nan", "-o", "x.fmu")
    assert r.returncode == 2 and "--step-us" in r.stderr


def test_no_compiler_is_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.setenv("PATH", str(tmp_path))  # neither gcc nor cc
    monkeypatch.delenv("CC", raising=False)
    r = bench("twin", "export", "example-servo-40", "-o", tmp_path / "x.fmu")
    assert r.returncode == 2
    assert "no C compiler" in r.stderr and "gcc" in r.stderr


def test_a_rig_files_transducers_are_what_the_fmu_emits(tmp_path):
    """``--rig``: the signal outputs as that bench's transducers emit them — here p_A on a
    0–10 V transmitter of 0–250 bar instead of the default 4–20 mA of 0–400 bar; a bad
    rig file is exit 2 at its file, line and key."""
    text = (ROOT / "rigs" / "ni-example.yaml").read_text()
    i = text.index("  p_a:")
    j = text.index("  p_b:")
    p_a = (
        "  p_a:\n    physical: Dev1/ai2\n    terminal: differential\n"
        "    signal: {kind: voltage, min: 0, max: 10}\n    scale: {low: 0, high: 250}\n"
    )
    rig = tmp_path / "rig.yaml"
    rig.write_text(text[:i] + p_a + text[j:])
    fmu = tmp_path / "rig.fmu"
    r = bench("twin", "export", "example-servo-40", "--rig", rig, "-o", fmu, "--json")
    assert r.returncode == 0, r.stderr
    md = fmpy.read_model_description(str(fmu))
    assert {x.name: x.unit for x in md.modelVariables}["p_A_signal"] == "V"
    res = simulate_fmu(
        str(fmu),
        start_values={"u": 0.0, "circuit": 2, "supply_pressure_bar": 100.0},
        output=["p_A", "p_A_signal"],
        stop_time=0.1,
        output_interval=1e-3,
    )
    # 0–250 bar as 0–10 V: p_A [bar] / 25 (the unit conversion is exact)
    assert res["p_A_signal"][-1] == pytest.approx(res["p_A"][-1] / 25.0, rel=1e-9)
    bad = tmp_path / "bad.yaml"
    bad.write_text(text.replace("scale: {low: 0, high: 400}", "scale: {low: 0, high: .nan}", 1))
    r = bench("twin", "export", "example-servo-40", "--rig", bad, "-o", tmp_path / "b.fmu")
    assert r.returncode == 2 and "bad.yaml:" in r.stderr and "scale" in r.stderr, r.stderr


@pytest.mark.skipif(not shutil.which("readelf") or not shutil.which("nm"), reason="no binutils")
def test_the_binary_has_no_python_and_only_libc_and_libm(fmus, tmp_path):
    for fmi in (2, 3):
        lib = unpack_binary(fmus["example-servo-40", fmi], tmp_path / str(fmi)).library
        needed = subprocess.run(["readelf", "-d", lib], capture_output=True, text=True).stdout
        libs = {
            w.strip("[]")
            for line in needed.splitlines()
            if "NEEDED" in line
            for w in line.split()[-1:]
        }
        assert libs <= {"libc.so.6", "libm.so.6"}, libs
        ldd = subprocess.run(["ldd", lib], capture_output=True, text=True).stdout
        nm = subprocess.run(["nm", "-D", lib], capture_output=True, text=True).stdout
        assert "python" not in (ldd + nm).lower()
        undefined = {ln.split()[-1].split("@")[0] for ln in nm.splitlines() if " U " in ln}
        # libm's functions, the logger's formatting, and the one allocation at
        # instantiation (FMI 3; FMI 2 allocates through the importer's callbacks): no file
        # I/O, no other allocation
        allowed = {"sqrt", "exp", "pow", "ceil", "floor", "nearbyint", "vsnprintf", "strcmp"}
        allowed |= {"strncpy", "memset", "memcpy", "calloc", "free", "__stack_chk_fail"}
        assert undefined <= allowed, undefined - allowed
        exported = {ln.split()[-1] for ln in nm.splitlines() if " T " in ln}
        assert exported and all(s.startswith(f"fmi{fmi}") for s in exported)


def test_the_sources_build_alone_as_a_target_builds_them(fmus, tmp_path):
    """What a real-time target does: compile sources/ with its own compiler (strict C99)."""
    need("gcc", shutil.which("gcc"), "no gcc (Debian: apt install gcc)")
    for fmi in (2, 3):
        d = tmp_path / str(fmi)
        with zipfile.ZipFile(fmus["example-servo-40", fmi]) as zf:
            zf.extractall(d, [n for n in zf.namelist() if n.startswith("sources/")])
        src = d / "sources"
        cmd = ["gcc", "-std=c99", "-pedantic", "-Wall", "-Wextra", "-Werror", "-O2", "-c"]
        for c in sorted(src.glob("*.c")):
            r = subprocess.run(
                [*cmd, f"-I{src}", c, "-o", d / f"{c.stem}.o"], capture_output=True, text=True
            )
            assert r.returncode == 0, r.stderr


# ---- the equations: C against numba ----------------------------------------------------------
@pytest.mark.parametrize("ref", VALVES, ids=valve_id)
def test_every_valve_validates_and_its_fmu_runs_the_numba_twins_equations(fmus, ref):
    """One set of equations, two implementations: every verify scenario and the load,
    leakage and isolated circuits, FMU (FMPy) against the numba twin."""
    fmis = [f for f in (2, 3) if (valve_id(ref), f) in fmus]
    valve = from_catalogue(ref)
    for fmi in fmis:
        path = fmus[valve_id(ref), fmi]
        assert validate_fmu(str(path)) == []
        with fmu_session(path) as s:
            results = equivalence(valve, s, signal_of(ref))
        assert {r["circuit"] for r in results} == {"flow", "blocked", "load", "leakage", "isolated"}
        for r in results:
            assert r["max_error_pct_fs"] <= SAME_EQUATIONS_PCT_FS, (fmi, r)


def test_sub_stepped_spool_and_a_coarser_step_match_the_numba_twin(fmus):
    """At 500 µs every valve's spool RK4 takes sub-steps (ω·h > 0.1): step_us is the
    FMU's parameter, set before initialisation, the same in both."""
    valve = from_catalogue("moog-g771-38")
    assert m.spool_substeps(m.pack(valve, Circuit.FLOW), 500e-6) > 1
    with fmu_session(fmus["moog-g771-38", 2]) as s:
        results = equivalence(valve, s, signal_of("moog-g771-38"), step_s=500e-6)
    assert max(r["max_error_pct_fs"] for r in results) <= SAME_EQUATIONS_PCT_FS


def test_live_changes_match_the_twins_set_valve_and_set_circuit(fmus):
    """A tunable parameter and the circuit changed between steps: the state carries over
    in both (Twin.set_valve / Twin.set_circuit); both hold each sample over its step."""
    valve = from_catalogue("example-servo-40")
    sig = signal_of("example-servo-40")
    n, dt, ps = 400, 100e-6, valve.rated_dp_bar * BAR
    t = (np.arange(3 * n) + 1) * dt
    u_sig = np.asarray(sig.from_relative(0.3 * np.sin(2 * np.pi * 30 * t)))
    u = np.asarray(sig.to_relative(u_sig))
    worn = valve.replace(hysteresis_pct=1.5, threshold_pct=0.4, null_bias_pct=-0.8)
    tw = Twin(valve, Circuit.FLOW, hold=True)
    tw.reset(0.0, ps)
    rows = [tw.advance(u[:n], ps)]
    tw.set_valve(worn)
    rows.append(tw.advance(u[n : 2 * n], ps))
    tw.set_circuit(Circuit.BLOCKED)
    rows.append(tw.advance(u[2 * n :], ps))
    py = {c: np.concatenate(rows)[:, i] for i, c in enumerate(m.OUT_COLUMNS)}
    with fmu_session(fmus["example-servo-40", 2]) as s:
        s.initialize(
            u=float(sig.from_relative(0.0)), circuit=1, supply_pressure_bar=valve.rated_dp_bar
        )
        got = [s.run(u_sig[:n], dt)]
        s.set(hysteresis_pct=1.5, threshold_pct=0.4, null_bias_pct=-0.8)
        got.append(s.run(u_sig[n : 2 * n], dt, from_step=n))
        s.set(circuit=2)
        got.append(s.run(u_sig[2 * n :], dt, from_step=2 * n))
    fm = {
        "y": np.concatenate([g["x_s"] for g in got]) / 100,
        "p_a": np.concatenate([g["p_A"] for g in got]) * BAR,
        "p_b": np.concatenate([g["p_B"] for g in got]) * BAR,
        "q_meter": np.concatenate([g["Q_a"] for g in got]) * m.LPM,
        "q_tank": np.concatenate([g["Q_t"] for g in got]) * m.LPM,
    }
    assert error_pct_fs(fm, py, full_scale(valve, ps))[0] <= SAME_EQUATIONS_PCT_FS


def test_one_long_step_equals_many_short_ones(fmus):
    """doStep of 10 ms is 100 internal steps, as 100 doSteps of 100 µs at the same input;
    a communication step that is no whole number of internal steps takes as many equal
    ones as keep each within step_us, and ends exactly at t + h."""
    with fmu_session(fmus["example-servo-40", 3]) as s:
        s.initialize(u=2.5)
        s.set(u=6.0)
        s.fmu.doStep(0.0, 0.01)
        long_ = s.get("x_s", "p_A", "Q_a")
        s.initialize(u=2.5)
        s.set(u=6.0)
        short = s.run(np.full(100, 6.0), 100e-6, outputs=("x_s", "p_A", "Q_a"))
        assert long_ == [short[k][-1] for k in ("x_s", "p_A", "Q_a")]
        s.fmu.doStep(0.01, 150e-6)  # two internal steps of 75 µs
        assert s.get("time") == pytest.approx([0.01015], abs=1e-12)


# ---- against the variable-step reference --------------------------------------------------
# `bench twin verify --fmu` runs six scenarios against the held (piecewise) reference:
# 20–40 s each on 2 cores, so the full verification is in the slow tier
@pytest.mark.slow
@pytest.mark.parametrize(
    ("ref", "fmi"), [(str(FITTED), 2), ("example-servo-40", 3)], ids=["fitted-2", "servo-3"]
)
def test_verify_fmu_against_the_reference_and_the_numba_twin(fmus, ref, fmi):
    r = bench("twin", "verify", ref, "--fmu", fmus[valve_id(ref), fmi], "--json")
    assert r.returncode == 0, r.stdout + r.stderr
    doc = json.loads(r.stdout)
    assert doc["validation"] == [] and doc["passed"] is True
    assert len(doc["scenarios"]) == 6
    for sc in doc["scenarios"]:
        assert sc["fmu_max_error_pct_fs"] <= 0.5  # the numba twin's own limit (docs)
        assert sc["fmu_vs_python_max_error_pct_fs"] <= 0.1
        assert sc["max_error_pct_fs"] <= 0.5


def test_verify_fmu_refuses_what_is_not_an_fmu_of_the_twin(fmus, tmp_path):
    junk = tmp_path / "junk.fmu"
    junk.write_text("not a zip archive")
    r = bench("twin", "verify", "example-servo-40", "--fmu", junk)
    assert r.returncode == 2 and "cannot run it" in r.stderr
    r = bench("twin", "verify", "example-servo-40", "--fmu", tmp_path / "none.fmu")
    assert r.returncode == 2 and "no such file" in r.stderr


@pytest.mark.slow  # a whole verification (see above)
def test_verify_fails_a_valid_fmu_of_another_valve(fmus):
    """A valid FMU of another valve runs, and fails the comparison: exit 1."""
    r = bench("twin", "verify", "example-prop-24", "--fmu", fmus["example-servo-40", 2], "--json")
    assert r.returncode == 1 and json.loads(r.stdout)["passed"] is False


# ---- what a user of the FMU sees: FMPy alone ---------------------------------------------------
def _inputs(rows: list[tuple[float, float]]) -> np.ndarray:
    return np.array(rows, dtype=[("time", float), ("u", float)])


@pytest.mark.parametrize("ref", VALVES[:-1])
def test_fmpy_alone_shows_the_valve(fmus, ref):
    """Step of the command signal to 25 %, full signal in the flow circuit, the blocked
    ports' pressure-signal curve — simulate_fmu on the FMU, nothing of the project run."""
    path = str(fmus[ref, 2])
    vf = load_valve(ref)
    valve = from_catalogue(vf)
    sig = signal_of(ref)
    u0, u25 = float(sig.from_relative(0.0)), float(sig.from_relative(0.25))
    # step to 25 %: t90 against the catalogue's 25 % step figure, else the twin's own
    ts, stop = 0.01, 0.01 + 6 * step_time(m.pack(valve, Circuit.FLOW), 0.25, 0.9)
    res = simulate_fmu(
        path,
        start_values={"u": u0},
        input=_inputs([(0.0, u0), (ts, u0), (ts, u25), (stop, u25)]),
        output=["x_s"],
        stop_time=stop,
        output_interval=1e-4,
    )
    t, x = res["time"] - ts, res["x_s"]
    i = int(np.nonzero((t > 0) & (x >= 0.9 * 25.0))[0][0])
    t90 = t[i - 1] + (22.5 - x[i - 1]) / (x[i] - x[i - 1]) * (t[i] - t[i - 1])
    given = [s for s in vf.step_figures if s.amplitude_pct == 25 and s.to_pct == 90]
    expected = (
        given[0].time_ms * 1e-3 if given else step_time(m.pack(valve, Circuit.FLOW), 0.25, 0.9)
    )
    assert abs(t90 - expected) <= 0.03 * expected, (t90, expected)
    # full signal, flow circuit, supply at the rated drop: the rated flow
    res = simulate_fmu(
        path,
        start_values={"u": sig.max, "circuit": 1, "supply_pressure_bar": valve.rated_dp_bar},
        output=["Q_a", "x_s", "x_s_signal"],
        stop_time=0.02,
        output_interval=1e-4,
    )
    assert abs(res["Q_a"][-1] - valve.rated_flow_lpm) <= 0.01 * valve.rated_flow_lpm
    # the default spool transducer: ±125 % of stroke as ±10 V
    assert res["x_s_signal"][-1] == pytest.approx(res["x_s"][-1] / 12.5)
    # blocked ports: p_A − p_B over a slow ±10 % ramp, through null to ± supply
    lo, hi = float(sig.from_relative(-0.1)), float(sig.from_relative(0.1))
    res = simulate_fmu(
        path,
        start_values={"u": lo, "circuit": 2, "supply_pressure_bar": 100.0},
        input=_inputs([(0.0, lo), (0.5, hi)]),
        output=["u", "p_A", "p_B"],
        stop_time=0.5,
        output_interval=1e-4,
    )
    p_l = res["p_A"] - res["p_B"]
    assert p_l[0] < -95 and p_l[-1] > 95  # saturated at either end (supply 100, tank 0)
    assert np.all(np.diff(p_l) >= 0.0)  # a rising command: the load pressure rises
    # through null where the command passes the null bias, late by the half input loop a
    # rising command leaves behind and the pressure build-up's lag (≤ 0.6 % here): 1 %
    u_rel = np.asarray(sig.to_relative(res["u"]))
    assert abs(np.interp(0.0, p_l, u_rel) * 100 - valve.null_bias_pct) < 1.0
    # the same command samples in the numba twin, each held over its step as the FMU
    # holds its input, give the same curve
    tw = Twin(valve, Circuit.BLOCKED, hold=True)
    tw.reset(float(sig.to_relative(lo)), 100 * BAR)
    rows = tw.advance(u_rel[1:], 100 * BAR)
    assert (
        np.max(np.abs((rows[:, 2] - rows[:, 3]) / BAR - p_l[1:]))
        <= 100 * SAME_EQUATIONS_PCT_FS / 100
    )


# ---- bad values, faults, signals ------------------------------------------------------------
@pytest.mark.parametrize("fmi", [2, 3])
def test_out_of_range_parameter_and_nan_input_are_errors_with_a_logged_message(fmus, fmi):
    with fmu_session(fmus["example-servo-40", fmi], logger=lambda *a: None) as s:
        s.initialize()
        before = s.get("natural_frequency_hz", "u", "threshold_pct", "x_s")
        for bad, words in (
            ({"natural_frequency_hz": 2000.0}, "natural_frequency_hz = 2000 is outside 0 <"),
            ({"natural_frequency_hz": -1.0}, "natural_frequency_hz = -1 is outside"),
            ({"threshold_pct": 5.0}, "threshold_pct = 5 exceeds hysteresis_pct"),
            ({"u": math.nan}, "u = nan: not a finite number"),
            ({"supply_pressure_bar": math.inf}, "supply_pressure_bar = inf: not a finite"),
            ({"rated_flow_lpm": 30.0}, "rated_flow_lpm is a fixed parameter"),
            ({"circuit": 7}, "circuit = 7: must be 0 isolated"),
        ):
            s.messages.clear()
            with pytest.raises(FMICallException) as e:
                s.set(**bad)
            assert e.value.status == 3  # error
            assert [msg for st, cat, msg in s.messages if st == 3 and words in msg], s.messages
        assert s.get("natural_frequency_hz", "u", "threshold_pct", "x_s") == before
        s.fmu.doStep(0.0, 1e-3)  # the instance goes on, nothing non-finite in it
        assert all(math.isfinite(x) for x in s.get("x_s", "p_A", "p_B", "Q_a", "Q_t"))


@pytest.mark.parametrize("fmi", [2, 3])
def test_a_setter_call_with_one_bad_value_sets_none_of_them(fmus, fmi):
    """circuit twice, 3 then 99: an error, and the circuit is still what it was (not 3);
    a boolean call with a reference of another type leaves the stuck spool alone."""
    with fmu_session(fmus["example-servo-40", fmi], logger=lambda *a: None) as s:
        s.initialize(circuit=1)
        f, vr = s.fmu, s.vr
        set_int = f.setInteger if fmi == 2 else f.setInt32
        get_int = f.getInteger if fmi == 2 else f.getInt32
        for state in ("step", "init"):
            if state == "init":
                f.reset()
                if fmi == 2:
                    f.setupExperiment(startTime=0.0)
                    f.enterInitializationMode()
                else:
                    f.enterInitializationMode(startTime=0.0)
            circuit = list(get_int([vr["circuit"]]))
            assert circuit != [3]
            with pytest.raises(FMICallException) as e:
                set_int([vr["circuit"], vr["circuit"]], [3, 99])
            assert e.value.status == 3
            assert list(get_int([vr["circuit"]])) == circuit
            with pytest.raises(FMICallException):
                set_int([vr["fault_sensor_dropout"], vr["circuit"]], [5, -1])
            assert list(get_int([vr["fault_sensor_dropout"]])) == [0]
            with pytest.raises(FMICallException):
                f.setBoolean([vr["fault_spool_stuck"], vr["circuit"]], [True, True])
            assert list(f.getBoolean([vr["fault_spool_stuck"]])) == [False]
            u0 = s.get("u")
            with pytest.raises(FMICallException):
                (f.setReal if fmi == 2 else f.setFloat64)([vr["u"], vr["u"]], [1.0, math.nan])
            assert s.get("u") == u0


@pytest.mark.parametrize("fmi", [2, 3])
def test_a_dostep_beyond_a_million_internal_steps_is_an_error_at_once(fmus, fmi):
    """doStep(0, 1e4) at 100 µs is 1e8 internal steps (12 s of CPU): refused with a logged
    message, at once, the instance still at t = 0 and usable; 100 s (1e6 steps) is fine."""
    import time

    with fmu_session(fmus["example-servo-40", fmi], logger=lambda *a: None) as s:
        s.initialize()
        t0 = time.perf_counter()
        with pytest.raises(FMICallException) as e:
            s.fmu.doStep(0.0, 1e4)
        assert time.perf_counter() - t0 < 0.5
        assert e.value.status == 3
        assert [m for st, _, m in s.messages if st == 3 and "1000000 internal steps" in m]
        get_real = s.fmu.getReal if fmi == 2 else s.fmu.getFloat64
        assert list(get_real([0])) == [0.0]  # value reference 0: the time
        s.fmu.doStep(0.0, 100.0)
        assert list(get_real([0])) == pytest.approx([100.0])


def test_faults_stuck_spool_and_sensor_dropout(fmus):
    with fmu_session(fmus["example-prop-24", 2]) as s:  # 4–20 mA command
        sig = signal_of("example-prop-24")
        s.initialize(u=float(sig.from_relative(0.2)))
        x0 = s.get("x_s")[0]
        s.set(fault_spool_stuck=True)
        s.run(np.full(200, float(sig.from_relative(-0.5))), 1e-4)
        assert s.get("x_s")[0] == x0  # it does not move while stuck
        s.set(fault_spool_stuck=False)
        s.run(np.full(200, float(sig.from_relative(-0.5))), 1e-4, from_step=200)
        assert s.get("x_s")[0] < x0 - 10
        live = s.get("x_s_signal", "Q_a_signal", "p_A_signal", "p_B_signal")
        s.set(fault_sensor_dropout=1 + 4)  # x_s and p_A drop out
        assert s.get("x_s_signal", "Q_a_signal", "p_A_signal", "p_B_signal") == [
            0.0,
            live[1],
            0.0,
            live[3],
        ]


def test_signals_are_scaled_and_saturated(fmus):
    with fmu_session(fmus["example-servo-40", 2]) as s:
        s.initialize(u=25.0, circuit=2, supply_pressure_bar=100.0)  # 250 % of ±10 V
        x_s, x_sig, p_a, p_a_sig, p_b_sig = s.get(
            "x_s", "x_s_signal", "p_A", "p_A_signal", "p_B_signal"
        )
        # the command saturated at 100 %: the spool at its stroke, 8 V of ±125 % on ±10 V
        assert x_s == pytest.approx(100.0) and x_sig == pytest.approx(8.0)
        assert p_a_sig == pytest.approx(4.0 + 16.0 * p_a / 400.0)  # 0–400 bar as 4–20 mA
        assert p_b_sig == pytest.approx(4.0, abs=0.1)
        s.initialize(u=-10.0, circuit=0, supply_pressure_bar=100.0, tank_pressure_bar=2.0)
        assert s.get("p_P", "p_T", "p_A") == pytest.approx([2.0, 2.0, 2.0])  # isolated


# ---- no leaks, no allocation after instantiation ------------------------------------------
@pytest.mark.skipif(not shutil.which("valgrind"), reason="valgrind not installed")
def test_a_thousand_instantiate_free_cycles_with_resets_leak_nothing(fmus, tmp_path):
    """Under valgrind, driven from C: 1000 × (instantiate, initialise, steps, an
    out-of-range parameter and a NaN input, fmi*Reset, initialise, steps, free)."""
    driver = build_driver(tmp_path / "fmu_driver")
    for fmi in (2, 3):
        binary = unpack_binary(fmus["example-servo-40", fmi], tmp_path / str(fmi))
        heap = {}
        for cycles in (1, 1000):
            cmd = ["valgrind", "--leak-check=full", "--errors-for-leak-kinds=all"]
            cmd += ["--error-exitcode=9", str(driver), *binary.args("cycles", cycles, 100)]
            r = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
            assert r.returncode == 0, r.stderr[-3000:]
            doc = json.loads(r.stdout)
            assert doc == {"cycles": cycles, "errors_logged": 4 * cycles, "unexpected": 0}
            assert "All heap blocks were freed -- no leaks are possible" in r.stderr
            line = next(ln for ln in r.stderr.splitlines() if "total heap usage" in ln)
            heap[cycles] = int(line.split("usage:")[1].split("allocs")[0].replace(",", ""))
        # one allocation per cycle (the instance): none in stepping, resets or errors
        assert heap[1000] - heap[1] == 999


def test_driver_runs_without_valgrind_too(fmus, tmp_path):
    driver = build_driver(tmp_path / "fmu_driver")
    binary = unpack_binary(fmus["fitted-servo-40", 3], tmp_path / "3")
    doc = run_driver(driver, binary, "bench", 0.05)
    assert doc["unexpected"] == 0 and doc["steps"] == 500


def test_extra_cases_cover_every_circuit():
    assert {c.circuit for c in EXTRA_CASES} | {1, 2} == {0, 1, 2, 3, 4}
    assert all(isinstance(c, Case) for c in EXTRA_CASES)


# ---- the FMU and the twin device apply a command at the same instant ----------------------
@pytest.mark.slow
@pytest.mark.parametrize("fmi", [2, 3])
@pytest.mark.parametrize("rate_hz", [1000.0, 5000.0, 20000.0])
def test_the_fmu_and_the_twin_device_agree_on_a_steps_t90_within_a_sample(fmus, rate_hz, fmi):
    """A 0 → 40 % step on a sample instant, the FMU stepped once a sample (the command set
    at the edge's communication point and held) and the twin device playing the same step
    at the same rate: the spool's t90 agrees within one sample — measured within 1e-3 of a
    sample (0.4 µs): both hold the command from the edge in the same equal internal steps
    (at 20 kHz one of 50 µs, though step_us is 100), so what is left is the device's
    16-bit spool transducer. Before, the FMU ramped the command over its first internal
    step and the device over the step before the edge: +0.096 ms at 1 kHz, +0.098 ms at
    5 kHz, +0.089 ms (1.8 samples) at 20 kHz."""
    from devices.rig import RigProfile
    from devices.twin import TwinDevice
    from devices.waveforms import Steps
    from twin.phasors import first_crossing

    ref, amp, t_edge, duration = "example-servo-40", 0.4, 0.02, 0.06
    valve, sig = from_catalogue(ref), signal_of(ref)
    period = 1.0 / rate_hz
    n = round(duration * rate_hz)
    u = np.where(np.arange(n) >= round(t_edge * rate_hz), amp, 0.0)
    with fmu_session(fmus[ref, fmi]) as s:
        s.initialize(u=float(sig.from_relative(0.0)), circuit=1, supply_pressure_bar=70.0)
        got = s.run(np.asarray(sig.from_relative(u), float), period, outputs=("x_s",))
    t_fmu, y_fmu = (np.arange(n) + 1) * period, got["x_s"] / 100
    with TwinDevice(valve, RigProfile(noise=False)) as dev:
        dev.configure(Circuit.FLOW, 70.0)
        chunks = list(dev.acquire(Steps([0.0, amp], t_edge), rate_hz))
    t_dev = np.concatenate([c.t for c in chunks])
    y_dev = np.concatenate([c.data["spool"] for c in chunks])

    def t90(t, y):
        sel = t >= t_edge - 1e-12
        return first_crossing(t[sel] - t_edge, y[sel], 0.9 * amp)

    assert abs(t90(t_fmu, y_fmu) - t90(t_dev, y_dev)) < 0.01 * period


@pytest.mark.slow
def test_the_fmu_holds_a_staircase_at_a_rate_that_is_no_multiple_of_its_step(fmus):
    """A new random command every 50 µs (20 kHz) at step_us 100: the FMU's spool against
    the numba twin holding the same samples in steps of 50 µs — the same numbers — and
    the sample instants are the FMU's time exactly."""
    ref = "example-servo-40"
    valve, sig = from_catalogue(ref), signal_of(ref)
    rng = np.random.default_rng(31)
    u = rng.uniform(-0.2, 0.2, 400)
    period = 50e-6
    with fmu_session(fmus[ref, 3]) as s:  # FMI 3: time is a variable
        s.initialize(u=float(sig.from_relative(0.0)), circuit=1, supply_pressure_bar=70.0)
        got = s.run(np.asarray(sig.from_relative(u), float), period, outputs=("x_s", "time"))
    assert got["time"] == pytest.approx((np.arange(u.size) + 1) * period, abs=1e-12)
    tw = Twin(valve, Circuit.FLOW, step_s=period, hold=True)
    tw.reset(0.0, 70 * BAR)
    rows = tw.advance(np.asarray(sig.to_relative(sig.from_relative(u))), 70 * BAR)
    assert np.max(np.abs(got["x_s"] / 100 - rows[:, 0])) <= SAME_EQUATIONS_PCT_FS / 100
