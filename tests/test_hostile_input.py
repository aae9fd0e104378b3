"""Input as a careless user and an attacker would give it: non-finite numbers, wrong
types, YAML bombs and tags, huge files and plans, a full disk, a corrupt index, rig faults
during an acquisition, every error path with --json, the HiL server's socket."""

from __future__ import annotations

import json
import math
import os
import socket
import sys
import textwrap
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from conftest import bench, wait_until
from servers import spawn, stop

ROOT = Path(__file__).resolve().parents[1]
SERVO = (ROOT / "recipes" / "valves" / "example-servo-40.yaml").read_text()


def write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


def validate_json(path: Path, *extra: str) -> dict:
    r = bench("validate", str(path), "--json", *extra)
    doc = json.loads(r.stdout)  # strict JSON, errors included
    assert r.returncode == doc.get("exit_code", 0), r.stderr
    return doc


def keyed(doc: dict) -> dict[str, str]:
    return {p["key"]: p["message"] for p in doc["problems"]}


# ---- numbers ----------------------------------------------------------------------------
def test_a_nan_pressure_limit_is_refused_and_cannot_disable_the_interlock(tmp_path):
    """``max_pressure_bar: .nan`` once validated and switched the overpressure interlock
    off; now the valve file is invalid (exit 2, its file:line:key), and the interlock
    itself trips on any comparison a NaN would pass."""
    valve = write(
        tmp_path,
        "nanvalve.yaml",
        SERVO.replace("id: example-servo-40", "id: nanvalve").replace(
            "max_pressure_bar: 350", "max_pressure_bar: .nan"
        ),
    )
    recipe = write(
        tmp_path,
        "r.yaml",
        f"""\
        recipe: 1
        name: overpressure
        valve: {valve}
        twin: {{faults: [{{kind: overpressure, at_s: 1.0, value_bar: 380}}]}}
        steps: [{{procedure: flow, ramp_time_s: 4}}]
        """,
    )
    r = bench("run", str(recipe), "--json", "--out", str(tmp_path / "runs"))
    assert r.returncode == 2
    (problem,) = json.loads(r.stdout)["problems"]
    assert problem["file"].endswith("nanvalve.yaml") and problem["line"] == 10
    assert problem["key"] == "max_pressure_bar" and "finite" in problem["message"]
    assert not (tmp_path / "runs").exists()


def test_every_non_finite_or_mistyped_number_is_named_before_anything_moves(tmp_path):
    recipe = write(
        tmp_path,
        "r.yaml",
        """\
        recipe: 1
        name: x
        valve: example-servo-40
        rig:
          supply_pressure_bar: .nan
          oil_temp_range_c: [70, 10]
          sensors: {flow: {low: "zero"}, presure: {low: 0}}
        twin:
          faults:
            - {kind: sensor_dropout, at_s: .nan, channel: flwo}
            - {kind: overpressure, at_s: 1}
        steps:
          - procedure: step
            hold_s: .inf
            limits: {t90_ms_a100: {max: .nan}}
          - procedure: flow
            ramp_time_s: 1e12
        """,
    )
    doc = validate_json(recipe)
    assert doc["status"] == "invalid" and doc["exit_code"] == 2
    got = keyed(doc)
    assert "finite" in got["rig.supply_pressure_bar"]
    assert "must be below" in got["rig.oil_temp_range_c"]  # reversed: exit 2, not precheck
    assert "must be a number, got 'zero'" in got["rig.sensors.flow.low"]
    assert "did you mean 'pressure'" not in got["rig.sensors.presure"]  # not a sensor name
    assert "unknown sensor" in got["rig.sensors.presure"]
    assert "finite" in got["twin.faults[0].at_s"]
    assert "did you mean 'flow'" in got["twin.faults[0].channel"]
    assert "value_bar" in got["twin.faults[1]"]
    assert "finite" in got["steps[0].hold_s"]
    assert "finite" in got["steps[0].limits.t90_ms_a100.max"]
    assert "1.0e+12" in got["steps[1].ramp_time_s"]  # YAML 1.1 reads 1e12 as text
    lines = {p["key"]: p["line"] for p in doc["problems"]}
    assert lines["steps[1].ramp_time_s"] == 17 and lines["twin.faults[0].channel"] == 10


