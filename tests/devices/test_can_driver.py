"""The CanDaq driver (devices/can/driver) against the twin's DAQ side on python-can's
virtual bus: measuring, counting garbage, heartbeat, fault bits, stop, the e-stop latch,
recipes unchanged, python-can's own bus arguments."""

from __future__ import annotations

import json
import math
import threading
import time
from pathlib import Path

import can
import numpy as np
import pytest
from conftest import bench, wait_until

from devices.base import Circuit, DeviceFault, record
from devices.can.driver import CanDaq
from devices.can.protocol import (
    DB,
    faults_of,
    message,
)
from devices.faults import Fault
from devices.hil.twin_daq import TwinDaq, serve_on_bus
from devices.protocols import Device
from devices.twin import TwinDevice
from devices.waveforms import Hold, triangle

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "tests" / "data"


# ---- CanDaq against the twin DAQ on python-can's virtual bus ------------------------------
@pytest.fixture
def hil(servo, request, realtime_process):
    channel = f"vt-{request.node.name}"
    bus = can.Bus(interface="virtual", channel=channel)
    faults = getattr(request, "param", ())
    daq, stop = serve_on_bus(
        lambda send: TwinDaq(
            TwinDevice(servo, pacing="realtime", chunk_s=0.002, faults=faults), send
        ),
        bus,
    )
    dev = CanDaq("virtual", channel)
    yield dev, daq, channel
    try:
        dev.close()
    finally:
        stop.set()
        daq.close()
        bus.shutdown()


@pytest.mark.realtime
def test_candaq_is_a_device_and_measures(hil):
    dev, _daq, _ = hil
    assert isinstance(dev, Device)
    dev.open()
    dev.configure(Circuit.FLOW, 70)
    r = record(dev, triangle(0.5, 0.5), 1000.0)
    assert r.complete and len(r) == 1001
    assert np.allclose(np.diff(r.t), 1e-3)
    assert r["flow"].max() == pytest.approx(20.0, rel=0.03)  # 50 % of 40 l/min
    assert np.median(r["p_p"]) == pytest.approx(70.0, abs=0.5)
    s = dev.read()
    assert s["oil_temp"] == pytest.approx(40.0, abs=0.5)
    assert dev.ping(1) < 0.05
    assert dev.health().ok
    dev.safe()
    dev.safe()  # idempotent


@pytest.mark.realtime
def test_garbage_unknown_ids_and_wrong_dlc_are_counted_not_fatal(hil):
    dev, _, channel = hil
    dev.open()
    dev.configure(Circuit.FLOW, 70)
    noise = can.Bus(interface="virtual", channel=channel)
    try:
        for i in range(20):
            noise.send(can.Message(arbitration_id=0x555, data=bytes([i]), is_extended_id=False))
            noise.send(can.Message(arbitration_id=0x181, data=b"\x01\x02", is_extended_id=False))
        r = record(dev, Hold(0.2, 0.3), 1000.0)
    finally:
        noise.shutdown()
    assert r.complete
    assert dev.counters["unknown_id"] == 20
    assert dev.counters["bad_frame"] == 20


@pytest.mark.realtime
@pytest.mark.parametrize("hil", [(Fault("no_answer", at_s=1.0),)], indirect=True)
def test_a_silent_daq_is_a_stale_heartbeat(hil):
    dev, _, _ = hil
    dev.open()
    dev.configure(Circuit.FLOW, 70)
    with pytest.raises(DeviceFault, match="heartbeat stale"):
        record(dev, Hold(0.2, 3.0), 1000.0)
    assert "heartbeat_stale" in dev.health().faults


def _ages_while(dev: CanDaq, duration_s: float) -> list[float]:
    ages, end = [], time.monotonic() + duration_s
    while time.monotonic() < end:
        ages.append(dev.status_age())
        time.sleep(0.002)
    return ages


