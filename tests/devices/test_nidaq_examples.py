"""A rig developer's nidaqmx programs against the served twin, in the spirit of
nidaqmx-python's examples (analog_out, digital_in/out, synchronization/multi_function,
hardware-timed single point) with only the gRPC session options added — and a small
rig-software loop: on-demand AO for the valve, continuous AI, a supply-pressure PI
controller closing its loop through the twin.

The physics the checks rest on (rigs/ni-example.yaml, example-servo-40): ±10 V on
Dev1/ao0 is ±100 % command; Dev1/ai0 reads the spool, ±10 V = ±125 % stroke; the pressure
transmitters emit 4–20 mA for 0–400 bar through 249 Ω; Dev1/ao1 sets the supply, 0–10 V =
0–400 bar, ramped at the rig's 700 bar/s; the manifold's flow circuit is port0/line0 and
the supply valve port0/line4."""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import grpc
import nidaqmx
import numpy as np
import pytest
from nidaqmx._stubs import nidaqmx_pb2 as pb
from nidaqmx._stubs import nidaqmx_pb2_grpc as pb_grpc
from nidaqmx.constants import (
    READ_ALL_AVAILABLE,
    AcquisitionType,
    CurrentShuntResistorLocation,
    LineGrouping,
    RegenerationMode,
    TriggerType,
)
from nidaqmx.stream_readers import DigitalSingleChannelReader
from nidaqmx.stream_writers import AnalogSingleChannelWriter, DigitalSingleChannelWriter
from session_pb2 import Session

from core.signals import SignalRange
from devices.hil.nidaq.server import NidaqHilServer
from devices.rigfile import load_rig
from twin.catalogue import from_catalogue

RIG = Path(__file__).resolve().parents[2] / "rigs" / "ni-example.yaml"

pytestmark = pytest.mark.realtime

#: the spool transducer: volts → relative stroke (±10 V = ±1.25)
SPOOL_PER_V = 1.25 / 10
#: 4–20 mA = 0–400 bar
BAR_PER_A = 400 / 0.016


@pytest.fixture
def served(realtime_process):
    """The twin of example-servo-40 as Dev1, in this process; (server, channel)."""
    srv = NidaqHilServer(from_catalogue("example-servo-40"), SignalRange(), load_rig(RIG))
    port = srv.start()
    channel = grpc.insecure_channel(f"127.0.0.1:{port}")
    yield srv, channel
    channel.close()
    srv.close()


def task(channel: grpc.Channel, name: str) -> nidaqmx.Task:
    return nidaqmx.Task(name, grpc_options=nidaqmx.GrpcSessionOptions(channel, name))


def pressure_chan(t: nidaqmx.Task, physical: str) -> None:
    t.ai_channels.add_ai_current_chan(
        physical,
        min_val=0.0,
        max_val=0.02,
        shunt_resistor_loc=CurrentShuntResistorLocation.EXTERNAL,
        ext_shunt_resistor_val=249.0,
    )


def bar(current_a: object) -> np.ndarray:
    return (np.asarray(current_a, float) - 0.004) * BAR_PER_A


def ni_error(e: grpc.RpcError) -> int:
    return int(dict(e.trailing_metadata() or ())["ni-error"])