def test_twin_set_values_are_checked_like_files():
    for value, words in ((".nan", "finite"), (".inf", "finite"), ("!!binary AA==", "tag")):
        r = bench("twin", "verify", "example-servo-40", "--twin-set", f"damping={value}", "--json")
        assert r.returncode == 2, value
        assert words in json.loads(r.stdout)["reason"], value


def test_validate_json_is_strict_json(tmp_path):
    r = bench("validate", "recipes/acceptance.yaml", "--json")
    assert r.returncode == 0
    doc = json.loads(r.stdout, parse_constant=lambda c: pytest.fail(f"{c} in JSON"))
    assert doc["duration_s"] > 0 and doc["record_bytes"] > 0


# ---- YAML as an attack surface ------------------------------------------------------------
def _bomb() -> str:
    text = 'recipe: 1\nname: bomb\nvalve: example-servo-40\na: &a ["lol","lol","lol","lol"]\n'
    prev = "a"
    for n in "bcdefghijk":
        text += f"{n}: &{n} [" + ",".join([f"*{prev}"] * 9) + "]\n"
        prev = n
    return text + "steps: [{procedure: flow}]\n"


@pytest.mark.parametrize(
    "name, content, words",
    [
        # 4·9¹⁰ ≈ 1.4·10¹⁰ values from half a kilobyte: refused, in bounded time and memory
        ("bomb", _bomb(), "alias bomb"),
        (
            "tag",
            "recipe: 1\nname: t\nvalve: example-servo-40\n"
            "rig: !!python/object/apply:os.system {supply_pressure_bar: 70}\n"
            "steps: [{procedure: flow}]\n",
            "the tag !!python/object/apply:os.system is not allowed",
        ),
        (
            "list tag",
            "recipe: 1\nname: t\nvalve: example-servo-40\nsteps: !!set {a: null}\n",
            "is not allowed",
        ),
        (
            "big",
            "recipe: 1\nname: big\nvalve: example-servo-40\nsteps: [{procedure: flow}]\n# "
            + "x" * 1_100_000,
            "files over 1,000,000 bytes are refused",
        ),
        ("deep", "recipe: 1\nname: x\nsteps: " + "[" * 30000 + "]" * 30000 + "\n", "deeply"),
    ],
)
def test_hostile_yaml_is_refused_cleanly(tmp_path, name, content, words):
    p = tmp_path / "r.yaml"
    p.write_text(content)
    t0 = time.monotonic()
    r = bench("validate", str(p), "--json")
    assert time.monotonic() - t0 < 60  # the bomb once took 24 s and 2.6 GB, then crashed
    assert r.returncode == 2, r.stderr
    assert words in json.loads(r.stdout)["reason"]
    assert "Traceback" not in r.stderr


def test_non_utf8_and_broken_yaml_name_their_lines(tmp_path):
    p = tmp_path / "latin1.yaml"
    p.write_bytes(b"recipe: 1\nname: Pr\xfcfung\nvalve: example-servo-40\n")
    (problem,) = validate_json(p)["problems"]
    assert problem["line"] == 2 and "not UTF-8" in problem["message"]
    p = write(
        tmp_path,
        "broken.yaml",
        """\
        recipe: 1
        name: x
        valve: example-servo-40
        steps:
          - procedure: flow
            limits: {hysteresis_pct: {max: 1.0}
          - procedure: pressure
        """,
    )
    (problem,) = validate_json(p)["problems"]
    # where the parser stopped, and where the broken flow mapping began
    assert problem["line"] == 7 and "on line 6" in problem["message"]


