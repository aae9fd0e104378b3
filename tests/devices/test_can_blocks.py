"""Buffered acquisition over CAN (devices/can/blocks): blocks checked and timed by the DAQ
clock, refused when damaged, resent when lost, and the DAQ buffer's limit."""

from __future__ import annotations

import json
from pathlib import Path

import can
import numpy as np
import pytest
from conftest import bench

from devices.base import Circuit, DeviceFault, record
from devices.can.blocks import (
    CHANNEL_SCALE,
    DAQ_BUFFER_WORDS,
    BlockAssembler,
    BlockError,
    block_frames,
    channels_of,
    mask_of,
    samples_per_block,
    to_counts,
)
from devices.can.driver import CanDaq
from devices.can.protocol import (
    DB,
    decode,
)
from devices.hil.twin_daq import TwinDaq, serve_on_bus
from devices.twin import TwinDevice
from devices.waveforms import Steps

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "tests" / "data"


def _blocks(rows, spb, rate=10_000.0, clock0=3.25):
    """Every frame of a buffered acquisition of ``rows``, block after block, decoded."""
    out = []
    for b in range(0, -(-len(rows) // spb)):
        chunk = rows[b * spb : (b + 1) * spb]
        out += [decode(f) for f in block_frames(b, chunk, clock0 + b * spb / rate)]
    return out


def test_blocks_carry_samples_checked_and_timed_by_the_daq_clock():
    channels = ("command", "spool", "flow", "p_a", "p_b", "p_p")
    assert mask_of(channels) == 0b111111 and channels_of(0b111111) == channels
    rng = np.random.default_rng(1)
    n = 1000
    values = np.column_stack(
        [rng.uniform(-1, 1, n), rng.uniform(-1, 1, n), rng.uniform(-40, 40, n)]
        + [rng.uniform(0, 200, n) for _ in range(3)]
    )
    counts = to_counts(values, channels)
    spb = samples_per_block(len(channels))
    # frames packed in the DBC's layout are byte for byte what cantools encodes
    blk = DB.get_message_by_name("BLK_DATA")
    words = counts[:spb].ravel().tolist()
    for i, f in enumerate(block_frames(700, counts[:spb], 0.0)[:-1]):
        w = dict(zip(("BD_W0", "BD_W1", "BD_W2"), words[3 * i : 3 * i + 3], strict=True))
        assert bytes(f.data) == blk.encode({"BD_BLOCK": 700, **w})
    asm = BlockAssembler(n, channels, 10_000.0)
    # the clock wraps (16.78 s) within the acquisition: unwrapped against the grid
    for name, sig in _blocks(counts, spb, clock0=16.77):
        asm.add(name, sig)
    index, t, x = asm.take(10 * n)
    assert index == 0 and asm.complete
    # one count of each channel's scaling is what the transfer may change
    lsb = np.array([3.125e-5, 3.125e-5, 0.005, 0.02, 0.02, 0.02])
    assert np.all(np.abs(x - values) <= lsb / 2 + 1e-12)
    # the DAQ's times: its clock counts µs, so the grid holds to a µs
    assert np.max(np.abs(t - np.arange(n) / 1e4)) < 1e-6
    assert asm.clock_error_max_s < 1e-6


def test_a_block_short_of_a_frame_or_with_a_bad_checksum_is_refused():
    channels = ("command", "spool", "flow", "p_a", "p_b", "p_p")
    counts = to_counts(np.zeros((64, 6)), channels)
    frames = _blocks(counts, samples_per_block(6))
    short = BlockAssembler(64, channels, 1e4)
    with pytest.raises(BlockError, match="block 0: 31 of 32 frames"):
        for i, (name, sig) in enumerate(frames):
            if i != 5:
                short.add(name, sig)
    bad = BlockAssembler(64, channels, 1e4)
    frames[7][1]["BD_W1"] = 1  # one word flipped on the way
    with pytest.raises(BlockError, match="block 0: checksum"):
        for name, sig in frames:
            bad.add(name, sig)
    assert bad.take(100) is None  # nothing handed out of an unchecked block


def _lossy(send, drop_every=0, corrupt_every=0):
    """A DAQ's send that loses every ``drop_every``-th block frame and flips a byte in
    every ``corrupt_every``-th (a noisy cable). A disturbance is transient: a block is
    damaged once at most, so its resend comes through. (Counted damage would otherwise
    fall in step with the driver's resend period and hit one block on every resend —
    a pattern no cable makes; blocks that never come are the deaf DAQ's test.)"""
    count = {"n": 0}
    damaged: set[int] = set()  # block numbers (both bytes 0–1 of BLK_DATA and BLK_END)

    def lossy(msg):
        if msg.arbitration_id in (0x190, 0x191):
            count["n"] += 1
            block = int.from_bytes(msg.data[:2], "little")
            if block not in damaged:
                if drop_every and count["n"] % drop_every == 0:
                    damaged.add(block)
                    return
                if (
                    corrupt_every
                    and msg.arbitration_id == 0x190
                    and count["n"] % corrupt_every == 0
                ):
                    damaged.add(block)
                    msg.data[3] ^= 0xFF
        send(msg)

    return lossy


def _buffered_hil(channel, valve, lossy, deaf=False):
    """A noise-free twin DAQ on the virtual bus whose sends pass through ``lossy``; a
    ``deaf`` one ignores resend requests."""
    from devices.rig import RigProfile

    bus = can.Bus(interface="virtual", channel=channel)

    def factory(send):
        daq = TwinDaq(
            TwinDevice(valve, RigProfile(noise=False), pacing="realtime", chunk_s=0.002),
            lossy(send),
        )
        if deaf:
            handle = daq.handle
            daq.handle = lambda msg: None if msg.arbitration_id == 0x55 else handle(msg)
        return daq

    daq, stop = serve_on_bus(factory, bus)
    return bus, daq, stop


@pytest.mark.realtime
def test_a_buffered_10_khz_acquisition_survives_lost_and_corrupted_frames(servo, realtime_process):
    """A step acquisition at 10 kHz through a bus that loses one block frame in 700 and
    corrupts one in 1111: every block arrives in the end (asked for again), the samples
    equal the embedded twin's to half a count, on the DAQ's time grid, and channels outside
    the mask are NaN and named absent."""
    from devices.rig import RigProfile
    from procedures.base import DYNAMIC_CHANNELS

    def lossy(send):
        return _lossy(send, drop_every=700, corrupt_every=1111)

    bus, daq, stop = _buffered_hil("vt-lossy", servo, lossy)
    wave = Steps([0, 0.5, 0, -0.5, 0], 0.1)
    dev = CanDaq("virtual", "vt-lossy")
    try:
        dev.open()
        dev.configure(Circuit.FLOW, 70)
        chunks = list(dev.acquire(wave, 10_000.0, None, DYNAMIC_CHANNELS))
        rec = record(dev, wave, 10_000.0, channels=DYNAMIC_CHANNELS)
    finally:
        dev.close()
        stop.set()
        daq.close()
        bus.shutdown()
    assert rec.complete and len(rec) == 5001
    assert dev.counters["bad_blocks"] >= 10 and dev.counters["blocks_resent"] >= 10
    assert chunks[0].absent == {"p_t", "tank_flow"}
    assert np.isnan(rec["p_t"]).all() and np.isfinite(rec["p_p"]).all()
    assert np.max(np.abs(rec.t - np.arange(5001) / 1e4)) < 1e-6
    assert dev.describe()["clock_error_max_s"] < 1e-6
    emb = TwinDevice(servo, RigProfile(noise=False))
    emb.open()
    emb.configure(Circuit.FLOW, 70)
    list(emb.acquire(wave, 10_000.0))  # the same history (hysteresis remembers it)
    ref = record(emb, wave, 10_000.0)
    # the same model from the same state on the same clock: equal but for the int16
    # count each value travels as (half a count of rounding)
    for ch in ("command", "spool", "flow", "p_a", "p_b", "p_p"):
        assert np.max(np.abs(rec[ch] - ref[ch])) <= CHANNEL_SCALE[ch] / 2 + 1e-9, ch


@pytest.mark.realtime
def test_blocks_that_never_come_fault_the_acquisition(servo, realtime_process):
    """A DAQ that does not answer resend requests: after 3 requests the acquisition is
    a DeviceFault naming the blocks, never short data."""
    from procedures.base import DYNAMIC_CHANNELS

    def lossy(send):
        return _lossy(send, drop_every=300)

    bus, daq, stop = _buffered_hil("vt-deaf", servo, lossy, deaf=True)
    dev = CanDaq("virtual", "vt-deaf")
    try:
        dev.open()
        dev.configure(Circuit.FLOW, 70)
        with pytest.raises(DeviceFault, match=r"blocks \d+.* could not be had in 3 requests"):
            record(dev, Steps([0, 0.5, 0], 0.1), 10_000.0, channels=DYNAMIC_CHANNELS)
    finally:
        dev.close()
        stop.set()
        daq.close()
        bus.shutdown()


def test_an_acquisition_beyond_the_daq_buffer_is_refused_before_anything_moves(tmp_path):
    out = bench("validate", DATA / "huge_step.yaml", "--device", "can", "--json")
    assert out.returncode == 2
    problem = json.loads(out.stdout)["problems"][0]
    assert problem["key"] == "steps[0]"
    assert f"exceed the DAQ buffer of {DAQ_BUFFER_WORDS:,} words" in problem["message"]