# ---- analogue output ----------------------------------------------------------------------
def test_continuous_ao_regenerates_its_buffer_and_the_spool_follows_it(served):
    """cont_gen_voltage_wfm_int_clk: a sine written once, generated over and over."""
    _, ch = served
    rate, n = 2000.0, 400  # 0.2 s of buffer: a 5 Hz sine, one period
    with task(ch, "ao") as ao, task(ch, "ai") as ai:
        ao.ao_channels.add_ao_voltage_chan("Dev1/ao0")
        ao.timing.cfg_samp_clk_timing(rate, sample_mode=AcquisitionType.CONTINUOUS)
        assert ao.timing.samp_clk_rate == rate
        assert ao.out_stream.regen_mode == RegenerationMode.ALLOW_REGENERATION
        ao.write(4.0 * np.sin(2 * np.pi * np.arange(n) / n))  # ±40 % command
        assert ao.out_stream.output_buf_size == n  # auto-sized by the first write
        ao.start()
        ai.ai_channels.add_ai_voltage_chan("Dev1/ai0")
        ai.timing.cfg_samp_clk_timing(rate, sample_mode=AcquisitionType.CONTINUOUS)
        spool = np.array(ai.read(number_of_samples_per_channel=1200, timeout=5)) * SPOOL_PER_V
        generated = ao.out_stream.total_samp_per_chan_generated
        assert generated > n  # past the buffer's end: regenerated
        assert not ao.is_task_done()
        ao.stop()
    # the spool follows the 5 Hz sine: at 5 Hz the valve (f−3dB ≈ 85 Hz) passes it
    # with |G| within 1 % of 1, so its amplitude is the command's 40 % (± 2 %: noise
    # 2e-4 and the sample grid's 0.1 % peak error at 400 samples a period)
    assert 0.38 < (spool.max() - spool.min()) / 2 < 0.42


def test_non_regenerating_ao_takes_each_sample_once_and_underflows_as_daqmx(served):
    """cont_gen_voltage_wfm_int_clk_non_regen: fed block by block; a write waits for
    space (−200292 at its timeout); when the program stops feeding, the generation stops
    with −200290 and the output holds its last sample. At 250 Hz the 200-sample buffer
    holds 0.8 s: each write is back well before the generation has drained it unless
    this process stops that long (at 1 kHz a 0.2 s stall of a loaded host underflowed
    it, 401 samples due and 400 written)."""
    srv, ch = served
    with task(ch, "ao") as ao:
        ao.ao_channels.add_ao_voltage_chan("Dev1/ao0")
        ao.out_stream.regen_mode = RegenerationMode.DONT_ALLOW_REGENERATION
        ao.timing.cfg_samp_clk_timing(250.0, sample_mode=AcquisitionType.CONTINUOUS)
        written = ao.write(np.zeros(200))  # the buffer: 200 samples
        ao.start()
        for level in (0.5, 1.0, 1.5):
            written += ao.write(np.full(200, level), timeout=3)
            assert ao.out_stream.total_samp_per_chan_generated <= written
        # 800 written: the last block ends 3.2 s after the start; then it runs dry
        with pytest.raises(nidaqmx.DaqError) as e:
            ao.wait_until_done(timeout=5)
        assert e.value.error_code == -200290
        assert ao.out_stream.total_samp_per_chan_generated == written == 800
        with pytest.raises(nidaqmx.DaqError) as e:  # reported until stopped
            ao.write(np.zeros(10))
        assert e.value.error_code == -200290
        ao.stop()
        # the output holds the last sample generated: 1.5 V
        assert srv.rig.ao["Dev1/ao0"] == pytest.approx(1.5)
        # a writer far ahead of the clock: the buffer (200) and the device's AO FIFO
        # (8191 samples) full, the next write cannot be taken by its timeout. At 100 Hz
        # the generation frees a sample of the buffer every 10 ms: the space read just
        # after the refused write is still short of a block unless this process stops
        # for up to 2 s in between (at 1 kHz a 0.2 s stall of a loaded host freed it)
        ao.timing.cfg_samp_clk_timing(100.0, sample_mode=AcquisitionType.CONTINUOUS)
        ao.write(np.zeros(200))
        ao.start()
        with pytest.raises(nidaqmx.DaqError) as e:
            for _ in range(60):  # 12 000 samples: 120 s at 100 Hz, written in far less
                ao.write(np.zeros(200), timeout=0.0)
        assert e.value.error_code == -200292
        assert ao.out_stream.space_avail < 200
        ao.stop()