# ---- resource bounds ----------------------------------------------------------------------
def test_a_plan_out_of_proportion_is_refused_naming_the_step(tmp_path):
    p = write(
        tmp_path,
        "long.yaml",
        """\
        recipe: 1
        name: long
        valve: example-servo-40
        steps:
          - procedure: flow
            ramp_time_s: 2
          - procedure: step
            hold_s: 1.0e+9
        """,
    )
    r = bench("run", str(p), "--json", "--out", str(tmp_path / "runs"))
    assert r.returncode == 2
    doc = json.loads(r.stdout)
    assert {x["key"] for x in doc["problems"]} == {"steps[1]"}
    text = " ".join(x["message"] for x in doc["problems"])
    assert "more than the maximum 4.0 h" in text and "holds in memory" in text
    assert "free" in text  # 4.4 PB would not fit the disk either
    assert not (tmp_path / "runs").exists()


def test_max_duration_is_an_option(tmp_path):
    p = write(
        tmp_path,
        "short.yaml",
        """\
        recipe: 1
        name: 5 s of flow
        valve: example-servo-40
        steps: [{procedure: flow, ramp_time_s: 2}]
        """,
    )
    r = bench("validate", str(p), "--json", "--max-duration-s", "4")
    assert r.returncode == 2 and "maximum 4.0 s" in json.loads(r.stdout)["reason"]
    doc = json.loads(bench("validate", str(p), "--json", "--max-duration-s", "5").stdout)
    # the whole cycle (2 × 2 s) and the approach to it and the return (0.5 s each)
    assert doc["valid"] and doc["duration_s"] == pytest.approx(5.0)
    # one float64 a sample for time and the 10 channels, 5001 samples, and the partial
    assert doc["record_bytes"] == 2 * 5001 * 88


# ---- storage faults -----------------------------------------------------------------------
def _file_size_limit(limit: int):
    """A disk that fills at ``limit`` bytes a file, for this process only (EFBIG, which
    the record meets as ENOSPC would be met; SIGXFSZ ignored so a write fails instead)."""

    def apply() -> None:
        import resource
        import signal

        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    return apply


def test_a_full_disk_mid_run_makes_safe_closes_the_record_and_exits_3(tmp_path):
    runs = tmp_path / "runs"
    recipe = write(
        tmp_path,
        "r.yaml",
        """\
        recipe: 1
        name: two flow ramps
        valve: example-servo-40
        steps:
          - {procedure: flow, ramp_time_s: 10}
          - {procedure: flow, ramp_time_s: 30}
        """,
    )
    r = bench(
        "run",
        str(recipe),
        "--json",
        "--out",
        str(runs),
        preexec=_file_size_limit(3_000_000),  # 2.0 MB fit, 5.9 MB do not
        timeout=300,
    )
    assert r.returncode == 3, r.stderr  # once: the rig safe, then a segfault (139)
    assert "Traceback" not in r.stderr and "Segmentation" not in r.stderr
    doc = json.loads(r.stdout)
    assert doc["status"] == "error" and "File too large" in doc["reason"]
    d = Path(doc["record_dir"])
    assert ".partial" in doc["reason"]  # the file that could not be written is named
    with h5py.File(d / "data" / "01-flow-001.h5") as f:  # the completed one is whole
        assert f.attrs["complete"] and f["flow"].shape == (22501,)
    assert list(d.glob("data/02-flow-001*")) == [d / "data" / "02-flow-001.partial"]
    assert json.loads((d / "results.json").read_text())["status"] == "error"
    rows = json.loads(bench("history", "--out", str(runs), "--json").stdout)["runs"]
    assert rows[0]["status"] == "error"  # closed, not left "running"
    events = (d / "events.jsonl").read_text().splitlines()
    states = [json.loads(x)["state"] for x in events if '"kind": "state"' in x]
    assert states[-2:] == ["safe", "fault"]


def test_a_record_too_big_for_the_disk_is_refused_before_anything_moves(tmp_path):
    r = bench(
        "run",
        "recipes/flow.yaml",
        "--json",
        "--out",
        str(tmp_path / "runs"),
        preexec=_file_size_limit(1_000_000),  # too small even for the space set aside
    )
    assert r.returncode == 2
    doc = json.loads(r.stdout)
    assert doc["status"] == "error" and "no room for a run record" in doc["reason"]
    assert not list((tmp_path / "runs").glob("2*"))  # no half-made run folder


