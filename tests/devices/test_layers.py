"""What depends on what: the device contract and the rig drivers load neither the twin
nor its compiled kernel (numba), nor scipy; the lower layer (core) loads nothing of the
others. Checked in a fresh interpreter, where nothing is imported yet."""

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