def _idle_status(heartbeat: int) -> can.Message:
    """An idle DAQ's STATUS frame: ready, no circuit, no faults, no supply."""
    return message(
        "STATUS",
        ST_STATE=1,
        ST_CIRCUIT=0,
        ST_FAULTS=0,
        ST_HEARTBEAT=heartbeat,
        ST_OIL_TEMP=40.0,
        ST_SUPPLY=0.0,
    )


def _status_daq(channel: str, period_s: float):
    """A DAQ stub on the virtual bus that sends STATUS every ``period_s`` until its event
    is cleared; python-can's virtual bus stamps each frame with the send's time.time().
    Returns (running event, list of the time.monotonic() of each send)."""
    bus = can.Bus(interface="virtual", channel=channel)
    running = threading.Event()
    running.set()
    sent: list[float] = []

    def loop() -> None:
        hb = 0
        try:
            while running.is_set():
                hb = (hb + 1) & 0xFF
                bus.send(_idle_status(hb))
                sent.append(time.monotonic())
                time.sleep(period_s)
        finally:
            bus.shutdown()

    threading.Thread(target=loop, daemon=True).start()
    return running, sent


@pytest.mark.realtime
def test_heartbeats_unread_while_the_bench_froze_are_not_a_stale_heartbeat():
    """The bench frozen 150 ms (its receiver held on its lock, the watchdog asleep) while
    the DAQ kept its 10 ms heartbeat: when the watchdog wakes it first lets the receiver
    take the frames pending, and judges the newest one's own stamp, ~10 ms old: no fault.
    The age of the newest STATUS taken in before the freeze would be ≥ 150 ms."""
    channel = "vt-frozen-bench"
    running, _sent = _status_daq(channel, 0.01)
    dev = CanDaq("virtual", channel)
    try:
        dev.open()
        for _ in range(3):
            with dev._rx_cond:  # the receiver blocks on its next STATUS
                time.sleep(0.15)
            dev._check_alive()  # no DeviceFault
            assert dev.health().ok
    finally:
        running.clear()
        dev.close()


@pytest.mark.realtime
def test_heartbeats_that_stop_fault_within_the_limit():
    """The DAQ falls silent: no newer heartbeat is pending, the fault fires once the
    newest one's stamp is older than the limit, and before limit + the watchdog's 20 ms
    period + the receiver's 10 ms poll + 30 ms of scheduling on a loaded 2-core host.
    The silence begins while the bench is frozen (80 ms, the DAQ stops 10 ms into it):
    the age counts from the last heartbeat's stamp, not from its late arrival (which
    would put the fault ≥ 170 ms after the last heartbeat)."""
    from devices.base import HEARTBEAT_LIMIT_S

    for frozen in (False, True):
        channel = f"vt-silent-{frozen}"
        running, sent = _status_daq(channel, 0.01)
        dev = CanDaq("virtual", channel)
        try:
            dev.open()
            time.sleep(0.05)
            if frozen:
                with dev._rx_cond:
                    time.sleep(0.01)
                    running.clear()
                    time.sleep(0.07)
            else:
                running.clear()
            while True:
                try:
                    dev._check_alive()
                except DeviceFault as e:
                    faulted = time.monotonic()
                    assert "heartbeat stale" in str(e)
                    break
                time.sleep(0.02)  # the watchdog's period in _receive_stream
            late = faulted - sent[-1]
            assert late > HEARTBEAT_LIMIT_S
            assert late < HEARTBEAT_LIMIT_S + 0.02 + 0.01 + 0.03, late
        finally:
            running.clear()
            dev.close()


def test_a_frame_stamp_of_zero_or_from_another_clock_is_judged_by_arrival():
    dev = CanDaq("virtual", "vt-stamps")
    now = time.monotonic()
    for bad in (0.0, None, math.nan, time.time() - 3600, time.time() + 3600):
        assert dev._stamp(bad) == pytest.approx(now, abs=0.05)
    assert dev.counters["untrusted_stamps"] == 2
    # a stamp 50 ms ago in the wall clock is 50 ms ago in the monotonic one
    assert dev._stamp(time.time() - 0.05) == pytest.approx(time.monotonic() - 0.05, abs=0.01)
    assert dev._stamp(time.time() + 0.05) <= time.monotonic()  # never after its arrival


