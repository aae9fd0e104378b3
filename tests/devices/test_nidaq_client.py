"""A rig developer's own nidaqmx code against the served twin, in the spirit of
nidaqmx-python's examples: finite and continuous AI through ``Task.read`` (and
``READ_ALL_AVAILABLE``), AO writes, and the errors DAQmx's task state model gives."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import grpc
import nidaqmx
import pytest
from conftest import wait_until
from nidaqmx.constants import READ_ALL_AVAILABLE, AcquisitionType

from core.signals import SignalRange
from devices.hil.nidaq.server import NidaqHilServer
from devices.rigfile import load_rig
from twin.catalogue import from_catalogue

RIG = Path(__file__).resolve().parents[2] / "rigs" / "ni-example.yaml"

pytestmark = pytest.mark.realtime


@pytest.fixture
def served(realtime_process):
    """The twin of example-servo-40 as Dev1, in this process; (server, address)."""
    srv = NidaqHilServer(from_catalogue("example-servo-40"), SignalRange(), load_rig(RIG))
    port = srv.start()
    yield srv, f"127.0.0.1:{port}"
    srv.close()


def _task(address: str, name: str, channel: grpc.Channel | None = None) -> nidaqmx.Task:
    ch = channel or grpc.insecure_channel(address)
    return nidaqmx.Task(name, grpc_options=nidaqmx.GrpcSessionOptions(ch, name))


def test_finite_ai_through_task_read_and_its_timing_attributes(served):
    _, address = served
    with _task(address, "finite") as task:
        task.ai_channels.add_ai_voltage_chan("Dev1/ai0:1")
        task.timing.cfg_samp_clk_timing(
            1000, sample_mode=AcquisitionType.FINITE, samps_per_chan=500
        )
        assert task.timing.samp_quant_samp_per_chan == 500
        assert task.timing.samp_clk_rate == 1000
        assert task.timing.samp_quant_samp_mode == AcquisitionType.FINITE
        assert task.in_stream.channels_to_read.channel_names == ["Dev1/ai0", "Dev1/ai1"]
        task.start()
        first = task.read(number_of_samples_per_channel=100)
        assert len(first) == 2 and len(first[0]) == 100
        rest = task.read(number_of_samples_per_channel=READ_ALL_AVAILABLE)
        assert len(rest[0]) == 400  # a finite task: the samples still to come
        assert task.in_stream.total_samp_per_chan_acquired == 500
        assert task.in_stream.avail_samp_per_chan == 0
        task.wait_until_done(timeout=2)
    with _task(address, "one") as task:  # on demand: one value of one channel
        task.ai_channels.add_ai_voltage_chan("Dev1/ai0")
        assert isinstance(task.read(), float)
    with _task(address, "ci") as task:  # a counter through Task.read too
        task.ci_channels.add_ci_count_edges_chan("Dev1/ctr0")
        task.timing.cfg_samp_clk_timing(1000, samps_per_chan=50)
        counts = task.read(number_of_samples_per_channel=50)
        assert len(counts) == 50 and all(c >= 0 for c in counts)


def test_the_task_state_model_is_daqmxs(served):
    srv, address = served
    with _task(address, "ai") as task:
        with pytest.raises(nidaqmx.DaqError) as e:  # a name in use is not an attach
            _task(address, "ai")
        assert e.value.error_code == -200089
        task.ai_channels.add_ai_voltage_chan("Dev1/ai0")
        task.timing.cfg_samp_clk_timing(1000, samps_per_chan=2000)
        # a read of a task never started starts it
        assert len(task.read(number_of_samples_per_channel=50)) == 50
        with pytest.raises(nidaqmx.DaqError) as e:
            task.start()  # running already
        assert e.value.error_code == -200479
        with pytest.raises(nidaqmx.DaqReadError) as e:  # timeout: what there was
            task.read(number_of_samples_per_channel=1950, timeout=0.3)
        assert e.value.error_code == -200284
        assert 100 < e.value.samps_per_chan_read < 1950
        task.stop()  # synchronous: the twin's timing engine is free at once
        assert srv.rig.acquisition is None and srv.rig._pending is None
        task.start()
        assert len(task.read(number_of_samples_per_channel=10)) == 10
        task.stop()


def test_names_ignore_case_and_requests_are_bounded_before_they_expand(served):
    srv, address = served
    device = nidaqmx.system.Device(
        "dev1", grpc_options=nidaqmx.GrpcSessionOptions(grpc.insecure_channel(address), "")
    )
    assert "Dev1/ai0" in device.ai_physical_chans.channel_names
    with _task(address, "case") as task:
        task.ai_channels.add_ai_voltage_chan("dev1/AI0")
        assert task.channel_names == ["Dev1/ai0"]
        assert len(task.read(number_of_samples_per_channel=3)) == 3
    with _task(address, "big") as task:
        t0 = time.monotonic()
        with pytest.raises(nidaqmx.DaqError) as e:  # 780 kB: refused before expanding
            task.ai_channels.add_ai_voltage_chan(",".join(["Dev1/ai0:256"] * 60_000))
        assert e.value.error_code == -200168 and time.monotonic() - t0 < 1.0
        with pytest.raises(nidaqmx.DaqError) as e:
            task.ai_channels.add_ai_voltage_chan("Dev1/ai0:31, Dev1/ai0")  # 33 names
        assert e.value.error_code == -200168
        with pytest.raises(nidaqmx.DaqError) as e:
            task.ai_channels.add_ai_voltage_chan("")
        assert e.value.error_code == -200170
    with _task(address, "ao") as task:  # a second AO channel after the timing
        task.ao_channels.add_ao_voltage_chan("Dev1/ao0")
        task.timing.cfg_samp_clk_timing(1000, samps_per_chan=100)
        task.ao_channels.add_ao_voltage_chan("Dev1/ao1")
        assert task.write([[0.0] * 100, [0.5] * 100]) == 100
    with _task(address, "one-sample") as task:  # refused at its start, not on the twin
        task.ai_channels.add_ai_voltage_chan("Dev1/ai0")
        task.timing.cfg_samp_clk_timing(1000, samps_per_chan=1)
        with pytest.raises(nidaqmx.DaqError) as e:
            task.start()
        assert e.value.error_code == -200077
    assert srv.servicer.counters["errors"] >= 3


def test_continuous_ai_reads_all_available_and_overruns_as_daqmx_does(served):
    srv, address = served
    with _task(address, "cont") as task:
        task.ai_channels.add_ai_voltage_chan("Dev1/ai0:1")
        task.timing.cfg_samp_clk_timing(
            1000, sample_mode=AcquisitionType.CONTINUOUS, samps_per_chan=1000
        )
        assert task.timing.samp_quant_samp_mode == AcquisitionType.CONTINUOUS
        assert task.in_stream.input_buf_size == 10_000  # DAQmx's default at 1 kS/s
        task.start()
        got, t0 = 0, time.monotonic()
        # 0.7 s of samples in reads of what is there (the twin's pace is not asserted)
        while got < 700 and time.monotonic() - t0 < 10:
            data = task.read(number_of_samples_per_channel=READ_ALL_AVAILABLE)
            assert len(data) == 2
            got += len(data[0])
            time.sleep(0.05)
        got += len(task.read(number_of_samples_per_channel=100)[0])
        assert task.in_stream.total_samp_per_chan_acquired >= got >= 800
        assert not task.is_task_done()
        task.stop()
        assert srv.rig.acquisition is None
        # a client that falls behind its buffer: -200279, as DAQmx says it
        task.in_stream.input_buf_size = 100
        task.start()
        time.sleep(0.3)
        with pytest.raises(nidaqmx.DaqError) as e:
            task.read(number_of_samples_per_channel=10)
        assert e.value.error_code == -200279
        task.stop()
        task.start()  # a restart clears it
        assert len(task.read(number_of_samples_per_channel=10)[0]) == 10


def test_the_device_says_what_it_is_and_resets_and_self_tests(served):
    srv, address = served
    opts = nidaqmx.GrpcSessionOptions(grpc.insecure_channel(address), "")
    device = nidaqmx.system.Device("Dev1", grpc_options=opts)
    assert device.is_simulated is True
    assert device.serial_num == nidaqmx.system.Device("Dev1", grpc_options=opts).serial_num > 0
    assert device.product_category == nidaqmx.constants.ProductCategory.X_SERIES_DAQ
    assert device.bus_type == nidaqmx.constants.BusType.PCIE
    device.self_test_device()
    with _task(address, "cont") as task:
        task.ai_channels.add_ai_voltage_chan("Dev1/ai0")
        task.timing.cfg_samp_clk_timing(1000, sample_mode=AcquisitionType.CONTINUOUS)
        task.start()
        device.reset_device()  # aborts the task, keeps it
        assert srv.rig.acquisition is None and "cont" in srv.servicer.tasks
        task.start()
        assert len(task.read(number_of_samples_per_channel=5)) == 5


KILLED_CLIENT = """
import sys, time, grpc, nidaqmx
ch = grpc.insecure_channel(sys.argv[1])
for name in ("k-ai", "k-ao"):
    nidaqmx.Task(name, grpc_options=nidaqmx.GrpcSessionOptions(ch, name))
