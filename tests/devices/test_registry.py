"""The registry of device kinds (devices/registry.py): every kind by its name and its
aliases in any case, an unknown name answered with the valid ones, its capabilities
without opening anything, and an import that loads none of the heavy libraries."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from conftest import ROOT

from devices.capabilities import Capabilities
from devices.registry import KINDS, DeviceKind, kind, rig_kind, server
from devices.rigfile import load_rig


@pytest.mark.parametrize("entry", KINDS.values(), ids=list(KINDS))
def test_every_kind_resolves_by_name_and_alias_in_any_case(entry: DeviceKind):
    for name in entry.names:
        for spelling in (name, name.upper(), name.title()):
            assert kind(spelling) is entry
    assert entry.summary and "\n" not in entry.summary


def test_the_command_line_and_rig_file_names_are_one_kind():
    assert list(KINDS) == ["twin", "can", "nidaq", "canopen"]
    assert kind("CiA408") is KINDS["canopen"] and server("canopen") is KINDS["canopen"]
    assert KINDS["canopen"].valve_bus and KINDS["canopen"].needs_rig
    assert kind("nidaqmx") is KINDS["nidaq"] and rig_kind("nidaq") is KINDS["nidaq"]
    assert rig_kind("nidaqmx") is KINDS["nidaq"] and rig_kind("CAN") is KINDS["can"]
    assert server("socketcand") is KINDS["can"] and server("can") is KINDS["can"]
    assert server("nidaq") is KINDS["nidaq"] and server("NIDAQmx") is KINDS["nidaq"]
    assert KINDS["twin"].rig_kind is None and not KINDS["twin"].real_rig
    assert KINDS["can"].real_rig and KINDS["nidaq"].real_rig


def test_an_unknown_kind_names_the_valid_ones():
    with pytest.raises(ValueError, match="unknown device 'labview'; devices: twin, can, nidaq"):
        kind("labview")
    with pytest.raises(ValueError, match="kinds: can, nidaqmx"):
        rig_kind("twin")  # the twin reads no rig file
    with pytest.raises(ValueError, match="protocols: socketcand, nidaqmx"):
        server("twin")


def test_every_kind_has_capabilities_and_resolvable_references():
    rig = load_rig(ROOT / "rigs" / "ni-example.yaml")
    for entry in KINDS.values():
        caps = entry.capabilities_of(rig if entry.needs_rig else None)
        assert isinstance(caps, Capabilities)
        if entry.server:
            assert callable(entry.server.serve_function())
    with pytest.raises(ValueError, match="rig file"):
        KINDS["nidaq"].capabilities_of()


PROBE = """
import json, sys
import devices.registry
print(json.dumps(sorted(m for m in sys.modules if m.split(".")[0] in
      ("numba", "scipy", "can", "nidaqmx", "grpc", "bench", "llvmlite"))))
"""


def test_importing_the_registry_loads_no_heavy_library():
    r = subprocess.run(
        [sys.executable, "-c", PROBE], capture_output=True, text=True, cwd=ROOT, timeout=120
    )
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout) == []


@pytest.mark.parametrize(
    ("argv", "attr", "expected"),
    [
        (["run", "r.yaml", "--device", "NIDAQMX"], "device", "nidaq"),
        (["validate", "r.yaml", "--device", "Can"], "device", "can"),
        (["twin", "serve", "v", "--protocol", "nidaq"], "protocol", "nidaqmx"),
        (["twin", "serve", "v", "--protocol", "can"], "protocol", "socketcand"),
        (["twin", "serve", "v"], "protocol", "socketcand"),
    ],
)
def test_the_command_line_takes_every_spelling(argv, attr, expected):
    from bench.cli import build_parser

    assert getattr(build_parser().parse_args(argv), attr) == expected
