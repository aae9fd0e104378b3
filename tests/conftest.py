"""Shared fixtures: twins with known parameters, and simulation helpers."""

from __future__ import annotations

import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from core.channels import Circuit
from twin.model import BAR, LPM
from twin.params import ValveParams
from twin.response import harmonic
from twin.solver import Twin


@pytest.fixture(scope="session")
def servo() -> ValveParams:
    """The catalogue's example servovalve, derived once: tests must not modify it."""
    from twin.catalogue import from_catalogue

    return from_catalogue("example-servo-40")


@pytest.fixture
def ideal_valve() -> ValveParams:
    """Symmetric zero-lap valve without input-side nonlinearities or leakage."""
    return ValveParams(
        natural_frequency_hz=120.0,
        damping=0.7,
        stroke_time_ms=8.0,
        rated_flow_lpm=40.0,
        rated_dp_bar=70.0,
    )


ROOT = Path(__file__).resolve().parents[1]

#: the parts a test may need that a machine may lack (docs/architecture.md "Fast and slow
#: tests"): where ``$VALVEBENCH_TEST_REQUIRE`` names one (CI names them all), a test
#: that lacks it fails instead of skipping
REQUIRED = {p.strip() for p in os.environ.get("VALVEBENCH_TEST_REQUIRE", "").split(",") if p}
BROWSER = shutil.which("chromium") or shutil.which("chromium-browser")
DRIVER = shutil.which("chromedriver")


def need(part: str, available: object, reason: str) -> None:
    """Skip the test, saying why, when ``part`` is not ``available`` here — or fail it
    where ``part`` is required (``$VALVEBENCH_TEST_REQUIRE``: CI installs every part, so
    a missing one is CI's defect, not a reason to pass)."""
    if available:
        return
    if part in REQUIRED:
        pytest.fail(f"{reason} — required here ($VALVEBENCH_TEST_REQUIRE)", pytrace=False)
    pytest.skip(reason)


def pytest_configure(config: pytest.Config) -> None:
    """Before any test worker starts (pytest-xdist's controller, or the one process): the
    twin's kernels compiled into numba's cache and the example servovalve's catalogue fit
    into the fit cache, once — on a fresh machine every worker, and every ``bench``
    process a test starts meanwhile, would otherwise compile them itself (a minute each)."""
    if hasattr(config, "workerinput"):  # a worker: the controller has done it
        return
    from twin.catalogue import from_catalogue
    from twin.solver import compile_kernels, kernels_cached

    if not kernels_cached():
        compile_kernels()
    from_catalogue("example-servo-40")


def pytest_runtest_setup(item: pytest.Item) -> None:
    """The parts a test's markers declare: ``browser`` needs Chromium and its driver."""
    if item.get_closest_marker("browser"):
        need(
            "chromium",
            BROWSER and DRIVER,
            "no Chromium/chromedriver here (Debian: apt install chromium chromium-driver)",
        )


#: commands that change process-wide state (signal handlers, the GIL's switch interval,
#: a Dask cluster) or read the environment at import: always in a fresh process
FRESH_PROCESS = {"run", "campaign", "ui", "serve", "can"}


def bench(*args, env=None, timeout=300, preexec=None, cwd=ROOT) -> subprocess.CompletedProcess:
    """The ``bench`` command line as a user runs it: in a fresh process where it matters
    (see FRESH_PROCESS, or with ``env``/``preexec``), else :func:`bench.cli.main` in this
    process with stdout and stderr captured — the same exit code and output, without a
    second start of Python, numpy and numba for every call."""
    words = [str(a) for a in args]
    # in this process only where relative paths mean the same (no chdir)
    here = cwd == ROOT and Path.cwd() == ROOT
    if env is None and preexec is None and here and not FRESH_PROCESS & set(words[:2]):
        return _in_process(words)
    return subprocess.run(
        [sys.executable, "-m", "bench.cli", *words],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=cwd,
        env=env,
        preexec_fn=preexec,
    )


def _in_process(words: list[str]) -> subprocess.CompletedProcess:
    import contextlib
    import io

    from bench.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(words)
    return subprocess.CompletedProcess(["bench", *words], code, out.getvalue(), err.getvalue())