def test_finite_ao_with_auto_start_and_on_demand_updates(served):
    """gen_voltage_wfm_int_clk with write(auto_start=True); voltage_update on demand."""
    srv, ch = served
    with task(ch, "fin") as ao:
        ao.ao_channels.add_ao_voltage_chan("Dev1/ao0")
        ao.timing.cfg_samp_clk_timing(1000.0, samps_per_chan=100)
        assert ao.write(np.linspace(0.0, 2.0, 100), auto_start=True) == 100
        ao.wait_until_done(timeout=3)
        assert ao.out_stream.total_samp_per_chan_generated == 100
        assert srv.rig.ao["Dev1/ao0"] == 2.0  # the last sample, held
        ao.stop()
    with task(ch, "upd") as ao:
        ao.ao_channels.add_ao_voltage_chan("Dev1/ao0", min_val=-10, max_val=10)
        ao.write(1.25)  # one value: auto-started, held at once
        assert srv.rig.ao["Dev1/ao0"] == 1.25
        assert srv.rig.device._command == pytest.approx(0.125)
        with pytest.raises(nidaqmx.DaqError) as e:
            ao.write(11.0)
        assert e.value.error_code == -200077


# ---- digital I/O ---------------------------------------------------------------------------
def test_digital_lines_switch_the_rigs_manifold_and_supply_and_read_back(served):
    """write_dig_lines / read_dig_port / write_dig_port on port0, wired as the rig file
    says: line0 the flow circuit, line4 the supply valve."""
    srv, ch = served
    with task(ch, "sp") as sp, task(ch, "do") as do, task(ch, "di") as di, task(ch, "pp") as pp:
        sp.ao_channels.add_ao_voltage_chan("Dev1/ao1", min_val=0, max_val=10)
        sp.write(2.5)  # 100 bar
        do.do_channels.add_do_chan("Dev1/port0/line0")
        do.do_channels.add_do_chan("Dev1/port0/line4")
        assert do.out_stream.do_num_booleans_per_chan == 1
        do.write([True, True])
        di.di_channels.add_di_chan("Dev1/port0", line_grouping=LineGrouping.CHAN_FOR_ALL_LINES)
        assert di.in_stream.di_num_booleans_per_chan == 32
        assert di.read() == 0x11  # lines 0 and 4 high
        assert do.read() == [True, True]  # an output's lines read back
        pressure_chan(pp, "Dev1/ai4")
        deadline = time.monotonic() + 3  # 100 bar at 700 bar/s, then settling
        while abs(bar(pp.read()) - 100) > 1 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert srv.rig.device.circuit.value == "flow"
        assert abs(bar(pp.read()) - 100) < 1  # p_P's accuracy 0.1 % FS = 0.4 bar
        with task(ch, "port") as port:  # the whole port as one word: all low
            port.do_channels.add_do_chan(
                "Dev1/port0", line_grouping=LineGrouping.CHAN_FOR_ALL_LINES
            )
            port.write(0)
        assert di.read() == 0
        deadline = time.monotonic() + 3
        while bar(pp.read()) > 1 and time.monotonic() < deadline:  # supply dumped
            time.sleep(0.05)
        assert bar(pp.read()) < 1
    with task(ch, "lines") as lines:
        lines.di_channels.add_di_chan(
            "Dev1/port1/line0:3", line_grouping=LineGrouping.CHAN_PER_LINE
        )
        assert lines.read() == [False] * 4  # nothing drives them: pulled down
        with pytest.raises(nidaqmx.DaqError) as e:
            lines.di_channels.add_di_chan("Dev1/port3/line0")
        assert e.value.error_code == -200170
        with task(ch, "drive") as drive:  # port1/line2 driven high, read on a clock
            drive.do_channels.add_do_chan("Dev1/port1/line2")
            drive.write(True)
            # cont_acq_dig_lines_int_clk: the lines sampled continuously
            lines.timing.cfg_samp_clk_timing(1000.0, sample_mode=AcquisitionType.CONTINUOUS)
            lines.start()
            data = lines.read(number_of_samples_per_channel=100, timeout=5)
            lines.stop()
        assert [set(row) for row in data] == [{False}, {False}, {True}, {False}]