@pytest.mark.parametrize("case", ["corrupt index", "runs folder is a file"])
def test_unusable_runs_folders_are_a_clear_exit_2(tmp_path, case):
    runs = tmp_path / "runs"
    if case == "corrupt index":
        runs.mkdir()
        (runs / "index.sqlite").write_text("not a database, not at all, not even close")
        words = "file is not a database"
    else:
        runs.write_text("a file where the runs folder should be")
        words = str(runs)
    r = bench("run", "recipes/flow.yaml", "--json", "--out", str(runs))
    assert r.returncode == 2, r.stderr
    assert words in json.loads(r.stdout)["reason"]
    assert "Traceback" not in r.stderr
    r = bench("history", "--out", str(runs))
    assert r.returncode in (0, 2) and "Traceback" not in r.stderr
    if case == "corrupt index":
        assert r.returncode == 2 and "not a database" in r.stderr


# ---- rig faults during an acquisition -----------------------------------------------------
@pytest.mark.parametrize(
    "fault, words",
    [
        ("{kind: supply_loss, at_s: 5.0}", "supply lost"),
        ("{kind: overpressure, at_s: 5.0, value_bar: 380}", "above the valve's maximum 350"),
    ],
)
def test_rig_faults_are_the_rigs_and_the_tripping_chunk_is_recorded(tmp_path, fault, words):
    p = write(
        tmp_path,
        "r.yaml",
        f"""\
        recipe: 1
        name: rig fault
        valve: example-servo-40
        twin: {{faults: [{fault}]}}
        steps:
          - procedure: flow
            ramp_time_s: 10
            limits: {{rated_flow_pos_lpm: {{nominal: catalogue, tolerance_pct: 10}}}}
        """,
    )
    r = bench("run", str(p), "--json", "--out", str(tmp_path / "runs"))
    assert r.returncode == 3  # once exit 1, the valve blamed for a low rated flow
    doc = json.loads(r.stdout)
    assert doc["status"] == "error" and words in doc["reason"]
    (data,) = Path(doc["record_dir"]).glob("data/*.incomplete.h5")
    with h5py.File(data) as f:
        p_p = f["p_p"][:]
        assert f["p_p"].attrs["units"] == "bar"
    if "supply" in words:
        assert p_p.min() < 0.8 * 70  # what tripped is in the record
    else:
        assert p_p.max() > 350  # once the saved data peaked at 342 for a trip at 377


# ---- --json on every path -----------------------------------------------------------------
@pytest.mark.parametrize(
    "args",
    [
        ("run", "--json"),  # argparse: the recipe is missing
        ("run", "recipes/nope.yaml", "--json"),
        ("twin", "verify", "example-servo-40", "--step-us", "nan", "--json"),
        ("show", "nope", "--json"),
        ("report", "nope", "--json"),
        ("twin", "serve", "example-servo-40", "--port", "99999", "--json"),
    ],
)
def test_every_error_is_one_json_object_with_json(args, tmp_path):
    r = bench(*args, "--out", str(tmp_path)) if args[0] in ("show", "report") else bench(*args)
    assert r.returncode == 2, r.stderr
    doc = json.loads(r.stdout)
    assert doc["status"] == "invalid" and doc["exit_code"] == 2 and doc["reason"]
    assert isinstance(doc["problems"], list)


def test_report_json(tmp_path):
    run = json.loads(
        bench("run", "recipes/flow.yaml", "--json", "--out", str(tmp_path), timeout=300).stdout
    )
    doc = json.loads(bench("report", run["run_id"], "--out", str(tmp_path), "--json").stdout)
    assert Path(doc["report"]).name == "report.html" and Path(doc["report"]).exists()


# ---- the HiL server -----------------------------------------------------------------------
@pytest.fixture
def served(tmp_path):
    """``bench twin serve --json`` in its own process: (process, port)."""
    proc, line = spawn("twin", "serve", "example-servo-40", "--seconds", "60")
    assert line["host"] == "127.0.0.1"  # loopback unless told otherwise
    yield proc, line["port"]
    stop(proc)


