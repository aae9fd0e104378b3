"""End to end: ready recipes on the twin, the JSON contract, a worn valve, kill -9, and
the README's two commands."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import pytest
from conftest import bench

from bench.recipe import is_recipe

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(__file__).parent / "data"
READY = [
    *("flow", "pressure", "leakage", "step", "frequency", "step_supplies"),
    pytest.param("acceptance", marks=pytest.mark.slow),  # the full sequence: the slow tier
]


@pytest.mark.parametrize(
    "recipe",
    [p for p in sorted((ROOT / "recipes").glob("*.yaml")) if is_recipe(p)],
    ids=lambda p: p.stem,
)
def test_every_shipped_recipe_validates(recipe):
    r = bench("validate", recipe, "--json")
    assert r.returncode == 0, r.stdout + r.stderr


@pytest.mark.parametrize("name", READY)
def test_every_ready_recipe_passes_on_the_twin(bench_run, name):
    result = bench_run(ROOT / "recipes" / f"{name}.yaml")
    assert result.status == "passed", [c.name for c in result.failed_checks] or result.reason
    assert all(s.checks for s in result.steps)


def test_run_json_contract(tmp_path):
    r = bench(
        "run",
        "recipes/flow.yaml",
        "--device",
        "twin",
        "--json",
        "--out",
        str(tmp_path),
        "--serial",
        "SN-1",
        "--operator",
        "ada",
    )
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)  # stdout is one JSON document and nothing else
    assert set(doc) >= {"run_id", "status", "record_dir", "device", "valve", "procedures"}
    assert doc["status"] == "passed" and doc["device"] == "twin"
    assert doc["valve"] == "example-servo-40"
    p = doc["procedures"][0]
    assert p["name"] == "flow" and p["status"] == "passed"
    assert {"rated_flow_pos_lpm", "hysteresis_pct"} <= set(p["characteristics"])
    c = p["checks"][0]
    assert set(c) >= {"name", "value", "min", "max", "passed"}
    d = Path(doc["record_dir"])
    for f in ("recipe.yaml", "run.json", "events.jsonl", "results.json", "report.html"):
        assert (d / f).exists(), f
    assert "<svg" in (d / "report.html").read_text()
    h = json.loads(bench("history", "--out", str(tmp_path), "--json").stdout)
    assert h["runs"][0]["id"] == doc["run_id"] and h["runs"][0]["serial"] == "SN-1"
    s = json.loads(bench("show", doc["run_id"], "--out", str(tmp_path), "--json").stdout)
    assert s["status"] == "passed" and s["acquisitions"] == ["01-flow-001.h5"]
    assert bench("report", doc["run_id"], "--out", str(tmp_path)).returncode == 0


def test_worn_valve_fails_exactly_the_expected_checks(tmp_path):
    r = bench("run", str(DATA / "worn.yaml"), "--json", "--out", str(tmp_path))
    assert r.returncode == 1, r.stderr
    doc = json.loads(r.stdout)
    failed = [
        (p["name"], c["name"]) for p in doc["procedures"] for c in p["checks"] if not c["passed"]
    ]
    assert failed == [("flow", "hysteresis_pct")]
    value = next(
        c["value"] for c in doc["procedures"][0]["checks"] if c["name"] == "hysteresis_pct"
    )
    assert value == pytest.approx(3.0, abs=0.15)


def test_twin_set_on_the_command_line(tmp_path):
    r = bench(
        "run",
        "recipes/flow.yaml",
        "--json",
        "--out",
        str(tmp_path),
        "--twin-set",
        "null_bias_pct=2.5",
    )
    assert r.returncode == 1
    doc = json.loads(r.stdout)
    failed = {c["name"] for c in doc["procedures"][0]["checks"] if not c["passed"]}
    assert failed == {"null_bias_pct"}


def _start_slow_run(tmp_path, completed=1):
    """A real-time run in a subprocess, returned once ``completed`` acquisitions are done."""
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "bench.cli",
            "run",
            str(DATA / "slow_steps.yaml"),
            "--realtime",
            "--out",
            str(tmp_path),
            "--json",
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 60
    while len(list(tmp_path.glob("*/data/*.h5"))) < completed:
        assert time.monotonic() < deadline, "the run did not start"
        time.sleep(0.05)
    return proc


@pytest.mark.realtime
def test_kill_9_keeps_completed_acquisitions_and_history_shows_interrupted(tmp_path):
    proc = _start_slow_run(tmp_path, completed=2)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(10)
    for f in tmp_path.glob("*/data/*.h5"):
        if f.name.endswith(".partial"):
            continue
        with h5py.File(f) as h:
            assert h.attrs["complete"]
            assert h["spool"].shape[0] == h.attrs["samples"] > 0
    runs = json.loads(bench("history", "--out", str(tmp_path), "--json").stdout)["runs"]
    assert runs[0]["status"] == "interrupted"
    # by its folder as by its id, the killed run is interrupted, not running
    import shutil

    moved = tmp_path / "elsewhere" / runs[0]["id"]  # a copied folder, with no index beside it
    shutil.copytree(runs[0]["dir"], moved)
    for ref in (runs[0]["id"], runs[0]["dir"], str(moved)):
        r = bench("show", ref, "--out", str(tmp_path), "--json")
        assert r.returncode == 0, (ref, r.stderr)
        assert json.loads(r.stdout)["status"] == "interrupted", ref
    partial = next(tmp_path.glob("*/data/*.partial"), None)
    if partial is not None:  # the acquisition in progress, as far as it was streamed
        from bench.record.format import read_partial

        header, cols = read_partial(partial)
        assert header["columns"][0] == "t" and cols["t"].size == cols["spool"].size


def _readme_commands():
    text = (ROOT / "README.md").read_text()
    blocks = re.findall(r"```\n(.*?)\n```", text, re.S)
    main = next(b for b in blocks if "bench run" in b)
    tests = next(b for b in blocks if "pytest" in b)
    return main.strip(), tests.strip()


def test_readme_commands_are_what_ci_runs():
    main, tests = _readme_commands()
    assert "bench run recipes/flow.yaml --device twin" in main
    assert tests in (ROOT / ".ci" / "run").read_text()


def test_readme_main_job_runs_as_written(tmp_path):
    main, _ = _readme_commands()
    job = main.split("&&")[-1].strip()  # the install steps ran already for this suite
    assert job.startswith(".venv/bin/bench")
    exe = ROOT / ".venv" / "bin" / "bench"
    if not exe.exists():
        pytest.skip("no .venv here: the README's install step has not been run")
    r = subprocess.run(
        job,
        shell=True,
        cwd=ROOT,
        capture_output=True,
        text=True,
        env={**os.environ, "BENCH_RUNS": str(tmp_path)},
        timeout=300,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    assert "PASSED" in r.stdout


def test_pytest_plugin_runs_recipes_as_tests(tmp_path):
    """A bench's own CI: recipes on the command line are test items; a failure prints
    the failed checks."""
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "pytest",
            "-q",
            "-p",
            "no:cacheprovider",
            str(ROOT / "recipes" / "flow.yaml"),
            str(DATA / "worn.yaml"),
            "--bench-out",
            str(tmp_path),
            "-o",
            "addopts=",
        ],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=300,
    )
    assert "1 failed, 1 passed" in r.stdout, r.stdout + r.stderr
    assert "hysteresis_pct" in r.stdout and "≤ 1" in r.stdout


@pytest.mark.realtime
@pytest.mark.parametrize(
    "sig, presses, words",
    [
        (signal.SIGINT, 1, "Ctrl-C"),
        (signal.SIGINT, 2, "Ctrl-C"),
        (signal.SIGTERM, 1, "SIGTERM"),  # a service manager's stop
        (signal.SIGHUP, 1, "SIGHUP"),  # the terminal closed
    ],
)
def test_stop_signals_abort_to_safe_and_exit_3(tmp_path, sig, presses, words):
    proc = _start_slow_run(tmp_path)
    for _ in range(presses):
        proc.send_signal(sig)
        time.sleep(0.1)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 3, err
    doc = json.loads(out)
    assert doc["status"] == "aborted"
    assert words in doc["reason"]
    events = [
        json.loads(x) for x in (Path(doc["record_dir"]) / "events.jsonl").read_text().splitlines()
    ]
    states = [e["state"] for e in events if e["kind"] == "state"]
    assert states[-2:] == ["safe", "aborted"]