def test_digital_and_analogue_stream_readers_and_writers(served):
    """The stream writers and readers rig code uses for ports and lines (u8, u16, u32,
    one line) and an analogue writer that starts its task."""
    srv, ch = served
    with task(ch, "out") as out, task(ch, "in") as inp, task(ch, "line") as line:
        out.do_channels.add_do_chan("Dev1/port1", line_grouping=LineGrouping.CHAN_FOR_ALL_LINES)
        inp.di_channels.add_di_chan("Dev1/port1", line_grouping=LineGrouping.CHAN_FOR_ALL_LINES)
        line.di_channels.add_di_chan("Dev1/port1/line7")
        writer = DigitalSingleChannelWriter(out.out_stream)
        reader = DigitalSingleChannelReader(inp.in_stream)
        writer.write_one_sample_port_byte(0xA5)
        assert reader.read_one_sample_port_byte() == 0xA5
        assert reader.read_one_sample_port_uint32() == 0xA5
        assert DigitalSingleChannelReader(line.in_stream).read_one_sample_one_line() is True
        writer.write_one_sample_port_uint16(0x0F)  # port1 has 8 lines: the low byte
        assert reader.read_one_sample_port_uint16() == 0x0F
        writer.write_one_sample_port_uint32(0)
        assert reader.read_one_sample_port_byte() == 0
    with task(ch, "ao") as ao:
        ao.ao_channels.add_ao_voltage_chan("Dev1/ao2", min_val=0, max_val=10)
        ao.timing.cfg_samp_clk_timing(1000.0, samps_per_chan=50)
        AnalogSingleChannelWriter(ao.out_stream, auto_start=True).write_many_sample(
            np.linspace(0.0, 5.0, 50)
        )
        ao.wait_until_done(timeout=3)
        assert ao.out_stream.total_samp_per_chan_generated == 50
    assert srv.rig.ao["Dev1/ao2"] == pytest.approx(5.0)  # the load valve held at 50 %


# ---- AI/AO synchronisation -----------------------------------------------------------------
def test_ao_on_the_ai_start_trigger_is_aligned_with_the_ai_samples(served):
    """ai_ao_sync: AO continuous on /Dev1/ai/StartTrigger, started first; AI continuous;
    the AO's step at its sample 100 shows in the spool from the AI's sample 101 on."""
    _, ch = served
    with task(ch, "ai") as ai, task(ch, "ao") as ao:
        ai.ai_channels.add_ai_voltage_chan("Dev1/ai0")
        ai.timing.cfg_samp_clk_timing(1000.0, sample_mode=AcquisitionType.CONTINUOUS)
        ao.ao_channels.add_ao_voltage_chan("Dev1/ao0")
        ao.timing.cfg_samp_clk_timing(1000.0, sample_mode=AcquisitionType.CONTINUOUS)
        ao.triggers.start_trigger.cfg_dig_edge_start_trig("/Dev1/ai/StartTrigger")
        assert ao.triggers.start_trigger.trig_type == TriggerType.DIGITAL_EDGE
        assert ao.triggers.start_trigger.dig_edge_src == "/Dev1/ai/StartTrigger"
        ao.write(np.r_[np.zeros(100), np.full(100, 5.0)])  # a 0.2 s square, 0 / 50 %
        ao.start()  # armed: waits for the AI's start
        time.sleep(0.1)
        assert ao.out_stream.total_samp_per_chan_generated == 0
        ai.start()
        spool = np.array(ai.read(number_of_samples_per_channel=400, timeout=5)) * SPOOL_PER_V
        ai.stop()
        ao.stop()
    # a DAC holds sample k from k/rate to (k+1)/rate: the command steps at t = 0.100 s;
    # AI sample 100 is taken at that instant (before the spool moves), 101 after
    # 1 ms of the valve's response (t90 ≈ 7 ms: 5–25 % of the step)
    assert np.all(np.abs(spool[:101]) < 0.005)  # noise 2e-4, nothing moved
    assert 0.02 < spool[101] < 0.15
    assert spool[150] == pytest.approx(0.5, abs=0.01)  # settled at 50 %
    assert spool[200] > 0.49 and spool[201] < 0.45  # and down again from sample 200 on
    assert spool[250] == pytest.approx(0.0, abs=0.01)
    assert spool[350] == pytest.approx(0.5, abs=0.01)  # regenerated: the next period


