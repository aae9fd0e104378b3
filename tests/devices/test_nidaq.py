"""The NI-DAQmx rig: the bench's driver (devices/nidaq/driver.py) through nidaqmx's own gRPC
client against the twin served as an NI device (devices/hil/nidaq/) — in this
process for the device-level tests, as ``bench twin serve --protocol nidaqmx`` in its own
process for the runs through the ``bench`` command line."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import grpc
import nidaqmx
import numpy as np
import pytest
from conftest import bench, wait_until
from nidaqmx.constants import AcquisitionType
from nidaqmx.stream_readers import AnalogMultiChannelReader
from nidaqmx.stream_writers import AnalogMultiChannelWriter
from servers import Starting, spawn

from core.signals import SignalRange
from devices.base import Circuit, DeviceFault, FaultCode, record
from devices.faults import Fault
from devices.hil.nidaq.server import NidaqHilServer
from devices.hil.nidaq.servicer import implemented_rpcs
from devices.hil.nidaq.status import MAX_TASKS
from devices.nidaq.driver import NidaqDevice
from devices.nidaq.planning import acquisition_needs
from devices.protocols import Device
from devices.rigfile import load_rig
from devices.waveforms import Hold, Steps, triangle
from twin.catalogue import from_catalogue

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "tests" / "data"
RIG = ROOT / "rigs" / "ni-example.yaml"


@pytest.fixture(scope="module")
def rig():
    return load_rig(RIG)


@pytest.fixture
def served(rig, realtime_process):
    """The twin of example-servo-40 as Dev1, in this process; (server, address)."""
    srv = NidaqHilServer(from_catalogue("example-servo-40"), SignalRange(), rig)
    port = srv.start()
    yield srv, f"127.0.0.1:{port}"
    srv.close()


@pytest.fixture
def dev(served, rig):
    srv, address = served
    d = NidaqDevice(rig, grpc_address=address)
    yield d
    d.close()
    # every task the driver made is cleared again, whatever the test did
    wait_until(lambda: not srv.servicer.tasks, timeout=2, what="every task cleared")


def _options(address: str, name: str = "") -> nidaqmx.GrpcSessionOptions:
    return nidaqmx.GrpcSessionOptions(grpc.insecure_channel(address), name)


# ---- the served device and nidaqmx's own client ----------------------------------------------
@pytest.mark.realtime
def test_the_served_device_answers_nidaqmx_and_refuses_what_it_lacks(served):
    srv, address = served
    opts = _options(address)
    device = nidaqmx.system.Device("Dev1", grpc_options=opts)
    assert "Dev1/ai31" in device.ai_physical_chans.channel_names
    assert device.ao_current_rngs == []  # an X-series card: voltage outputs only
    assert [d.name for d in nidaqmx.system.System(grpc_options=opts).devices] == ["Dev1"]
    with nidaqmx.Task("bad", grpc_options=_options(address, "bad")) as task:
        with pytest.raises(nidaqmx.DaqError) as e:
            task.ai_channels.add_ai_voltage_chan("Dev1/ai40")
        assert e.value.error_code == -200170
        with pytest.raises(nidaqmx.DaqError) as e:
            task.ai_channels.add_ai_voltage_chan("Dev1/ai0", min_val=-20, max_val=20)
        assert e.value.error_code == -200077 and "±10" in str(e.value)
        with pytest.raises(nidaqmx.DaqError) as e:
            task.ai_channels.add_ai_current_chan("Dev1/ai1", min_val=0, max_val=0.02)
        assert "external shunt" in str(e.value)
        task.ai_channels.add_ai_voltage_chan("Dev1/ai0")
        with pytest.raises(nidaqmx.DaqError) as e:  # bounded buffers
            task.timing.cfg_samp_clk_timing(1000, samps_per_chan=10**9)
        assert e.value.error_code == -200306
    # an RPC the twin's device lacks: the DAQmx error of a device without the function
    # (FunctionNotSupportedForDevice), naming it
    stub = nidaqmx._stubs.nidaqmx_pb2_grpc.NiDAQmxStub(grpc.insecure_channel(address))
    with pytest.raises(grpc.RpcError) as e:
        stub.ConnectTerms(nidaqmx._stubs.nidaqmx_pb2.ConnectTermsRequest())
    assert dict(e.value.trailing_metadata())["ni-error"] == "-209876"
    assert "ConnectTerms" in e.value.details()
    assert "ReadAnalogF64" in implemented_rpcs() and "ConnectTerms" not in implemented_rpcs()
    assert not srv.servicer.tasks


@pytest.mark.realtime
def test_tasks_per_session_are_bounded(served):
    srv, address = served
    channel = grpc.insecure_channel(address)
    tasks = []
    try:
        for i in range(MAX_TASKS):
            tasks.append(
                nidaqmx.Task(f"t{i}", grpc_options=nidaqmx.GrpcSessionOptions(channel, f"t{i}"))
            )
        with pytest.raises(nidaqmx.DaqError, match=f"more than {MAX_TASKS} tasks"):
            nidaqmx.Task("one-more", grpc_options=nidaqmx.GrpcSessionOptions(channel, "one-more"))
    finally:
        for t in tasks:
            t.close()
    assert not srv.servicer.tasks


@pytest.mark.realtime
def test_samples_come_at_the_clocks_pace_and_a_read_for_more_times_out(served):
    """A finite AO task clocks the AI: 200 samples at 1 kHz take 0.2 s of wall clock; a
    read for more than exists at that moment waits its timeout and fails as DAQmx does."""
    _, address = served
    ao = nidaqmx.Task("ao", grpc_options=_options(address, "ao"))
    ai = nidaqmx.Task("ai", grpc_options=_options(address, "ai"))
    try:
        ao.ao_channels.add_ao_voltage_chan("Dev1/ao0")
        ao.timing.cfg_samp_clk_timing(1000, sample_mode=AcquisitionType.FINITE, samps_per_chan=600)
        AnalogMultiChannelWriter(ao.out_stream).write_many_sample(np.zeros((1, 600)))
        ai.ai_channels.add_ai_voltage_chan("Dev1/ai0")
        ai.timing.cfg_samp_clk_timing(1000, source="/Dev1/ao/SampleClock", samps_per_chan=600)
        ai.start()
        t0 = time.monotonic()
        ao.start()
        reader = AnalogMultiChannelReader(ai.in_stream)
        reader.read_many_sample(np.empty((1, 200)), 200, timeout=2.0)
        waited = time.monotonic() - t0
        # 199 sample periods after the first: the samples are not early
        assert waited >= 0.19
        with pytest.raises(nidaqmx.errors.DaqReadError) as e:
            reader.read_many_sample(np.empty((1, 390)), 390, timeout=0.05)
        assert e.value.error_code == -200284
        assert e.value.samps_per_chan_read < 390
    finally:
        ao.close()
        ai.close()


# ---- the driver -------------------------------------------------------------------------------
@pytest.mark.realtime
def test_the_driver_is_a_device_and_measures_known_physics(dev):
    """Blocked ports at 100 bar: a zero-lap valve at null holds both chambers at half the
    supply; full signal into the flow circuit gives the rated flow (40 l/min at 70 bar)."""
    assert isinstance(dev, Device)
    dev.open()
    dev.configure(Circuit.BLOCKED, 100)
    s = dev.read()
    # the supply within the settling criterion's 1 %; the chambers near p_s / 2: the
    # twin's own null bias and leakage balance put them within 5 bar
    assert s["p_p"] == pytest.approx(100, abs=1.0)
    assert s["p_a"] == pytest.approx(50, abs=5) and s["p_b"] == pytest.approx(50, abs=5)
    dev.configure(Circuit.FLOW, 70)
    rec = record(dev, Steps([0.0, 1.0], 0.3), 1000.0, circuit="flow")
    assert rec.complete and len(rec) == 601
    assert np.allclose(np.diff(rec.t), 1e-3)
    # rated flow at rated drop: 40 l/min, less what the flow meter's own drop takes (≈1 %)
    assert np.median(rec["flow"][-100:]) == pytest.approx(40.0, rel=0.02)
    assert rec["command"][-1] == 1.0 and rec["command_signal"][-1] == pytest.approx(10.0)
    assert dev.health().ok
    dev.safe()
    dev.safe()  # idempotent


@pytest.mark.realtime
def test_only_what_the_procedure_needs_is_sampled(dev, rig):
    from procedures.base import DYNAMIC_CHANNELS

    needs = acquisition_needs(rig, Circuit.FLOW, 10_000, channels=DYNAMIC_CHANNELS)
    assert needs.sampled == ("spool", "flow", "p_a", "p_b", "p_p", "oil_temp")
    assert needs.absent == {"p_t", "tank_flow"}
    dev.open()
    dev.configure(Circuit.FLOW, 70)
    chunks = list(dev.acquire(Hold(0.2, 0.1), 10_000.0, None, DYNAMIC_CHANNELS))
    assert chunks[0].absent == {"p_t", "tank_flow"} and np.isnan(chunks[0]["p_t"]).all()
    assert sum(len(c) for c in chunks) == 1001 and len(chunks[0]) == 500  # 50 ms chunks


@pytest.mark.realtime
def test_refused_before_anything_moves(dev, rig):
    dev.open()
    with pytest.raises(DeviceFault, match="before configure"):
        dev.acquire(Hold(0.1, 0.1), 1000.0)
    dev.configure(Circuit.FLOW, 70)
    with pytest.raises(DeviceFault, match=r"30000 Hz is outside the rig's 0 … 20000 Hz"):
        dev.acquire(Hold(0.1, 0.1), 30_000.0)
    # the device's own limit for the channel count: 10 × 20 kHz aggregate, 8 channels
    assert dev.limits.ai_max_rate_hz(12) == pytest.approx(200_000 / 12)


@pytest.mark.realtime
def test_stop_ends_an_acquisition_and_clears_its_tasks(dev, served):
    srv, _ = served
    dev.open()
    dev.configure(Circuit.FLOW, 70)
    threading.Timer(0.3, dev.stop).start()
    t0 = time.monotonic()
    n = sum(len(c) for c in dev.acquire(Hold(0.1, 5.0), 1000.0))
    assert time.monotonic() - t0 < 1.5 and n < 1000
    wait_until(lambda: not srv.servicer.tasks, timeout=2, what="the tasks cleared")


@pytest.mark.realtime
def test_an_emergency_stop_mid_acquisition_ends_the_run_aborted_and_safe(served, rig, tmp_path):
    from bench.recipe import load_recipe
    from bench.rigs import with_rig
    from bench.runner import execute

    srv, address = served
    recipe = with_rig(load_recipe(DATA / "hil_flow.yaml"), rig)

    def estop_soon(seq):
        def press():
            wait_until(lambda: srv.rig.state == "running", timeout=10, what="an acquisition")
            time.sleep(0.3)
            seq.emergency_stop("operator pressed the emergency stop")

        threading.Thread(target=press, daemon=True).start()

    result = execute(
        recipe,
        "nidaq",
        out=tmp_path,
        on_start=estop_soon,
        device_options={"rig": rig, "nidaq_grpc": address},
    )
    assert result.status == "aborted" and "emergency stop" in result.reason
    # the rig is safe: every line low (supply dumped, manifold isolated), command 0
    assert not any(srv.rig.lines.values())
    assert srv.rig.ao[rig.command.physical] == 0.0
    assert srv.rig.ao[rig.supply_setpoint.physical] == 0.0
    wait_until(lambda: srv.device.read()["p_p"] < 5, timeout=2, what="the supply dumped")
    assert not srv.servicer.tasks


@pytest.mark.realtime
def test_a_fault_injected_live_faults_the_run_with_its_reason(served, rig, tmp_path):
    from bench.recipe import load_recipe
    from bench.rigs import with_rig
    from bench.runner import execute

    srv, address = served
    recipe = with_rig(load_recipe(DATA / "hil_flow.yaml"), rig)

    def inject_soon(seq):
        def inject():
            wait_until(lambda: srv.rig.state == "running", timeout=10, what="an acquisition")
            time.sleep(0.5)
            srv.device.inject(Fault("supply_loss", 0.0))

        threading.Thread(target=inject, daemon=True).start()

    result = execute(
        recipe,
        "nidaq",
        out=tmp_path,
        on_start=inject_soon,
        device_options={"rig": rig, "nidaq_grpc": address},
    )
    assert result.status == "error"
    assert "supply lost" in result.reason, result.reason


@pytest.mark.realtime
def test_a_silent_device_is_a_device_fault_with_the_daqmx_code(dev, served):
    srv, _ = served
    dev.open()
    dev.configure(Circuit.FLOW, 70)
    srv.device.inject(Fault("no_answer", 0.0))
    with pytest.raises(DeviceFault, match="NI-DAQmx error -200284") as e:
        record(dev, triangle(0.5, 1.0), 1000.0)
    assert e.value.code is FaultCode.DAQMX and e.value.daqmx_code == -200284
    assert e.value.tag == "daqmx-200284"


# ---- through the command line, the server in its own process -------------------------------------
_SERVE_ARGS = ("twin", "serve", "example-servo-40", "--protocol", "nidaqmx", "--rig", str(RIG))


def _serve(seconds: float = 120) -> tuple[subprocess.Popen, int]:
    return _served(*spawn(*_SERVE_ARGS, "--seconds", str(seconds)))


def _served(server: subprocess.Popen, doc: dict) -> tuple[subprocess.Popen, int]:
    assert doc["protocol"] == "nidaqmx" and doc["device"] == "Dev1"
    assert doc["valve"] == "example-servo-40" and doc["host"] == "127.0.0.1"
    return server, doc["port"]


def _stop(server: subprocess.Popen) -> None:
    if server.poll() is None:
        server.send_signal(signal.SIGINT)
        try:
            server.wait(10)
        except subprocess.TimeoutExpired:
            server.kill()


def _run(recipe: Path, port: int, out: Path) -> list[str]:
    return [
        sys.executable,
        "-m",
        "bench.cli",
        "run",
        str(recipe),
        "--device",
        "nidaq",
        "--rig",
        str(RIG),
        "--nidaq-grpc",
        f"127.0.0.1:{port}",
        "--json",
        "--out",
        str(out),
    ]


def test_validate_prints_the_wiring_and_checks_rates_without_a_device():
    r = bench("validate", "recipes/flow_load.yaml", "--device", "nidaq", "--rig", RIG)
    assert r.returncode == 0, r.stderr
    assert "Dev1/ai2" in r.stdout and "Dev1/ao2" in r.stdout and "recipe is valid" in r.stdout
    r = bench("validate", DATA / "huge_step.yaml", "--device", "nidaq", "--rig", RIG, "--json")
    doc = json.loads(r.stdout)
    assert r.returncode == 0, doc  # 20 kHz for 25 s: an NI card streams it to the host
    assert doc["nidaq"][0]["ai"] == [
        "Dev1/ai0",
        "Dev1/ai1",
        "Dev1/ai2",
        "Dev1/ai3",
        "Dev1/ai4",
        "Dev1/ai7",
    ]
    r = bench("validate", "recipes/flow.yaml", "--device", "nidaq", "--json")
    assert r.returncode == 2 and "--rig" in json.loads(r.stdout)["problems"][0]["key"]


# a served device, but nothing timed: validation reads what the device has (channels,
# ranges), which no wall-clock pacing changes — with the long tests, in parallel
@pytest.mark.slow
def test_validate_against_the_device_names_the_rig_files_key(tmp_path):
    text = RIG.read_text()
    bad = tmp_path / "bad.yaml"
    bad.write_text(
        text.replace("physical: Dev1/ai1", "physical: Dev1/ai40", 1).replace(
            "signal: {kind: voltage, min: -10, max: 10}\n    scale: {low: -1.25, high: 1.25}",
            "signal: {kind: voltage, min: -20, max: 20}\n    scale: {low: -1.25, high: 1.25}",
            1,
        )
    )
    server, port = _serve(60)
    try:
        ok = bench(
            "validate",
            "recipes/flow_load.yaml",
            "--device",
            "nidaq",
            "--rig",
            RIG,
            "--nidaq-grpc",
            f"127.0.0.1:{port}",
            "--json",
        )
        assert ok.returncode == 0, ok.stdout
        r = bench(
            "validate",
            "recipes/flow.yaml",
            "--device",
            "nidaq",
            "--rig",
            bad,
            "--nidaq-grpc",
            f"127.0.0.1:{port}",
            "--json",
        )
    finally:
        _stop(server)
    assert r.returncode == 2, r.stdout
    problems = {p["key"]: p for p in json.loads(r.stdout)["problems"]}
    assert "has no analogue input Dev1/ai40" in problems["channels.flow.physical"]["message"]
    assert (
        problems["channels.flow.physical"]["line"]
        == text.splitlines().index("    physical: Dev1/ai1") + 1
    )
    assert "beyond every range of Dev1/ai0" in problems["channels.spool.physical"]["message"]


@pytest.mark.realtime
def test_killing_the_server_mid_acquisition_faults_to_safe_and_keeps_data(tmp_path):
    import h5py

    server, port = _serve(60)
    run = subprocess.Popen(
        _run(DATA / "can_flow.yaml", port, tmp_path),
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        # the recipe's one acquisition is 4 s; kill 1 s in
        def acquiring():
            for ev in tmp_path.glob("*/events.jsonl"):
                if '"acquisition_started"' in ev.read_text():
                    return True
            return False

        wait_until(acquiring, timeout=30, what="the acquisition")
        time.sleep(1.0)
        os.kill(server.pid, signal.SIGKILL)
        out, err = run.communicate(timeout=30)
    finally:
        if server.poll() is None:
            server.kill()
        if run.poll() is None:
            run.kill()
    assert run.returncode == 3, err[-2000:]
    doc = json.loads(out)
    assert doc["status"] == "error"
    assert "does not answer" in doc["reason"] and "UNAVAILABLE" in doc["reason"], doc["reason"]
    events = [
        json.loads(x) for x in (Path(doc["record_dir"]) / "events.jsonl").read_text().splitlines()
    ]
    states = [e["state"] for e in events if e["kind"] == "state"]
    assert states[-2:] == ["safe", "fault"]
    assert "safe(): the NI-DAQmx device" in err  # safe attempted, and said why it could not
    files = list(Path(doc["record_dir"]).glob("data/*.h5"))
    assert files
    with h5py.File(files[0]) as f:
        # about a second of samples, recorded as they came (the kill 1 s in)
        assert not f.attrs["complete"] and f["flow"].size >= 500


@pytest.mark.realtime
def test_every_procedure_on_the_served_ni_device_agrees_with_the_embedded_twin(tmp_path):
    """Every procedure (tests/data/nidaq_acceptance.yaml: flow, pressure, leakage, step,
    frequency, threshold, flow_load, null_shift) through ``bench run --device nidaq``
    against ``bench twin serve --protocol nidaqmx`` in one served session, and on the
    embedded twin with the same rig file. Both pass, and agree to the issue's bounds: the
    same model and sensors on the same sample clock, differing only by the sensors'
    noise draws (the served twin draws them in 2 ms chunks, the embedded in 50 ms ones)
    and by the served twin's idling between acquisitions — measured differences are
    5–20× inside each bound (docs/nidaq.md)."""
    from bench.recipe import load_recipe
    from bench.rigs import with_rig
    from bench.runner import execute

    recipe = DATA / "nidaq_acceptance.yaml"
    # the server starts while the embedded twin runs (nothing is timed then)
    starting = Starting(*_SERVE_ARGS, "--seconds", "240")
    try:
        a = execute(with_rig(load_recipe(recipe), load_rig(RIG)), "twin", out=tmp_path / "a")
    except BaseException:
        starting.stop()
        raise
    server, port = _served(*starting())
    try:
        r = subprocess.run(
            _run(recipe, port, tmp_path / "b"),
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=200,
        )
    finally:
        _stop(server)
    assert a.status == "passed", (a.reason, a.failed_checks)
    assert r.returncode == 0, r.stderr[-3000:]
    b = json.loads(r.stdout)
    assert b["device"] == "nidaq"
    got = {p["name"]: p["characteristics"] for p in b["procedures"]}
    ref = {s.procedure: s.characteristics for s in a.steps}
    assert list(got) == [
        "flow",
        "pressure",
        "leakage",
        "step",
        "frequency",
        "threshold",
        "flow_load",
        "null_shift",
    ]
    assert got["step"]["t90_ms_a100"] == pytest.approx(ref["step"]["t90_ms_a100"], rel=0.01)
    for key in ("f_minus3db_hz_a5", "f_minus90deg_hz_a5"):
        assert got["frequency"][key] == pytest.approx(ref["frequency"][key], rel=0.01)
    for key in ("rated_flow_pos_lpm", "rated_flow_neg_lpm"):
        assert got["flow"][key] == pytest.approx(ref["flow"][key], rel=0.005)
    for key in ("hysteresis_pct", "null_bias_pct"):
        assert got["flow"][key] == pytest.approx(ref["flow"][key], abs=0.02)
    assert got["pressure"]["null_bias_pct"] == pytest.approx(
        ref["pressure"]["null_bias_pct"], abs=0.02
    )
    assert got["leakage"]["leakage_null_lpm"] == pytest.approx(
        ref["leakage"]["leakage_null_lpm"], rel=0.02
    )
    assert got["flow_load"]["flow_at_rated_dp_lpm_a100"] == pytest.approx(
        ref["flow_load"]["flow_at_rated_dp_lpm_a100"], rel=0.005
    )
    device = json.loads((Path(b["record_dir"]) / "run.json").read_text())["device"]
    assert device["kind"] == "nidaq" and device["interpreter"] == f"grpc 127.0.0.1:{port}"
    assert device["product"].startswith("PCIe-6363")


@pytest.mark.realtime
def test_the_tests_a_rig_adds_through_the_ni_driver_agree_with_the_embedded_twin(
    served, rig, tmp_path
):
    """tests/data/added_tests.yaml (entered electrical values, spool hysteresis, leakage
    at two supplies, step at two supplies, null shift against return pressure and with
    the oil's temperature, flow saturation) through the NI driver against the served twin,
    and on the embedded twin with the same rig file: both pass and agree. The tank step
    drives the rig file's back-pressure valve (AO3): the served twin's tank pressure is
    the one asked for, and back at the rig's own for the next step."""
    from bench.recipe import load_recipe
    from bench.record import RunRecord
    from bench.rigs import with_rig
    from bench.runner import execute

    srv, address = served
    recipe = with_rig(
        load_recipe(DATA / "added_tests.yaml", entered={"insulation_resistance_mohm": 520}), rig
    )
    a = execute(recipe, "twin", out=tmp_path / "a")
    b = execute(
        recipe, "nidaq", out=tmp_path / "b", device_options={"rig": rig, "nidaq_grpc": address}
    )
    assert a.status == "passed", (a.reason, a.failed_checks)
    assert b.status == "passed", (b.reason, b.failed_checks)
    ref, got = ([s.characteristics for s in r.steps] for r in (a, b))
    assert [s.procedure for s in b.steps] == [s.procedure for s in a.steps]
    assert got[0] == ref[0] == {"coil_resistance_ohm": 80.5, "insulation_resistance_mohm": 520.0}
    # the same bounds as the acceptance comparison above (the sensors' noise draws differ)
    assert got[1]["spool_hysteresis_pct"] == pytest.approx(ref[1]["spool_hysteresis_pct"], abs=0.02)
    for bar in (70, 140):
        key = f"leakage_null_lpm_p{bar}"
        assert got[2][key] == pytest.approx(ref[2][key], rel=0.02)
    for i in (3, 4):
        assert got[i]["t90_ms_a100"] == pytest.approx(ref[i]["t90_ms_a100"], rel=0.01)
    for i in (5, 6):
        assert abs(got[i]["null_shift_pct"]) < 0.03
    assert got[7]["flow_saturation_pct_a100"] == pytest.approx(
        ref[7]["flow_saturation_pct_a100"], abs=0.5
    )
    # the return pressure as asked: 0 and 14 bar (0–20 % of 70 bar), read on p_t
    record = RunRecord.open(b.record_dir)
    tank = [float(np.median(acq.read()[0]["p_t"])) for acq in record.acquisitions(step=5)]
    assert tank == [pytest.approx(0.0, abs=0.3), pytest.approx(14.0, abs=0.3)]
    after = next(record.acquisitions(step=6)).read()[0]["p_t"]
    assert float(np.median(after)) == pytest.approx(0.0, abs=0.3)
    assert srv.rig.ao[rig.tank_setpoint.physical] == 0.0  # safe: the tank setpoint 0


def test_a_rig_without_a_back_pressure_valve_refuses_the_tank_step_before_anything_moves(
    tmp_path,
):
    """The CAN DAQ protocol carries no tank setpoint, nor does a rig file without
    ``tank:``: the null shift against return pressure is refused at validation, naming
    the step, and the rest of the recipe still validates."""

    text = (RIG).read_text()
    start = text.index("tank:\n")
    end = text.index("load_valve:")
    no_tank = tmp_path / "no-tank.yaml"
    no_tank.write_text(text[:start] + text[end:])
    recipe = DATA / "added_tests.yaml"
    for device in (["--device", "nidaq", "--rig", str(no_tank)], ["--device", "can"]):
        r = bench("validate", recipe, *device, "--entered", "insulation_resistance_mohm=520")
        assert r.returncode == 2, r.stdout + r.stderr
        out = r.stdout + r.stderr
        assert "null_shift (null at 0 bar tank): the" in out
        assert "rig cannot set the tank pressure" in out


# ---- ending the server: SIGTERM and SIGINT both stop it gracefully, with its stats ---------------
def _acquire_through_nidaqmx(address: str, n: int = 200) -> None:
    """A short clocked acquisition: a finite AO task clocks the AI, n samples at 1 kHz."""
    with (
        nidaqmx.Task("ao", grpc_options=_options(address, "ao")) as ao,
        nidaqmx.Task("ai", grpc_options=_options(address, "ai")) as ai,
    ):
        ao.ao_channels.add_ao_voltage_chan("Dev1/ao0")
        ao.timing.cfg_samp_clk_timing(1000, sample_mode=AcquisitionType.FINITE, samps_per_chan=n)
        AnalogMultiChannelWriter(ao.out_stream).write_many_sample(np.zeros((1, n)))
        ai.ai_channels.add_ai_voltage_chan("Dev1/ai0")
        ai.timing.cfg_samp_clk_timing(1000, source="/Dev1/ao/SampleClock", samps_per_chan=n)
        ai.start()
        ao.start()
        AnalogMultiChannelReader(ai.in_stream).read_many_sample(np.empty((1, n)), n, timeout=5)
        with pytest.raises(nidaqmx.DaqError):  # one error, counted by its DAQmx code
            ai.ai_channels.add_ai_voltage_chan("Dev1/ai40")


@pytest.mark.realtime
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=lambda s: s.name)
def test_a_stop_signal_ends_the_ni_server_gracefully_with_its_stats(sig, tmp_path):
    stats = tmp_path / "stats.json"
    server, doc = spawn(
        *("twin", "serve", "example-servo-40", "--protocol", "nidaqmx", "--rig", str(RIG)),
        *("--seconds", "120", "--stats", str(stats)),
    )
    try:
        _acquire_through_nidaqmx(f"127.0.0.1:{doc['port']}")
        server.send_signal(sig)
        assert server.wait(5) == 0
    finally:
        _stop(server)
    s = json.loads(stats.read_text())
    assert s["ended_by"] == sig.name and s["protocol"] == "nidaqmx"
    assert s["rpcs"]["ReadAnalogF64"] >= 1 and s["rpcs_total"] >= sum(s["rpcs"].values())
    assert s["errors"] >= 1 and s["errors_by_code"].get("-200170", 0) >= 1
    assert s["samples_served"] > 0
    loop = s["loop"]
    assert loop["wakes"] > 0 and loop["overruns"] >= 0
    assert loop["max_ms"] >= loop["p999_ms"] >= loop["p99_ms"] >= loop["p50_ms"] >= 0
    assert 0 < s["wall_s"] < 120