print("ready", flush=True)
time.sleep(60)
"""


def test_tasks_belong_to_their_clients_connection_and_go_with_it(served):
    srv, address = served
    mine = grpc.insecure_channel(address)
    keep = _task(address, "keep", mine)
    # a connection of its own (grpc shares one between a process's channels otherwise)
    other = grpc.insecure_channel(address, options=[("grpc.use_local_subchannel_pool", 1)])
    for name in ("a", "b"):
        _task(address, name, other)
    assert {"keep", "a", "b"} <= set(srv.servicer.tasks)
    other.close()  # the client ends without clearing its tasks
    wait_until(lambda: set(srv.servicer.tasks) == {"keep"}, timeout=5, what="a, b cleared")
    # a killed process: its connection ends with it, and so do its tasks
    p = subprocess.Popen(
        [sys.executable, "-c", KILLED_CLIENT, address], stdout=subprocess.PIPE, text=True
    )
    try:
        assert p.stdout is not None and p.stdout.readline().strip() == "ready"
        assert {"k-ai", "k-ao"} <= set(srv.servicer.tasks)
    finally:
        p.kill()
        p.wait()
    wait_until(lambda: set(srv.servicer.tasks) == {"keep"}, timeout=5, what="k-* cleared")
    keep.ai_channels.add_ai_voltage_chan("Dev1/ai0")  # the live client's task is untouched
    keep.close()
    assert not srv.servicer.tasks


def test_ao_writes_on_demand_and_hardware_timed_clocking_the_ai(served):
    _, address = served
    with _task(address, "hold") as hold:  # on demand: the value is held at once
        hold.ao_channels.add_ao_voltage_chan("Dev1/ao0", min_val=-10, max_val=10)
        assert hold.write(0.0) == 1
    with _task(address, "ao") as ao, _task(address, "ai") as ai:
        ao.ao_channels.add_ao_voltage_chan("Dev1/ao0", min_val=-10, max_val=10)
        ao.timing.cfg_samp_clk_timing(1000, samps_per_chan=300)
        assert ao.write([0.0] * 300) == 300  # hardware-timed: written, not started
        ai.ai_channels.add_ai_voltage_chan("Dev1/ai0")
        ai.timing.cfg_samp_clk_timing(1000, source="/Dev1/ao/SampleClock", samps_per_chan=300)
        ai.start()
        ao.start()
        data = ai.read(number_of_samples_per_channel=READ_ALL_AVAILABLE, timeout=3)
        assert len(data) == 300
        ao.wait_until_done(timeout=2)
        with pytest.raises(nidaqmx.DaqError) as e:
            ao.write([1.0] * 300)  # running until stopped: its buffer is fixed
        assert e.value.error_code == -200479