def test_ai_ao_sync_with_an_every_n_samples_callback_reading_the_ai(served):
    """ai_ao_sync as the example writes it: the AI read in its every-N-samples callback,
    the AO continuous on the AI's start trigger."""
    _, ch = served
    reads: list[int] = []
    with task(ch, "ai") as ai, task(ch, "ao") as ao:

        def callback(task_handle, event_type, number_of_samples, callback_data):
            reads.append(len(ai.read(number_of_samples_per_channel=number_of_samples)))
            return 0

        ai.ai_channels.add_ai_voltage_chan("Dev1/ai0")
        ai.timing.cfg_samp_clk_timing(1000.0, sample_mode=AcquisitionType.CONTINUOUS)
        ai.register_every_n_samples_acquired_into_buffer_event(100, callback)
        device = ai.devices[0]
        assert device.product_category == nidaqmx.constants.ProductCategory.X_SERIES_DAQ
        ao.ao_channels.add_ao_voltage_chan("Dev1/ao0")
        ao.timing.cfg_samp_clk_timing(1000.0, sample_mode=AcquisitionType.CONTINUOUS)
        ao.triggers.start_trigger.cfg_dig_edge_start_trig(f"/{device.name}/ai/StartTrigger")
        ao.write(np.sin(2 * np.pi * 10 * np.arange(1000) / 1000))
        ao.start()
        ai.start()
        deadline = time.monotonic() + 10
        while sum(reads) < 500 and time.monotonic() < deadline:
            time.sleep(0.02)
        ai.stop()
        ao.stop()
    assert sum(reads) >= 500 and set(reads) == {100}  # each event: 100 more samples


def test_ao_on_the_ai_sample_clock_and_independent_clocks(served):
    """AO finite on /Dev1/ai/SampleClock (one clock, so one sample each), and an AI task
    on its own clock at another rate beside them."""
    _, ch = served
    with task(ch, "ai") as ai, task(ch, "ao") as ao, task(ch, "slow") as slow:
        ai.ai_channels.add_ai_voltage_chan("Dev1/ai0")
        ai.timing.cfg_samp_clk_timing(1000.0, sample_mode=AcquisitionType.CONTINUOUS)
        ao.ao_channels.add_ao_voltage_chan("Dev1/ao0")
        ao.timing.cfg_samp_clk_timing(1000.0, samps_per_chan=50)
        assert ao.timing.samp_clk_src == "OnboardClock"
        ao.timing.samp_clk_src = "/Dev1/ai/SampleClock"  # the property, as rig code sets it
        assert ao.timing.samp_clk_src == "/Dev1/ai/SampleClock"
        ao.write(np.full(50, 2.0))
        ao.start()
        ai.start()
        slow.ai_channels.add_ai_voltage_chan("Dev1/ai1")
        slow.timing.cfg_samp_clk_timing(250.0, samps_per_chan=25)  # its own clock
        slow.start()
        assert len(ai.read(number_of_samples_per_channel=200, timeout=5)) == 200
        ao.wait_until_done(timeout=3)
        assert ao.out_stream.total_samp_per_chan_generated == 50
        assert len(slow.read(number_of_samples_per_channel=READ_ALL_AVAILABLE, timeout=3)) == 25
        with pytest.raises(nidaqmx.DaqError) as e:  # faster than the running clock
            with task(ch, "fast") as fast:
                fast.ai_channels.add_ai_voltage_chan("Dev1/ai2")
                fast.timing.cfg_samp_clk_timing(5000.0, sample_mode=AcquisitionType.CONTINUOUS)
                fast.start()
        assert e.value.error_code == -50103


