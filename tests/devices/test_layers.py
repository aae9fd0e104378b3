"""What depends on what: the device contract and the rig drivers load neither the twin
nor its compiled kernel (numba), nor scipy; the lower layer (core) loads nothing of the
others; the procedures' registry, the pytest plugin and ``bench validate`` load neither the
kernel nor matplotlib nor scipy's optimisers — the truths (:mod:`twin.truth`), the plots
and scipy are loaded by the function that needs them (docs/architecture.md §1). Checked in
a fresh interpreter, where nothing is imported yet. (The static check of every import's
direction is tests/test_import_directions.py.)"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from conftest import ROOT

PROBE = """
import json, sys
for name in {modules!r}:
    __import__(name)
# twin.params (the rig's hydraulics, plain dataclasses) is data, not the simulator
loaded = sorted(m for m in sys.modules if m.split(".")[0] in
                ("numba", "scipy", "twin", "procedures", "bench", "llvmlite")
                and m not in ("twin", "twin.params"))
print(json.dumps(loaded))
"""


def _loaded(*modules: str) -> list[str]:
    r = subprocess.run(
        [sys.executable, "-c", PROBE.format(modules=list(modules))],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


@pytest.mark.parametrize(
    "modules",
    [
        (
            "devices.protocols",
            "devices.base",
            "devices.capabilities",
            "devices.registry",
        ),
        ("devices.can.driver", "devices.can.planning"),
        ("devices.nidaq.driver", "devices.nidaq.planning", "devices.rigfile"),
        ("core.yamlspec", "core.validate", "core.channels", "core.signals", "core.sensors"),
    ],
    ids=["device contract", "CAN driver", "NI-DAQmx driver", "core"],
)
def test_the_driver_side_never_loads_the_simulator(modules):
    assert _loaded(*modules) == []


def test_a_light_twin_module_does_not_load_the_kernel():
    """``twin.params`` (the parameters a rig's recipe validates) without numba."""
    assert _loaded("twin.params") == []


HEAVY = ("numba", "matplotlib", "scipy.optimize")

HEAVY_PROBE = """
import contextlib, io, json, sys
{code}
print(json.dumps(sorted(m for m in sys.modules if m in {heavy!r})))
"""


def _heavy_after(code: str) -> list[str]:
    r = subprocess.run(
        [sys.executable, "-c", HEAVY_PROBE.format(code=code, heavy=HEAVY)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.splitlines()[-1])


@pytest.mark.parametrize(
    "code",
    [
        "import procedures\nfrom procedures import PROCEDURES",
        "import bench.pytest_plugin",
        "from bench.cli import main\n"
        "with contextlib.redirect_stdout(io.StringIO()):\n"
        "    assert main(['validate', 'recipes/acceptance.yaml', '--json']) == 0",
    ],
    ids=["procedures", "pytest plugin", "bench validate"],
)
def test_the_light_side_leaves_the_kernel_plots_and_optimisers_unloaded(code):
    assert _heavy_after(code) == []


def test_a_truth_loads_the_twin_when_asked():
    """The probe sees the kernel once a truth is computed (it is not blind)."""
    code = (
        "from procedures import PROCEDURES\nfrom twin.params import ValveParams\n"
        "PROCEDURES['leakage'].true_value('leakage_null_lpm', ValveParams(), 70.0)"
    )
    assert "numba" in _heavy_after(code)