@pytest.mark.realtime
def test_statuses_queued_behind_a_busy_receiver_are_not_a_stale_heartbeat(monkeypatch):
    """The receiver held up for 70 ms (a collector pause, a slow host): the statuses the
    DAQ sent meanwhile are queued, so the heartbeat is not stale. Held up for longer than
    the timeout, it is (fail safe: nobody knows what the DAQ said)."""
    import devices.can.driver as cd

    channel = "vt-busy-receiver"
    daq_bus = can.Bus(interface="virtual", channel=channel)
    running = threading.Event()
    running.set()

    def daq() -> None:  # a DAQ that only sends its status at 50 Hz
        hb = 0
        while running.is_set():
            hb = (hb + 1) & 0xFF
            daq_bus.send(_idle_status(hb))
            time.sleep(1 / 50)

    stall = {"s": 0.0}
    real_decode = cd.decode

    def held_up_decode(msg):
        if stall["s"] and msg.arbitration_id == DB.get_message_by_name("STATUS").frame_id:
            s, stall["s"] = stall["s"], 0.0
            time.sleep(s)
        return real_decode(msg)

    monkeypatch.setattr(cd, "decode", held_up_decode)
    threading.Thread(target=daq, daemon=True).start()
    dev = CanDaq("virtual", channel)
    try:
        dev.open()
        wait_until(lambda: dev.status_age() < 0.03, what="a fresh status")
        stall["s"] = 0.05
        ages = _ages_while(dev, 0.4)
        # the newest status taken in ages while the receiver is held: 50 ms + one status
        # period (20 ms) + scheduling, under the limit; once it caught up, fresh again
        assert max(ages) < cd.HEARTBEAT_LIMIT_S
        assert ages[-1] < 0.045
        assert "heartbeat_stale" not in dev.health().faults
        stall["s"] = 0.15
        assert max(_ages_while(dev, 0.3)) > cd.HEARTBEAT_LIMIT_S
    finally:
        running.clear()
        dev.close()
        daq_bus.shutdown()


@pytest.mark.realtime
@pytest.mark.parametrize("hil", [(Fault("overpressure", at_s=1.0, value_bar=150),)], indirect=True)
def test_daq_fault_bits_raise(hil):
    dev, _, _ = hil
    dev.open()
    dev.configure(Circuit.FLOW, 70)
    with pytest.raises(DeviceFault, match="overpressure"):
        record(dev, Hold(0.2, 3.0), 1000.0)


@pytest.mark.realtime
def test_stop_ends_a_can_acquisition(hil):
    import threading

    dev, _, _ = hil
    dev.open()
    dev.configure(Circuit.FLOW, 70)
    threading.Timer(0.3, dev.stop).start()
    t0 = time.monotonic()
    n = sum(len(c) for c in dev.acquire(Hold(0.1, 5.0), 1000.0))
    assert time.monotonic() - t0 < 1.0 and n < 1000


@pytest.mark.realtime
def test_acquisitions_beyond_the_daq_are_refused_before_anything_moves(hil, tmp_path):
    from bench.recipe import load_recipe
    from bench.runner import execute
    from core.yamlspec import SpecError

    _, _, channel = hil
    recipe = load_recipe(DATA / "huge_step.yaml")  # 20 kHz for 25 s: beyond the buffer
    with pytest.raises(SpecError, match="exceed the DAQ buffer"):
        execute(
            recipe, "can", out=tmp_path, device_options={"interface": "virtual", "channel": channel}
        )