# ---- hardware-timed single point -----------------------------------------------------------
def test_hardware_timed_single_point_waits_for_each_clock_and_reports_lateness(served):
    srv, ch = served
    stub = pb_grpc.NiDAQmxStub(ch)
    with task(ch, "hwtsp") as ai:
        pressure_chan(ai, "Dev1/ai4")
        # 20 Hz: a loop of a wait and a read keeps pace even on a loaded test host
        ai.timing.cfg_samp_clk_timing(20.0, sample_mode=AcquisitionType.HW_TIMED_SINGLE_POINT)
        assert ai.timing.samp_quant_samp_mode == AcquisitionType.HW_TIMED_SINGLE_POINT
        ai.start()
        t0 = time.monotonic()
        wait = pb.WaitForNextSampleClockRequest(task=Session(name="hwtsp"), timeout=1.0)
        # the waits alone: a read waits for the twin's sample, which a loaded host may
        # deliver late (its lateness is the loop's, measured in --stats, not asserted)
        for _ in range(5):
            assert stub.WaitForNextSampleClock(wait).is_late is False
        elapsed = time.monotonic() - t0
        # five clocks of 50 ms: the loop is paced by the clock (at least 4 periods)
        assert elapsed >= 0.2
        values = [ai.read() for _ in range(3)]  # one new sample each
        assert all(isinstance(v, float) for v in values)
        with pytest.raises(grpc.RpcError):  # those reads took sample clocks: late now
            stub.WaitForNextSampleClock(wait)
        time.sleep(0.22)  # miss four sample clocks
        with pytest.raises(grpc.RpcError) as e:
            stub.WaitForNextSampleClock(wait)
        assert ni_error(e.value) == -209803  # three or more missed
        assert stub.WaitForNextSampleClock(wait).is_late is False  # back on the clock
        with pytest.raises(nidaqmx.DaqError):
            ai.read(number_of_samples_per_channel=5)  # one sample a clock
        ai.stop()
    with task(ch, "hwtsp-ao") as ao:  # an AO loop: each value written between clocks
        ao.ao_channels.add_ao_voltage_chan("Dev1/ao0")
        ao.timing.cfg_samp_clk_timing(20.0, sample_mode=AcquisitionType.HW_TIMED_SINGLE_POINT)
        ao.write(0.0)  # one value, auto-started
        wait = pb.WaitForNextSampleClockRequest(task=Session(name="hwtsp-ao"), timeout=1.0)
        for v in (0.5, 1.0, 1.5):
            assert stub.WaitForNextSampleClock(wait).is_late is False
            ao.write(v)
        assert srv.rig.ao["Dev1/ao0"] == 1.5
        with pytest.raises(nidaqmx.DaqError):
            ao.write([0.0, 0.1])  # one sample a clock
    with task(ch, "buffered") as ai:  # a buffered task has no single-point wait
        ai.ai_channels.add_ai_voltage_chan("Dev1/ai0")
        ai.timing.cfg_samp_clk_timing(1000.0, sample_mode=AcquisitionType.CONTINUOUS)
        ai.start()
        with pytest.raises(grpc.RpcError) as e:
            stub.WaitForNextSampleClock(
                pb.WaitForNextSampleClockRequest(task=Session(name="buffered"), timeout=1.0)
            )
        assert ni_error(e.value) == -200863


def test_what_the_device_lacks_is_the_daqmx_error_of_a_device_without_it(served):
    _, ch = served
    with task(ch, "t") as t:
        with pytest.raises(nidaqmx.DaqError) as e:
            t.ai_channels.add_ai_thrmcpl_chan("Dev1/ai0")
        assert e.value.error_code == -200431
        t.ai_channels.add_ai_voltage_chan("Dev1/ai0")
        with pytest.raises(nidaqmx.DaqError) as e:  # on demand: no buffer to count in
            t.register_every_n_samples_acquired_into_buffer_event(100, lambda *a: 0)
        assert e.value.error_code == -200848
        t.timing.cfg_samp_clk_timing(1000.0, sample_mode=AcquisitionType.CONTINUOUS)
        with pytest.raises(nidaqmx.DaqError) as e:  # an input's samples are not transferred
            t.register_every_n_samples_transferred_from_buffer_event(100, lambda *a: 0)
        assert e.value.error_code == -200981
        with pytest.raises(nidaqmx.DaqError) as e:
            _ = t.timing.ai_conv_rate
        assert e.value.error_code == -200452
    with task(ch, "do") as do:  # digital outputs are written on demand only
        do.do_channels.add_do_chan("Dev1/port0/line7")
        with pytest.raises(nidaqmx.DaqError) as e:
            do.timing.cfg_samp_clk_timing(1000.0)
        assert e.value.error_code == -200077