def _hello(port: int) -> socket.socket:
    c = socket.create_connection(("127.0.0.1", port), timeout=5)
    assert c.recv(64) == b"< hi >"
    return c


def _closed(c: socket.socket) -> bool:
    try:
        while True:
            data = c.recv(4096)
            if not data:
                return True
    except (ConnectionResetError, TimeoutError):
        return isinstance(sys.exc_info()[1], ConnectionResetError)


def test_the_socketcand_server_bounds_lines_clients_and_buses(served):
    proc, port = served
    c = _hello(port)
    c.sendall(b"< open can1 >")
    assert c.recv(64) == b"< error >"  # a bus it does not serve
    c.sendall(b"< open can0 >")
    assert c.recv(64) == b"< ok >"
    c.sendall(b"< send " + b"0" * 100_000)  # no closing '>': disconnected after a few kB
    assert _closed(c)
    clients = [_hello(port) for _ in range(8)]
    extra = socket.create_connection(("127.0.0.1", port), timeout=5)
    assert extra.recv(64) == b"< error >" and _closed(extra)  # the ninth
    for k in clients:
        k.close()

    def room_again() -> bool:
        c = socket.create_connection(("127.0.0.1", port), timeout=5)
        with c:
            return c.recv(64) == b"< hi >"

    wait_until(room_again, what="a free client slot")
    assert proc.poll() is None  # the server lives on


def test_serve_with_a_port_in_use_or_a_bad_host_is_a_clear_exit_2(served):
    _, port = served
    r = bench("twin", "serve", "example-servo-40", "--port", str(port), "--seconds", "1")
    assert r.returncode == 2 and f"port {port}" in r.stderr and "Traceback" not in r.stderr
    r = bench("twin", "serve", "example-servo-40", "--host", "192.0.2.1", "--json")
    assert r.returncode == 2 and "allow-remote" in json.loads(r.stdout)["reason"]


def test_the_nidaq_twin_on_a_port_in_use_is_one_clear_line_exit_2():
    """gRPC printed its own ``E… add_port.cc`` line before ours; now one line, exit 2."""
    pytest.importorskip("grpc")
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        r = bench(
            *("twin", "serve", "example-servo-40", "--protocol", "nidaqmx"),
            *("--rig", "rigs/ni-example.yaml", "--port", str(port), "--seconds", "1"),
            env=dict(os.environ),  # a fresh process: gRPC's C core writes to its stderr
        )
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and f"127.0.0.1:{port}" in lines[0], r.stderr
    assert "in use" in lines[0] and "add_port" not in r.stderr


@pytest.mark.parametrize(
    ("address", "words"),
    [
        ("not a host:::", "the port must be a number"),
        ("localhost", "is not HOST:PORT"),
        ("localhost:70000", "the port must be a number 1 … 65535"),
        ("::1:31763", "an IPv6 address goes in brackets"),
        ("bad host:31763", "is not a host name or address"),
    ],
)
def test_a_bad_nidaq_grpc_address_is_refused_as_the_command_line_is_read(address, words):
    """``--nidaq-grpc 'not a host:::'`` reached the device and exited 3; now exit 2."""
    r = bench(
        *("validate", "recipes/flow.yaml", "--device", "nidaq"),
        *("--rig", "rigs/ni-example.yaml", "--nidaq-grpc", address),
    )
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert "--nidaq-grpc" in r.stderr and words in r.stderr and "Traceback" not in r.stderr


def test_serve_on_ipv6_loopback_or_a_clear_error():
    r = bench(
        "twin", "serve", "example-servo-40", "--host", "::1", "--port", "0", "--seconds", "0.5"
    )
    assert "Traceback" not in r.stderr
    assert r.returncode == 0 or (r.returncode == 2 and "::1" in r.stderr)