def short_flow_recipe(tmp: Path, valve: str | None = None) -> Path:
    """recipes/flow.yaml with a 2 s ramp (a run of seconds), in ``tmp``; ``valve``: another
    valve (a catalogue id or a valve file) than the recipe's."""
    import yaml

    doc = yaml.safe_load((ROOT / "recipes" / "flow.yaml").read_text())
    if valve is not None:
        doc["valve"] = valve
    doc["steps"][0]["ramp_time_s"] = 2
    path = tmp / "flow-short.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def wait_until(pred, timeout: float = 10.0, what: str = "condition") -> None:
    """Poll ``pred`` every 10 ms until it holds (synchronisation without a fixed sleep)."""
    import time

    t0 = time.monotonic()
    while not pred():
        assert time.monotonic() - t0 < timeout, f"{what} not reached in {timeout:g} s"
        time.sleep(0.01)


def settle_flow(
    valve: ValveParams, u: float, supply_bar: float, circuit=Circuit.FLOW, **twin_kw
) -> Twin:
    """A twin held at command ``u`` until every state (meters included) is steady."""
    tw = Twin(valve, circuit, **twin_kw)
    tw.reset(u, supply_bar * BAR, 0.0)
    tw.hold(0.3, u, supply_bar * BAR)
    return tw


def spool_phasor(tw: Twin, amplitude: float, f: float, supply_bar: float = 70.0) -> complex:
    """y/u phasor of the full twin (hydraulics included) for a sine: settle ≥ 6 periods,
    fit 4."""
    period = 1.0 / f
    n_per = max(50, round(period / tw.step_s))
    # the command must be sampled on the twin's step grid; choose whole steps per period
    f = 1.0 / (n_per * tw.step_s)
    settle = max(6, math.ceil(0.05 * f))
    n = (settle + 4) * n_per
    t = (np.arange(n) + 1) * tw.step_s
    u = amplitude * np.sin(2 * math.pi * f * t)
    tr = tw.simulate(t, u, supply_bar * BAR)
    k = settle * n_per
    return harmonic(t[k:], tr["y"][k:], f) / harmonic(t[k:], u[k:], f), f


def per_test_rng(request: pytest.FixtureRequest) -> np.random.Generator:
    """A generator of its own for each test, seeded from the test's name: results do not
    depend on which tests ran before or in what order."""
    import zlib

    return np.random.default_rng(zlib.crc32(request.node.nodeid.encode()))


@pytest.fixture(autouse=True)
def _fresh_module_rng(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> None:
    """A test module's ``RNG`` is replaced by a fresh, per-test generator."""
    if hasattr(request.module, "RNG"):
        monkeypatch.setattr(request.module, "RNG", per_test_rng(request))


@pytest.fixture
def realtime_process():
    """Both ends of a CAN bus in this process, as ``bench twin serve`` sets its own."""
    from devices.hil.process import realtime_process as settings

    with settings():
        yield


__all__ = ["BAR", "LPM", "ROOT", "bench", "settle_flow", "spool_phasor", "wait_until"]


def synthetic_recording(action, **channels):
    """A recording of ``action``'s command, the other channels at rest (spool following
    the command, 35 bar on A and B, 70 bar supply, 40 °C), with ``channels`` given as
    arrays, scalars or callables of (t, u): synthetic data with known answers."""
    from devices.base import Recording

    t, u = action.waveform.samples(action.sample_rate_hz)
    n = t.size
    data = {
        "command": u,
        "spool": u.copy(),
        "flow": np.zeros(n),
        "p_a": np.full(n, 35.0),
        "p_b": np.full(n, 35.0),
        "p_p": np.full(n, 70.0),
        "p_t": np.zeros(n),
        "tank_flow": np.zeros(n),
        "oil_temp": np.full(n, 40.0),
    }
    for k, v in channels.items():
        v = v(t, u) if callable(v) else v
        data[k] = np.broadcast_to(np.asarray(v, float), n).copy()
    return Recording(t, data, action.sample_rate_hz, 0.0, waveform=action.waveform.describe())