# ---- a small rig-software loop -------------------------------------------------------------
@contextmanager
def rig_tasks(
    channel: grpc.Channel,
) -> Iterator[tuple[nidaqmx.Task, nidaqmx.Task, nidaqmx.Task, nidaqmx.Task]]:
    """What rig software opens: the manifold's and supply's lines (port0/line0:4, one
    channel each), the valve command (AO0, ±10 V), the supply setpoint (AO1, 0–10 V)
    and an AI task with no channel yet; closed on leaving."""
    with (
        task(channel, "lines") as lines,
        task(channel, "cmd") as cmd,
        task(channel, "sp") as sp,
        task(channel, "ai") as ai,
    ):
        lines.do_channels.add_do_chan(
            "Dev1/port0/line0:4", line_grouping=LineGrouping.CHAN_PER_LINE
        )
        cmd.ao_channels.add_ao_voltage_chan("Dev1/ao0", min_val=-10, max_val=10)
        sp.ao_channels.add_ao_voltage_chan("Dev1/ao1", min_val=0, max_val=10)
        yield lines, cmd, sp, ai


def test_a_rig_programs_supply_pressure_controller_closes_its_loop_through_the_twin(served):
    """What rig software does: the manifold and supply valve on DO, the valve command on
    demand (AO0), p_P and the flow acquired continuously (AI4, AI1), and a PI controller
    on the supply setpoint (AO1) taking p_P to 150 bar, then to 100 bar, while the valve
    draws flow."""
    srv, ch = served
    rate, period = 1000.0, 0.02
    with rig_tasks(ch) as (lines, cmd, sp, ai):
        cmd.write(0.0)
        sp.write(0.0)
        lines.write([True, False, False, False, True])  # flow circuit, supply on
        pressure_chan(ai, "Dev1/ai4")
        ai.ai_channels.add_ai_voltage_chan("Dev1/ai1")  # flow: ±10 V = ±100 l/min
        ai.timing.cfg_samp_clk_timing(rate, sample_mode=AcquisitionType.CONTINUOUS)
        ai.start()
        cmd.write(2.0)  # 20 % command: the valve draws flow from the supply
        # A discrete PI at a 20 ms period with the target as feed-forward; the integral
        # (anti-windup: only within 20 bar of the target, at most ±20 bar) removes what
        # the relief valve and the transmitter leave. Each cycle waits for 20 ms of new
        # samples and takes what else is there (READ_ALL_AVAILABLE, as rig software
        # that must not fall behind), using the newest 20 ms. With the supply as the
        # plant (p = setpoint once ramped, a cycle or two late) the loop gain a cycle is
        # kp + ki·T = 0.4: stable with up to two cycles of delay (limit 0.62), and the
        # error shrinks by 1 − ki·T/(1 + kp) = 0.83 a cycle.
        kp, ki = 0.2, 10.0  # [bar/bar], [1/s]
        n_period = round(rate * period)
        integral, logs = 0.0, {}
        for target in (150.0, 100.0):
            p_log, q_log = [], []
            for _ in range(60):  # at least 1.2 s of the twin's samples
                block = np.array(ai.read(number_of_samples_per_channel=n_period, timeout=3))
                more = ai.read(number_of_samples_per_channel=READ_ALL_AVAILABLE)
                if more[0]:
                    block = np.hstack([block, np.array(more)])
                p_log.append(bar(block[0]))
                q_log.append(block[1] * 10.0)
                error = target - float(np.mean(p_log[-1][-n_period:]))
                if abs(error) < 20.0:
                    integral = float(np.clip(integral + ki * error * period, -20.0, 20.0))
                # the P term bounded as the integral is: far from the target the
                # setpoint is the target, and the supply's own ramp does the approach
                step = kp * float(np.clip(error, -20.0, 20.0))
                setpoint = float(np.clip(target + step + integral, 0.0, 400.0))
                sp.write(setpoint / 40.0)  # 0–10 V = 0–400 bar
            logs[target] = (np.concatenate(p_log), np.concatenate(q_log))
        ai.stop()
        cmd.write(0.0)
        lines.write([False] * 5)
    for target, (p_log, q_log) in logs.items():
        p_end = np.mean(p_log[-200:])  # the last 0.2 s
        # the supply ramps at 700 bar/s (150 bar in 0.21 s, ≤ 11 cycles), leaving ≥ 45
        # cycles: a ≤ 20 bar error shrinks to 20·0.83^45 = 0.005 bar. Beside it the
        # mean of 200 samples of a transmitter with 0.05 bar noise (σ 0.004 bar) and
        # 16-bit steps (0.006 bar over 4–20 mA): 0.1 bar (0.025 % FS) bounds them.
        assert abs(p_end - target) < 0.1, (target, repr(np.round(p_log[::20], 2).tolist()))
        assert max(p_log) < max(logs) + 20  # no overshoot beyond 20 bar
        # 20 % command at p_P (ΔP ≈ p_P across the valve's two edges; rated 40 l/min at
        # 70 bar): Q ≈ 0.2·40·√(p/70); 11.7 l/min at 150 bar, 9.6 at 100 bar
        q_expect = 0.2 * 40 * np.sqrt(target / 70)
        assert np.mean(q_log[-200:]) == pytest.approx(q_expect, rel=0.25)
    assert srv.rig.engine is None  # the AI stopped: the timing engine is free


