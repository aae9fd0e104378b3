"""Adjustment mode (bench/adjust.py, procedures/null_adjust.py, ``bench adjust``): the live
figures of a slow triangle around null against the twin's truth (twin/truth.py), the
suggested direction, the reading following a live change of the twin's null — on the
embedded twin through its Tunable API, and on the served twin through its adjust channel
(TWIN_ADJUST, sent with python-can over socketcand) — and bad input refused."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from conftest import ROOT, bench
from servers import spawn, stop

from core.channels import Circuit

VALVE = "example-servo-40"
#: a reading's null on the twin before its transducers' U is in: the twin's loop
#: (hysteresis 0.2 %, threshold 0.1 %) and the lag correction's residual leave a period's
#: null up to 0.052 % off the twin's null crossing (periods of every phase at null bias
#: 1.2 % and −0.4 %, 500 Hz); 0.08 % bounds that
NULL_TOL = 0.08
#: the settled part of a reading that follows a change: a period (1 s) plus an update
#: (0.25 s) after it, within the 2 s the adjustment promises (the issue's contract)
FOLLOW_S = 2.0


def _truth(null_bias_pct: float) -> float:
    from twin.catalogue import from_catalogue
    from twin.truth import null_crossing_pct

    return null_crossing_pct(from_catalogue(VALVE).replace(null_bias_pct=null_bias_pct), 70.0)


def _period(null_bias_pct: float, seconds: float = 3.0):
    """The fast-paced twin (null bias set) through the adjustment's triangle: its recording,
    the excitation and the recipe."""
    from bench.recipe import load_recipe
    from devices.base import record
    from devices.twin import TwinDevice
    from procedures.null_adjust import Excitation
    from twin.catalogue import from_catalogue

    recipe = load_recipe(ROOT / "recipes" / "flow.yaml", VALVE, {})
    exc = Excitation()
    dev = TwinDevice(from_catalogue(VALVE).replace(null_bias_pct=null_bias_pct), recipe.rig)
    dev.open()
    dev.configure(Circuit.FLOW, exc.supply_bar)
    rec = record(dev, exc.waveform(math.ceil(seconds / exc.period_s)), exc.sample_rate_hz)
    rec.device = dev.describe()
    dev.close()
    return rec, exc, recipe


def test_a_period_reads_the_twins_null_within_its_u_and_the_suggestion_points_back():
    from bench.adjust import flow_step, suggest, windows_of
    from procedures.null_adjust import evaluate, expanded, type_b

    rec, exc, recipe = _period(1.2)
    t0 = exc.approach_s + 0.3  # a period of any phase: not from a peak
    win = rec.where((rec.t >= t0) & (rec.t < t0 + exc.period_s))
    figs = evaluate(win, exc, recipe.info)
    u = expanded(figs.u_fit, type_b(win, exc, recipe.info, figs, recipe.rig.sensors))
    truth = _truth(1.2)
    # the reading's own U (k = 2: the fits and the transducers) covers the twin's null
    assert abs(figs.values["null_bias_pct"] - truth) <= u["null_bias_pct"]
    # the flow gain near null: the twin is linear at zero lap, 40 l/min at 100 %; its
    # near-null gain is that slope within 5 % (the leakage through the metering edges
    # and the √-law normalisation at the small openings make it differ a little)
    assert figs.values["flow_gain_lpm_per_pct"] == pytest.approx(0.40, rel=0.05)
    windows = windows_of(flow_step(recipe).limits)
    assert not windows["null_bias_pct"].passes(figs.values["null_bias_pct"])  # ±1 %
    s = suggest(figs.values, u, windows, None)
    assert s.null == "decrease" and s.by_pct == pytest.approx(-figs.values["null_bias_pct"])
    below = suggest({"null_bias_pct": -0.8}, {"null_bias_pct": 0.1}, windows, None)
    assert below.null == "increase" and below.by_pct == pytest.approx(0.8)
    held = suggest({"null_bias_pct": 0.05}, {"null_bias_pct": 0.1}, windows, None)
    assert held.null == "hold"


def test_a_null_beyond_the_triangle_still_says_which_way():
    """Null bias 8 % with a ±5 % triangle: zero flow lies at +8 % command, the flow stays
    negative over the whole triangle, no null is read — the null lies beyond +A: move it
    down."""
    from bench.adjust import flow_step, suggest, windows_of
    from procedures.null_adjust import beyond, evaluate

    rec, exc, recipe = _period(8.0)
    t0 = exc.approach_s
    figs = evaluate(rec.where((rec.t >= t0) & (rec.t < t0 + exc.period_s)), exc, recipe.info)
    assert figs.values["null_bias_pct"] is None
    assert beyond(figs) == "+"
    s = suggest(figs.values, {}, windows_of(flow_step(recipe).limits), beyond(figs))
    assert s.null == "decrease"


@pytest.mark.parametrize(
    ("args", "says"),
    [
        (["--valve", VALVE, "--duration-s", "nan"], "--duration-s"),
        (["--valve", VALVE, "--duration-s", "-1"], "--duration-s"),
        (["--valve", VALVE, "--duration-s", "inf"], "--duration-s"),
        (["--valve", VALVE, "--amplitude-pct", "50"], "--amplitude-pct"),
        (["--valve", VALVE, "--period-s", "0.01"], "--period-s"),
        (["--valve", "no-such-valve"], "no-such-valve"),
        (["--valve", VALVE, "--twin-set", "null_bias_pct"], "KEY=VALUE"),
        (["--valve", VALVE, "--twin-set", "null_bias_pct=.nan"], "null_bias_pct"),
        (["--valve", VALVE, "--twin-set", "null_bias_pct=1e9"], "null_bias_pct"),
        ([], "give a recipe or --valve"),
        ([str(ROOT / "recipes" / "step.yaml")], "no flow step"),
        (["--valve", VALVE, "--device", "can"], "--yes"),
    ],
)
def test_bad_input_exits_2_naming_what_is_wrong(args, says):
    r = bench("adjust", *args, "--json")
    assert r.returncode == 2, r.stdout + r.stderr
    doc = json.loads(r.stdout)  # one JSON error object
    assert doc["exit_code"] == 2
    text = doc["reason"] + " ".join(p["message"] + str(p["key"]) for p in doc["problems"])
    assert says in text, doc


def test_bench_can_adjust_refuses_before_opening_a_bus():
    """Every setting checked before any frame is sent (the frame's own checks, NaN and
    range, are the adjust frame's test below)."""
    r = bench(
        "can", "adjust", "null_bias_pct=0.1", "damping=0.5", "--can-interface", "virtual",
        "--json",
    )  # fmt: skip
    assert r.returncode == 2, r.stdout + r.stderr
    assert "not adjustable" in json.loads(r.stdout)["reason"]


def test_bench_can_adjust_sets_the_twin_on_the_bus(capsys):
    """``bench can adjust`` on a python-can bus (the virtual interface) where the twin DAQ
    listens: the frame arrives and the twin's parameter is set."""
    import can

    from bench.cli import main
    from devices.hil.twin_daq import TwinDaq
    from devices.twin import TwinDevice
    from twin.catalogue import from_catalogue

    daq = TwinDaq(TwinDevice(from_catalogue(VALVE)), lambda m: None)
    bus = can.Bus(interface="virtual", channel="vt-can-adjust")
    try:
        args = ["--can-interface", "virtual", "--can-channel", "vt-can-adjust", "--json"]
        assert main(["can", "adjust", "null_bias_pct=-0.3", "flow_ratio_b=0.95", *args]) == 0
        for _ in range(2):
            msg = bus.recv(timeout=5)
            assert msg is not None
            daq.handle(msg)
    finally:
        bus.shutdown()
    assert json.loads(capsys.readouterr().out)["sent"] == {
        "null_bias_pct": -0.3,
        "flow_ratio_b": 0.95,
    }
    assert daq.device.valve.null_bias_pct == pytest.approx(-0.3, abs=1e-6)
    assert daq.device.valve.flow_ratio_b == pytest.approx(0.95, abs=1e-6)


def test_the_adjust_frame_refuses_what_it_cannot_carry_and_the_daq_what_the_twin_refuses():
    from devices.can.protocol import adjust_frame, decode
    from devices.hil.twin_daq import TwinDaq
    from devices.twin import TwinDevice
    from twin.catalogue import from_catalogue

    for param, value in (("damping", 0.5), ("null_bias_pct", math.nan), ("null_bias_pct", 1e12)):
        with pytest.raises(ValueError):
            adjust_frame(param, value)
    name, sig = decode(adjust_frame("null_bias_pct", -0.35))
    assert name == "TWIN_ADJUST" and sig["TA_VALUE"] == pytest.approx(-0.35, abs=1e-6)
    daq = TwinDaq(TwinDevice(from_catalogue(VALVE)), lambda m: None)
    daq.handle(adjust_frame("null_bias_pct", -0.35))
    assert daq.device.valve.null_bias_pct == pytest.approx(-0.35, abs=1e-6)
    daq.handle(adjust_frame("hysteresis_pct", -3.0))  # the parameters' own range refuses it
    assert daq.device.valve.hysteresis_pct == from_catalogue(VALVE).hysteresis_pct
    assert daq.adjustments[0][3] is None and "hysteresis_pct" in (daq.adjustments[1][3] or "")


# ---- live, paced to the wall clock ------------------------------------------------------
def _rate(times: list[float]) -> float:
    """Readings per second over the stream: the intervals between the first and last."""
    return (len(times) - 1) / (times[-1] - times[0])


@pytest.mark.realtime
def test_bench_adjust_json_reads_the_mis_adjusted_null_outside_its_window():
    # 5 s: the excitation's 1 s period read every half period, u_B from the first reading
    r = bench(
        "adjust", "--valve", VALVE, "--twin-set", "null_bias_pct=1.2", "--json",
        "--duration-s", "5",
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    docs = [json.loads(line) for line in r.stdout.splitlines()]
    readings, end = [d for d in docs if d["event"] == "reading"], docs[-1]
    assert end["event"] == "end" and end["safe"] and end["readings"] == len(readings)
    assert all("t" in d and "null_bias_pct" in d for d in docs)  # the contract's keys
    truth = _truth(1.2)
    full = [d for d in readings if d["u_type_b"]]
    assert full, "the transducers' part of U never arrived"
    for d in readings:
        # once U holds the transducers' part, it covers the twin's null; before, the
        # fits' U alone does not (it leaves out the transducers and the loop's bias)
        tol = d["u"]["null_bias_pct"] if d["u_type_b"] else NULL_TOL
        assert abs(d["null_bias_pct"] - truth) <= tol, d
        assert d["inside"]["null_bias_pct"] is False and d["decision"]["null_bias_pct"] == "fail"
        assert d["suggest"]["null"] == "decrease"
        assert d["inside"]["hysteresis_pct"] is True  # 0.2 % against ≤ 1 %
    # at least 2 readings a second: the rate the adjustment states, over the stream
    assert _rate([d["t"] for d in readings]) >= 2.0
    assert "--twin-set null_bias_pct=1.2" in end["then"]


@pytest.mark.realtime
def test_the_reading_follows_the_embedded_twins_null_moved_from_another_thread():
    from bench.adjust import AdjustSession, flow_step, windows_of
    from bench.device_setup import make_device
    from bench.recipe import load_recipe
    from devices.protocols import Tunable
    from procedures.null_adjust import Excitation

    recipe = load_recipe(ROOT / "recipes" / "flow.yaml", VALVE, {"null_bias_pct": 1.2})
    dev = make_device(recipe, "twin", realtime=True)
    assert isinstance(dev, Tunable)
    # each reading with the device's clock when it came: the twin's own time, on which
    # the change is made (a host too busy to keep the twin on the wall clock delays both)
    got: list[tuple[float, object]] = []
    session = AdjustSession(
        dev,
        recipe.info,
        Excitation(),
        windows_of(flow_step(recipe).limits),
        sensors=recipe.rig.sensors,
        on_reading=lambda r: got.append((dev.time_s, r)),
    )
    moved: list[float] = []

    def technician() -> None:  # turns the twin's null adjuster after a few readings
        while len(got) < 4:
            time.sleep(0.01)
        moved.append(dev.time_s)
        dev.set_valve(dev.valve.replace(null_bias_pct=0.2))
        while dev.time_s - moved[0] < FOLLOW_S + 1.0:
            time.sleep(0.05)
        session.stop("test done")

    threading.Thread(target=technician, daemon=True).start()
    summary = session.run(duration_s=60)
    assert summary.safe and summary.reason == "test done"
    assert dev.health().state == "safe"
    before = [r for t, r in got if t < moved[0]]
    assert before[-1].values["null_bias_pct"] == pytest.approx(_truth(1.2), abs=NULL_TOL)
    truth = _truth(0.2)
    settled = [
        t - moved[0]
        for t, r in got
        if t > moved[0] and abs(r.values["null_bias_pct"] - truth) <= r.u["null_bias_pct"]
    ]
    assert settled and settled[0] <= FOLLOW_S, settled[:3]
    assert _rate([r.t for _, r in got]) >= 2.0


@pytest.mark.realtime
def test_hil_the_reading_follows_the_served_twins_null_moved_over_its_adjust_channel(tmp_path):
    """``bench twin serve`` (null bias 1.2) in its own process, ``bench adjust --device
    can`` in another, and the technician's adjustment sent from here with python-can over
    socketcand — the TWIN_ADJUST frame of the served twin's adjust channel."""
    import can

    from devices.can.protocol import adjust_frame

    server, doc = spawn("twin", "serve", VALVE, "--twin-set", "null_bias_pct=1.2")
    can_args = [
        "--can-interface", "socketcand", "--can-option", "host=127.0.0.1",
        "--can-option", f"port={doc['port']}", "--can-channel", "can0",
    ]  # fmt: skip
    adjust = subprocess.Popen(
        [
            sys.executable, "-m", "bench.cli", "adjust", "--valve", VALVE, "--device", "can",
            *can_args, "--yes", "--json", "--duration-s", "30",
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=(tmp_path / "stderr").open("w"),
        text=True,
    )  # fmt: skip
    got: list[tuple[float, dict]] = []
    other: list[str] = []  # what is not a reading's line: an error's JSON object

    def read() -> None:
        assert adjust.stdout is not None
        for line in adjust.stdout:
            try:
                got.append((time.monotonic(), json.loads(line)))
            except json.JSONDecodeError:
                other.append(line)

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        t0 = time.monotonic()
        while len(got) < 4:
            err = (tmp_path / "stderr").read_text()
            assert adjust.poll() is None, f"{len(got)} readings; " + "".join(other) + err
            assert time.monotonic() - t0 < 90, "no readings in 90 s: " + err
            time.sleep(0.02)
        bus = can.Bus(interface="socketcand", channel="can0", host="127.0.0.1", port=doc["port"])
        try:
            moved = time.monotonic()
            bus.send(adjust_frame("null_bias_pct", 0.2))
        finally:
            bus.shutdown()
        while time.monotonic() - moved < FOLLOW_S + 1.0:
            time.sleep(0.05)
        adjust.send_signal(2)  # Ctrl-C: the session ends through safe()
        adjust.wait(timeout=20)
        reader.join(timeout=5)
    finally:
        if adjust.poll() is None:
            adjust.kill()
        stop(server)
    assert adjust.returncode == 0, (
        f"{len(got)} readings, the last {got[-1][0] - moved if got else 0:.2f} s after the "
        f"first turn: " + "".join(other) + (tmp_path / "stderr").read_text()[-2000:]
    )
    readings = [(t, d) for t, d in got if d["event"] == "reading"]
    end = got[-1][1]
    assert end["event"] == "end" and end["safe"] and "SIGINT" in end["reason"]
    before = [d for t, d in readings if t < moved]
    assert before[-1]["null_bias_pct"] == pytest.approx(_truth(1.2), abs=NULL_TOL)
    truth = _truth(0.2)
    settled = [
        t - moved
        for t, d in readings
        if t > moved and abs(d["null_bias_pct"] - truth) <= d["u"]["null_bias_pct"]
    ]
    assert settled and settled[0] <= FOLLOW_S, settled[:3]
    assert _rate([d["t"] for _, d in readings]) >= 2.0
    assert np.isfinite([d["flow_gain_lpm_per_pct"] for _, d in readings]).all()


@pytest.mark.realtime
def test_then_run_follows_on_the_twin_as_adjusted_and_reads_the_same_null(tmp_path):
    """``--then-run``: after the adjustment (ended by its duration, through safe()) the
    recipe runs on the twin as the adjustment left it; the run's null bias (the flow
    procedure over ±100 %) and the adjustment's last reading (±5 %) measure one null."""
    r = bench(
        "adjust", "--valve", VALVE, "--twin-set", "null_bias_pct=0.3", "--json",
        "--duration-s", "3", "--then-run", "--out", tmp_path,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    end = json.loads(r.stdout.splitlines()[-1])
    assert end["event"] == "end" and end["safe"] and end["run"]["status"] == "passed"
    results = json.loads((tmp_path / end["run"]["run_id"] / "results.json").read_text())
    (flow,) = [p for p in results["procedures"] if p["name"] == "flow"]
    run_null, u_run = flow["characteristics"]["null_bias_pct"], flow["uncertainty"]["null_bias_pct"]
    last = end["last"]
    # two measurements of one null, each with its U (k = 2): they agree within the two
    # combined
    assert abs(run_null - last["null_bias_pct"]) <= math.hypot(u_run, last["u"]["null_bias_pct"])


@pytest.mark.realtime
@pytest.mark.browser
def test_the_adjust_page_shows_the_live_figures_in_a_real_browser(tmp_path):
    """``bench adjust --web``: the page on loopback, its JSON and, in headless Chromium,
    the null bias ± U filled from the event stream, red (outside ±1 %), and the
    suggestion; the page says when the session has ended."""
    import urllib.request

    from conftest import BROWSER, DRIVER
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait

    from bench.report import QUIET_BROWSER_FLAGS

    errlog, outlog = tmp_path / "stderr", tmp_path / "stdout"  # files: a pipe could fill
    proc = subprocess.Popen(
        [
            sys.executable, "-m", "bench.cli", "adjust", "--valve", VALVE,
            "--twin-set", "null_bias_pct=1.2", "--json", "--duration-s", "20", "--web",
        ],
        cwd=ROOT, stdout=outlog.open("w"), stderr=errlog.open("w"), text=True,
    )  # fmt: skip
    opts = webdriver.ChromeOptions()
    opts.binary_location = BROWSER
    for flag in ("--headless=new", *QUIET_BROWSER_FLAGS, f"--user-data-dir={tmp_path / 'p'}"):
        opts.add_argument(flag)
    driver = None
    try:
        t0 = time.monotonic()
        while "adjust page on" not in errlog.read_text():
            assert proc.poll() is None and time.monotonic() - t0 < 60, errlog.read_text()
            time.sleep(0.05)
        url = errlog.read_text().split("adjust page on ")[1].split()[0]
        assert url.startswith("http://127.0.0.1:")  # loopback only
        driver = webdriver.Chrome(service=Service(DRIVER), options=opts)
        driver.set_window_size(1000, 700)
        driver.get(url)
        row = driver.find_element(By.ID, "f-null_bias_pct")
        WebDriverWait(driver, 30).until(lambda d: "±" in row.text)
        value, u = (float(w) for w in row.find_elements(By.TAG_NAME, "td")[1].text.split("±"))
        # the page's own U (fits only until the transducers' part is in: the tolerance
        # then is the loop's bias, NULL_TOL) covers the twin's null
        assert abs(value - _truth(1.2)) <= max(u, NULL_TOL)
        assert row.get_attribute("class") == "outside" and "OUTSIDE" in row.text
        assert "move the null by -" in driver.find_element(By.ID, "suggest").text
        with urllib.request.urlopen(url.replace("/adjust", "/api/adjust"), timeout=5) as r:
            doc = json.loads(r.read())
        assert doc["reading"]["event"] == "reading" and doc["end"] is None
        driver.save_screenshot(str(tmp_path / "adjust-page.png"))
        proc.send_signal(2)  # the operator ends it at the bench
        WebDriverWait(driver, 20).until(lambda d: "ended" in d.find_element(By.ID, "status").text)
        assert "the device is safe" in driver.find_element(By.ID, "status").text
        proc.wait(timeout=20)
    finally:
        if driver is not None:
            driver.quit()
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0
    end = json.loads(outlog.read_text().splitlines()[-1])
    assert end["event"] == "end" and end["safe"] and end["web"] == url


@pytest.mark.realtime
def test_the_twin_console_turns_the_null_adjuster_and_logs_the_adjust_channel(
    realtime_process,
):
    """The twin console's ``null +D`` / ``null -D`` move the served twin's null bias, and
    every TWIN_ADJUST frame the DAQ receives is logged in the console with its outcome."""
    import asyncio

    import can

    from bench.ui.twin_console import TwinConsole
    from devices.can.protocol import adjust_frame
    from devices.hil.twin_daq import TwinDaq, serve_on_bus
    from devices.twin import TwinDevice
    from twin.catalogue import from_catalogue

    bus = can.Bus(interface="virtual", channel="vt-adjust-console")
    bench_side = can.Bus(interface="virtual", channel="vt-adjust-console")
    start = from_catalogue(VALVE).replace(null_bias_pct=1.2)
    daq, stop_daq = serve_on_bus(
        lambda send: TwinDaq(TwinDevice(start, pacing="realtime", chunk_s=0.002), send), bus
    )

    async def go():
        app = TwinConsole(daq, None, "test")
        async with app.run_test(size=(140, 40)) as pilot:
            await pilot.pause(0.3)
            for text in ("null -0.5", "null +0.1", "null x"):
                app.query_one("#command").value = text
                await pilot.press("enter")
                await pilot.pause(0.05)
            bench_side.send(adjust_frame("null_bias_pct", 0.25))
            bench_side.send(adjust_frame("hysteresis_pct", -1.0))  # refused by its range
            for _ in range(100):  # the console logs what the DAQ received
                await pilot.pause(0.05)
                if sum("adjust channel" in c for c in app.changes) == 2:
                    break
        return app

    try:
        app = asyncio.run(go())
    finally:
        stop_daq.set()
        daq.close()
        bus.shutdown()
        bench_side.shutdown()
    assert "null_bias_pct +0.700" in app.changes[0] and "+0.800" in app.changes[1]
    assert "rejected 'null x'" in app.changes[2]
    logged = [c for c in app.changes if "adjust channel" in c]
    assert "null_bias_pct = 0.25 applied" in logged[0] and "refused" in logged[1]
    assert daq.device.valve.null_bias_pct == pytest.approx(0.25, abs=1e-6)
