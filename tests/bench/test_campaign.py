"""Validation campaigns: a known answer, reproducibility across worker counts and
clusters, resume after kill -9, bad campaign files, the bias of the default recipe."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from conftest import ROOT, bench, wait_until

pytest.importorskip("distributed")

FAST_FLOW = """\
recipe: 1
name: fast flow for campaigns
valve: example-servo-40
steps:
  - procedure: flow
    ramp_time_s: 5
    limits:
      hysteresis_pct: {max: 1.0}
"""


def write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


def campaign_file(tmp_path: Path, count: int, extra: str = "", recipe: str = FAST_FLOW) -> Path:
    write(tmp_path, "recipe.yaml", recipe)
    return write(
        tmp_path,
        "c.yaml",
        f"""\
        campaign: 1
        name: hysteresis across its limit
        recipe: recipe.yaml
        count: {count}
        seed: 7
        vary:
          hysteresis_pct: {{uniform: [0.6, 1.4]}}
        {extra}""",
    )


def run_campaign(path: Path, out: Path, *args: str, timeout: float = 300):
    r = bench("campaign", str(path), "--out", str(out), "--json", *args, timeout=timeout)
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads(r.stdout)


def members(summary: dict) -> list[dict]:
    import pyarrow.parquet as pq

    table = pq.read_table(Path(summary["record_dir"]) / "members.parquet").to_pylist()
    for row in table:
        row.pop("wall_s")
    return table


@pytest.mark.slow
def test_a_known_answer_campaign(tmp_path):
    """Hysteresis spread over 0.6 … 1.4 % across a limit of 1 %: the counts add up to the
    members, every member the bench misjudged lies within U95 of the limit, and the
    guard-banded limit accepts no truly bad member."""
    s = run_campaign(campaign_file(tmp_path, 16), tmp_path / "runs", "--workers", "2")
    assert s["status"] == "done" and s["members"] == 16 and s["errors"] == 0
    c = s["checks"]["flow.hysteresis_pct"]
    counts = [c[k] for k in ("true_pass_bench_pass", "false_reject", "false_accept")]
    assert sum(counts) + c["true_fail_bench_fail"] == 16
    assert c["true_pass_bench_pass"] > 0 and c["true_fail_bench_fail"] > 0  # it spans the limit
    u95 = s["characteristics"]["flow.hysteresis_pct"]["u95"]
    assert 0 < u95 < 0.1 and c["guard_band"] == u95
    assert c["guarded_limit"] == {"max": pytest.approx(1.0 - u95)}
    for row in members(s):
        true = row["true.flow.hysteresis_pct"]
        assert true == pytest.approx(row["param.hysteresis_pct"])  # truth: what it was built as
        if row["truth_pass.flow.hysteresis_pct"] != row["bench_pass.flow.hysteresis_pct"]:
            assert abs(true - 1.0) <= u95, row
    assert c["guarded"]["false_accept"] == 0
    html = (Path(s["record_dir"]) / "report.html").read_text()
    assert "<svg" in html and "false accept rate" in html


@pytest.mark.slow
def test_member_results_are_the_same_on_one_and_two_workers(tmp_path):
    path = campaign_file(
        tmp_path,
        6,
        "faults:\n          - {share: 0.3, kind: sensor_dropout, channel: flow, at_s: 2.0}\n",
    )
    one = members(run_campaign(path, tmp_path / "a", "--workers", "1"))
    two = members(run_campaign(path, tmp_path / "b", "--workers", "2"))
    assert one == two
    assert {r["status"] for r in one} >= {"error"}  # the faulted members, recorded as such


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_a_campaign_on_an_existing_dask_cluster(tmp_path):
    """`dask scheduler` and `dask worker` started as a lab would, on 127.0.0.1: the same
    member results as on the local cluster."""
    port = _free_port()
    dask = [sys.executable, "-m", "distributed.cli.dask_scheduler"]
    sched = subprocess.Popen(
        [*dask, "--host", "127.0.0.1", "--port", str(port), "--dashboard-address", ":0"],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    worker = subprocess.Popen(
        [
            *(sys.executable, "-m", "distributed.cli.dask_worker", f"tcp://127.0.0.1:{port}"),
            *("--nworkers", "1", "--nthreads", "1", "--dashboard-address", ":0"),
        ],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        path = campaign_file(tmp_path, 4)
        remote = run_campaign(path, tmp_path / "r", "--scheduler", f"tcp://127.0.0.1:{port}")
        assert remote["workers"] == 1
        local = run_campaign(path, tmp_path / "l", "--workers", "1")
        assert members(remote) == members(local)
    finally:
        for p in (worker, sched):
            p.terminate()
            p.wait(20)


@pytest.mark.slow
def test_resume_after_kill_9_completes_without_recomputing(tmp_path):
    path = campaign_file(tmp_path, 12)
    out = tmp_path / "runs"
    proc = subprocess.Popen(
        [
            *(sys.executable, "-m", "bench.cli", "campaign", str(path)),
            *("--out", str(out), "--workers", "1", "--json"),
        ],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,  # its Dask workers die with it
    )

    def journal_lines() -> int:
        files = list(out.glob("campaigns/*/members.jsonl"))
        return len(files[0].read_text().splitlines()) if files else 0

    wait_until(lambda: journal_lines() >= 3, timeout=120, what="three finished members")
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(10)
    (record,) = out.glob("campaigns/*")
    before = [json.loads(x) for x in (record / "members.jsonl").read_text().splitlines()]
    assert len(before) < 12
    s = run_campaign(path, out, "--resume", record.name, "--workers", "2")
    assert s["status"] == "done" and s["members"] == 12
    rows = [json.loads(x) for x in (record / "members.jsonl").read_text().splitlines()]
    ids = [r["member"] for r in rows]
    assert sorted(ids) == list(range(12))  # every member once: none recomputed
    assert rows[: len(before)] == before
    shown = json.loads(bench("campaign", "show", record.name, "--out", str(out), "--json").stdout)
    assert shown["status"] == "done" and shown["members"] == 12


@pytest.mark.parametrize(
    "edit, key, words",
    [
        (
            "hysteresis_pct: {uniform: [0.6, 1.4]}",
            "vary.hysteresis_pc",
            "did you mean 'hysteresis_pct'",
        ),
        ("hysteresis_pct: {uniform: [1.4, 0.6]}", "vary.hysteresis_pct.uniform", "low below high"),
        (
            "hysteresis_pct: {normall: [1, 0.1]}",
            "vary.hysteresis_pct.normall",
            "did you mean 'normal'",
        ),
        ("hysteresis_pct: {normal: [1, .nan]}", "vary.hysteresis_pct.normal[1]", "finite"),
        ("count: 4", "count", "outside the valid range"),
    ],
)
def test_bad_campaign_files_name_file_line_and_key(tmp_path, edit, key, words):
    path = campaign_file(tmp_path, 4)
    text = path.read_text()
    if key == "count":
        text = text.replace("count: 4", "count: 0")
    elif key == "vary.hysteresis_pc":
        text = text.replace("hysteresis_pct:", "hysteresis_pc:")
    else:
        text = text.replace("hysteresis_pct: {uniform: [0.6, 1.4]}", edit)
    path.write_text(text)
    r = bench("campaign", str(path), "--out", str(tmp_path / "runs"), "--json")
    assert r.returncode == 2, r.stderr
    problems = json.loads(r.stdout)["problems"]
    assert any(p["key"] == key and words in p["message"] and p["line"] for p in problems), problems
    assert not (tmp_path / "runs").exists()  # before any member ran


def test_a_fault_share_over_one_and_an_unchecked_recipe_are_refused(tmp_path):
    path = campaign_file(
        tmp_path, 4, "faults:\n          - {share: 1.5, kind: spool_stuck, at_s: 1}\n"
    )
    r = bench("campaign", str(path), "--json")
    assert r.returncode == 2
    assert any(p["key"] == "faults[0].share" for p in json.loads(r.stdout)["problems"])
    path = campaign_file(
        tmp_path, 4, recipe=FAST_FLOW.replace("    limits:\n      hysteresis_pct: {max: 1.0}\n", "")
    )
    r = bench("campaign", str(path), "--json")
    assert r.returncode == 2 and "checks nothing" in r.stdout


@pytest.mark.slow
def test_the_default_flow_recipe_reads_hysteresis_and_overlap_without_bias(tmp_path):
    """recipes/flow.yaml as shipped (20 s ramp), worn valves of the H1 kind: the campaign
    bias of hysteresis and overlap is within 0.03 % (the issue's bound) — the measuring
    chain's lag corrected, the truth of the lap as the twin's own flow curve shows it."""
    c = write(
        tmp_path,
        "c.yaml",
        f"""\
        campaign: 1
        name: default recipe bias
        recipe: {ROOT / "recipes" / "flow.yaml"}
        count: 8
        seed: 3
        vary:
          hysteresis_pct: {{uniform: [0.3, 1.2]}}
          overlap_pct: {{uniform: [-0.3, 0.3]}}
        """,
    )
    s = run_campaign(c, tmp_path / "runs", "--workers", "2", timeout=600)
    for name in ("flow.hysteresis_pct", "flow.overlap_pct"):
        assert abs(s["characteristics"][name]["bias"]) <= 0.03, (name, s["characteristics"][name])


@pytest.mark.slow
def test_the_stated_uncertainty_covers_the_truth_with_real_transducers(tmp_path):
    """40 members of one twin (known parameters), each with its transducers' systematic
    errors drawn within their accuracy (transducer_errors) and its own noise: for each
    of hysteresis, null bias, rated flow, leakage, t90 and f_−90 the member's
    measured ± U holds the true value for at least 90 % of the members, and U is not
    inflated — its median at most twice the observed spread of the errors (u95: twice
    their RMS, bias included). With 40 members a 95 % interval covers 36–40 of them
    (binomial); an upper bound on the share is the inflation bound's job. t90 of the
    full-stroke step: the spool channel's headroom past the stroke keeps its reading
    off the range end whatever the transducer's offset."""
    write(tmp_path, "recipe.yaml", (ROOT / "tests" / "data" / "coverage.yaml").read_text())
    path = write(
        tmp_path,
        "c.yaml",
        """\
        campaign: 1
        name: coverage of the stated uncertainty
        recipe: recipe.yaml
        count: 40
        seed: 11
        transducer_errors: true
        """,
    )
    doc = run_campaign(path, tmp_path / "out", "--workers", "2", timeout=600)
    chars = doc["summary"]["characteristics"] if "summary" in doc else doc["characteristics"]
    for col in (
        "flow.hysteresis_pct",
        "flow.null_bias_pct",
        "flow.rated_flow_pos_lpm",
        "leakage.leakage_null_lpm",
        "step.t90_ms_a100",
        "frequency.f_minus90deg_hz_a5",
    ):
        c = chars[col]
        assert c["coverage_n"] == 40, (col, c)
        assert c["coverage"] >= 0.9, (col, c)
        assert c["u_median"] <= 2 * c["u95"], (col, c)