def test_a_manifold_switched_while_the_supply_settles_acts_before_the_next_task(served):
    """Rig software raises the supply (AO1), switches the manifold to the blocked circuit
    (DO) while the twin still ramps and settles the supply, and starts an acquisition
    at once: the acquisition's samples are the blocked circuit's — no flow through the
    meter, A and B apart — as a rig's solenoid valves switch when their lines are
    written. (The served twin used to take the new lines up only once it had settled
    the supply and after the task had run: a whole acquisition in the last circuit.)"""
    _, ch = served
    with rig_tasks(ch) as (lines, cmd, sp, ai):
        sp.write(70 / 40.0)  # 0–10 V = 0–400 bar
        lines.write([True, False, False, False, True])  # flow circuit, supply on
        cmd.write(2.0)  # 20 %: about 8 l/min through the meter
        time.sleep(1.5)  # settled at 70 bar
        sp.write(100 / 40.0)  # the twin now ramps the supply and waits for it to settle
        lines.write([False, True, False, False, True])  # blocked, while it does
        ai.ai_channels.add_ai_voltage_chan("Dev1/ai1")  # flow: ±10 V = ±100 l/min
        pressure_chan(ai, "Dev1/ai2")
        pressure_chan(ai, "Dev1/ai3")
        ai.timing.cfg_samp_clk_timing(1000, sample_mode=AcquisitionType.FINITE, samps_per_chan=200)
        ai.start()
        flow_v, ia, ib = (np.asarray(x) for x in ai.read(200, timeout=10.0))
        cmd.write(0.0)
        lines.write([False] * 5)
    flow = flow_v[100:] * 10.0  # the last 100 ms: past the meter's lag
    # blocked: no flow through the meter (its noise is 0.02 l/min rms); the 20 % command
    # opens P to A, so A and B stand tens of bar apart
    assert abs(float(np.mean(flow))) < 0.2, float(np.mean(flow))
    assert float(np.mean(bar(ia) - bar(ib))) > 20.0