@pytest.mark.realtime
def test_a_recipe_runs_unchanged_on_the_can_device(hil, tmp_path):
    from bench.recipe import load_recipe
    from bench.runner import execute

    _, _, channel = hil
    result = execute(
        load_recipe(DATA / "can_flow.yaml"),
        "can",
        out=tmp_path,
        device_options={"interface": "virtual", "channel": channel, "trace": "asc"},
    )
    assert result.status == "passed", (result.reason, result.failed_checks)
    assert result.device == "can"
    # the bus traffic in python-can's ASC format: both directions, readable back
    frames = list(can.ASCReader(Path(result.record_dir) / "bus.asc"))
    sent = {f.arbitration_id for f in frames if not f.is_rx}
    assert {0x020, 0x030, 0x035} <= sent  # manifold, generator program, start
    assert 0x180 in {f.arbitration_id for f in frames if f.is_rx}
    device = json.loads((Path(result.record_dir) / "run.json").read_text())["device"]
    assert device["bus"]["interface"] == "virtual" and device["bus"]["channel"] == channel


def test_the_can_options_are_python_cans_own_bus_arguments():
    from bench.cli import build_parser
    from bench.cli.common import can_options

    args = build_parser().parse_args(
        [
            "run",
            "recipes/flow.yaml",
            "--device",
            "can",
            "--can-interface",
            "virtual",
            "--can-channel",
            "vt-x",
            "--can-bitrate",
            "500000",
            "--can-fd",
            "--can-bus-kwargs",
            "receive_own_messages=True",
            "--can-option",
            "port=29536",
            "--can-trace",
            "asc",
        ]
    )
    opts = can_options(args)
    assert opts["interface"] == "virtual" and opts["channel"] == "vt-x"
    assert opts["options"] == {
        "bitrate": 500000,
        "fd": True,
        "receive_own_messages": True,
        "port": 29536,
    }
    assert opts["trace"] == "asc"
    bad = bench(
        "run", "recipes/flow.yaml", "--device", "can", "--can-interface", "nonsense", "--json"
    )
    reason = json.loads(bad.stdout)["reason"]
    assert bad.returncode == 2 and "invalid choice: 'nonsense'" in reason and "socketcand" in reason


@pytest.mark.realtime
def test_a_new_session_takes_over_the_estop_an_earlier_one_latched(hil):
    """Two `bench run`s in a row on one rig: the first ends through safe() (e-stop
    latched on the DAQ), the second opens, sees the DAQ in its safe state, and its
    configure (MANIFOLD) clears the latch."""
    dev, _, channel = hil
    dev.open()
    dev.configure(Circuit.FLOW, 70)
    dev.close()  # close() ends through safe(): the DAQ latches the e-stop
    second = CanDaq("virtual", channel)
    with second:
        assert "estop" in faults_of(int(second.status["ST_FAULTS"]))
        assert second.health().faults == ()  # nothing for a precheck to refuse
        second.configure(Circuit.FLOW, 70)
        assert "estop" not in faults_of(int(second.status["ST_FAULTS"]))
        assert second.read()["p_p"] > 60.0


@pytest.mark.realtime
def test_reading_after_safe_is_no_fault_but_a_foreign_estop_is(hil):
    dev, _, channel = hil
    dev.open()
    dev.configure(Circuit.FLOW, 70)
    dev.safe()
    wait_until(lambda: dev.status.get("ST_FAULTS", 0) & 1, what="the DAQ's latched e-stop bit")
    # vented (the 10 Hz monitor frames catch up), and no DeviceFault: our own e-stop
    wait_until(lambda: dev.read()["p_p"] < 5.0, timeout=2, what="a vented supply")
    dev.configure(Circuit.FLOW, 70)
    other = can.Bus(interface="virtual", channel=channel)  # a second station's e-stop
    try:
        other.send(can.Message(arbitration_id=0, data=b"\x01", is_extended_id=False))
        wait_until(lambda: dev.health().faults, what="the foreign e-stop")
    finally:
        other.shutdown()
    assert "estop" in dev.health().faults
    with pytest.raises(DeviceFault, match="estop"):
        dev.read()