# ---- the catalogue listing ------------------------------------------------------------------
def test_one_bad_valve_file_does_not_hide_the_good_ones(tmp_path):
    (tmp_path / "example-servo-40.yaml").write_text(SERVO)
    (tmp_path / "broken.yaml").write_text(
        SERVO.replace("id: example-servo-40", "id: broken").replace(
            "rated_flow_lpm: 40", "rated_flow_lpm: .inf"
        )
    )
    env = {**os.environ, "BENCH_VALVES": str(tmp_path)}
    r = bench("valves", "--json", env=env)
    assert r.returncode == 0
    doc = json.loads(r.stdout)
    assert [v["id"] for v in doc["valves"]] == ["example-servo-40"]
    (bad,) = doc["invalid"]
    assert "broken.yaml:" in bad["problems"][0] and "rated_flow_lpm" in bad["problems"][0]


def test_numbers_of_the_shared_checker_print_their_limits():
    from core.validate import PERCENT, Range

    assert str(Range(0, 2000, low_open=True, unit="Hz")) == "0 < x ≤ 2000 Hz"
    assert PERCENT.problem(math.nan) == "must be a finite number, got nan"
    assert "outside the valid range 0 < x ≤ 100%" in PERCENT.problem(150)
    assert PERCENT.problem(True).startswith("must be a number")
    assert np.isfinite(50.0) and PERCENT.problem(50.0) is None


# ---- control characters and every other YAML error -----------------------------------------
@pytest.mark.parametrize(
    "option, content, line, key, char",
    [
        ("--rig", b"rig: 1\0\n", 1, "rig", "U+0000"),
        (
            "recipe",
            b"recipe: 1\nname: a\x01b\nvalve: example-servo-40\nsteps: [{procedure: flow}]\n",
            2,
            "name",
            "U+0001",
        ),
    ],
)
def test_a_control_character_in_a_yaml_file_is_a_clear_exit_2(
    tmp_path, option, content, line, key, char
):
    """Once a yaml.reader.ReaderError traceback, exit 1, no JSON."""
    p = tmp_path / "x.yaml"
    p.write_bytes(content)
    args = ("recipes/flow.yaml", "--rig", str(p)) if option == "--rig" else (str(p),)
    r = bench("validate", *args, "--json")
    assert r.returncode == 2, r.stderr
    (problem,) = json.loads(r.stdout)["problems"]
    assert problem["file"] == str(p) and problem["line"] == line and problem["key"] == key
    assert char in problem["message"] and "not allowed" in problem["message"]
    r = bench("validate", *args)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.strip() == f"error: {p}:{line}: {key}: {problem['message']}"


def test_a_control_character_in_a_twin_set_value_is_a_clear_exit_2():
    r = bench(
        "twin", "verify", "example-servo-40", "--twin-set", "hysteresis_pct=0.2\x01", "--json"
    )
    assert r.returncode == 2
    assert "U+0001" in json.loads(r.stdout)["reason"]


def test_a_value_yaml_cannot_build_names_its_key(tmp_path):
    p = write(tmp_path, "r.yaml", "recipe: 1\nname: !!int abc\nvalve: example-servo-40\n")
    (problem,) = validate_json(p)["problems"]
    assert (problem["line"], problem["key"]) == (2, "name")
    assert "not valid YAML" in problem["message"]


# ---- user text is printed as written: no markup, no emoji -----------------------------------
@pytest.mark.parametrize("name", ["recipes/[/x].yaml", "recipes/[red]flow.yaml"])
def test_a_file_name_with_brackets_is_printed_as_given(name):
    """``[/x]`` was a MarkupError traceback; ``[red]flow.yaml`` named recipes/flow.yaml."""
    r = bench("validate", name)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.strip() == f"error: {name}: file not found"


def test_line_100_and_a_nan_in_brackets_survive_the_error_line(tmp_path):
    """``:100:`` was printed as an emoji, ``[nan, 20]`` vanished as if it were markup."""
    lines = ["recipe: 1", "name: x", "valve: example-servo-40", "steps: [{procedure: flow}]"]
    p = write(tmp_path, "l100.yaml", "\n".join(lines + ["# -"] * 95 + ["bogus: 1"]) + "\n")
    r = bench("validate", str(p))
    assert r.returncode == 2 and f"{p}:100: bogus: unknown key" in r.stderr
    rig = (
        (ROOT / "rigs" / "ni-example.yaml")
        .read_text()
        .replace("range: [0, 20]", "range: [.nan, 20]", 1)
    )
    rig_file = write(tmp_path, "rig.yaml", rig)
    r = bench("validate", "recipes/flow.yaml", "--device", "nidaq", "--rig", str(rig_file))
    assert r.returncode == 2
    assert "must be [min, max] in mA, each within ±60, got [nan, 20]" in r.stderr


# ---- an FMU that cannot be written --------------------------------------------------------
@pytest.mark.parametrize(
    "where, words",
    [
        ("folder", "is a folder"),
        ("/sys/x.fmu", "cannot be written: Permission denied"),
        ("/proc/nope/x.fmu", "its folder /proc/nope cannot be made"),
    ],
)
def test_an_fmu_path_that_cannot_be_written_is_refused_before_the_build(tmp_path, where, words):
    """Once a traceback after the build, exit 1, and a ``.partial`` left behind."""
    if where == "folder":
        where = str(tmp_path / "dir.fmu")
        Path(where).mkdir()
    t0 = time.monotonic()
    r = bench("twin", "export", "example-servo-40", "-o", where, "--json")
    assert r.returncode == 2, r.stderr
    reason = json.loads(r.stdout)["reason"]
    assert reason.startswith(f"-o {where}: ") and words in reason
    assert time.monotonic() - t0 < 5  # refused before gcc is started
    assert not list(tmp_path.glob("*.partial")) and not Path(where + ".partial").exists()


def test_an_fmu_that_fails_while_written_leaves_no_partial(tmp_path, monkeypatch):
    import zipfile

    from twin.fmu import export

    def full_disk(*_a, **_k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(export, "compile_binary", lambda src, fmi, lib, cc: lib.write_bytes(b"x"))
    monkeypatch.setattr(zipfile.ZipFile, "writestr", full_disk)
    out = tmp_path / "x.fmu"
    with pytest.raises(export.ExportError, match="No space left on device"):
        from devices.rig import default_sensors

        export.export_valve("example-servo-40", out, sensors=default_sensors())
    assert list(tmp_path.iterdir()) == []


# ---- a device that cannot be opened ---------------------------------------------------------
def test_a_device_that_cannot_be_opened_leaves_no_empty_record(tmp_path, monkeypatch):
    """Once ``runs/<id>/`` stayed with a 2 MB ``.reserve`` and no index row. Nothing was
    measured: the empty record is removed and the error goes to the caller (exit 3)."""
    from bench.recipe import load_recipe
    from bench.runner import prepare
    from devices.base import DeviceFault

    runs = tmp_path / "runs"
    handle = prepare(load_recipe(ROOT / "recipes" / "flow.yaml"), "twin", out=runs)
    record = Path(handle.sequencer.result.record_dir)
    assert (record / ".reserve").exists()

    def refuse() -> None:
        raise DeviceFault("cannot open the CAN bus: connection refused")

    monkeypatch.setattr(handle.device, "open", refuse)
    with pytest.raises(DeviceFault):
        handle.run()
    assert not record.exists()
    assert [p.name for p in runs.iterdir()] == ["index.sqlite"]


def test_a_viscosity_out_of_range_is_given_in_mm2_per_s(tmp_path):
    """Once "-1 s is outside the valid range 0 < x ≤ 100000 s" (the key's last part)."""
    p = write(
        tmp_path,
        "v.yaml",
        """\
        recipe: 1
        name: x
        valve: example-servo-40
        conditions: {viscosity_mm2_s: -1}
        steps: [{procedure: flow}]
        """,
    )
    assert keyed(validate_json(p))["conditions.viscosity_mm2_s"] == (
        "-1 mm²/s is outside the valid range 0 < x ≤ 100000 mm²/s"
    )
