"""The valve's clock on the bench's time base (devices/canopen/timebase.py): the lower
envelope of stamp − SYNC time sees through a valve that answers late, follows a drift of
the two clocks, and unwraps the 32-bit microsecond stamp."""

from __future__ import annotations

import time

import numpy as np
import pytest

from devices.canopen import profile as p
from devices.canopen.timebase import WRAP, MasterClock, ValveClock

PERIOD = 0.01  # the SYNC period of rigs/canopen-example.yaml [s]


def _stamp(v_s: float) -> int:
    return round(v_s * 1e6) % WRAP


def _node():
    """The served twin's CiA 408 node, ACTIVE (no client): (node, close)."""
    from core.signals import SignalRange
    from devices.hil.canopen_server import CanopenHilServer
    from twin.catalogue import from_catalogue
    from twin.valvefile import load_valve

    valve = "example-servo-40"
    vf = load_valve(valve)
    hil = CanopenHilServer(
        from_catalogue(valve), SignalRange.from_dict(vf.signal), p.Identity.of(vf),
        manufacturer=vf.manufacturer, model=vf.model, port=0,
    )  # fmt: skip
    hil.node.state = p.State.ACTIVE
    return hil.node, hil.close


def test_a_stall_of_the_valve_dates_its_samples_when_it_took_them():
    """SYNCs every 10 ms; the valve's clock 1234.5 s ahead of the bench's, the SYNC's way
    0.3–0.6 ms. From SYNC 100 the valve stalls 100 ms: it answers SYNCs 100–109 all at
    the end of the stall. The mapped times are the SYNCs' own (within the way's 0.3 ms
    jitter) before and after, and the stall's end for the ten it answered late."""
    rng = np.random.default_rng(1)
    clock = ValveClock()
    offset = 1234.5
    n = 300
    sync = np.arange(n) * PERIOD
    way = rng.uniform(0.3e-3, 0.6e-3, n)
    taken = sync + way
    taken[100:110] = sync[110] + way[110]  # the valve resumes with SYNC 110
    got = np.array([clock.add(_stamp(t + offset), s) for t, s in zip(taken, sync, strict=True)])
    # the envelope is the offset and the shortest way seen in the window; each time is
    # the valve's own, less that: within the way's spread (0.3 ms) of when it was taken
    assert got == pytest.approx(taken - 0.3e-3, abs=0.31e-3)
    assert got[100:110].min() > sync[109]  # not the SYNCs' times: the valve's
    assert clock.offset_s == pytest.approx(offset + 0.3e-3, abs=0.05e-3)


def test_a_stall_of_the_node_dates_the_masters_setpoints_when_they_were_sent():
    """The mirror image, on the node (MasterClock): setpoints stamped by the master every
    2 ms, its clock 77.7 s behind the node's, the way 0.3–0.6 ms. The node's thread
    stalls 30 ms from setpoint 100 and gets to setpoints 100–114 at its end, all at
    once. Each send is dated on the node's clock within the way's spread of when it was
    sent — the stalled ones too, and the ones after, for the window's 2 s. (An envelope
    taken the valve's way round, of the stamp less the arrival, dated every setpoint
    by the worst lateness of its window: 30 ms late for 2 s after the stall.)"""
    rng = np.random.default_rng(2)
    clock = MasterClock()
    offset = 77.7
    n = 1500
    sent = np.arange(n) * 2e-3
    arrived = sent + rng.uniform(0.3e-3, 0.6e-3, n)
    arrived[100:115] = sent[100] + 30e-3  # the node's thread resumes 30 ms later
    got = np.array([clock.add(_stamp(m - offset), a) for m, a in zip(sent, arrived, strict=True)])
    # the envelope is the shortest way seen in the window: within its spread (0.3 ms),
    # plus the stamp's rounding to 1 µs
    assert got == pytest.approx(sent + 0.3e-3, abs=0.3e-3 + 2e-6)


def test_a_setpoint_from_an_rpdo_acts_from_the_masters_stamp():
    """A setpoint RPDO's values act once, from the master's send (its stamp, on the
    node's clock), not from when the node's thread got to the frame: the value written
    into 0x6300:01 by the RPDO is not applied at the write as well (an SDO write is,
    now), which would put the command into the history before the stamp's instant —
    and the stamp's instant, behind it, would be lost."""
    node, close = _node()
    try:

        def rpdo(counts: int, at: float) -> None:
            node._write_all([(p.SETPOINT, 1, counts.to_bytes(2, "little", signed=True))], at)

        sent = time.monotonic() - 5e-3  # the thread got to the frame 5 ms after its send
        rpdo(0, sent - 2e-3)  # the one before, 2 ms earlier
        rpdo(8192, sent)
        assert node._last_apply == pytest.approx(sent)
        before, after = node.command_at(np.array([sent - 1e-4, sent]))
        assert (before, after) == (pytest.approx(0.0), pytest.approx(0.5))
        # an RPDO that maps the control word beside the setpoint (a common CiA 408
        # layout): the state it holds set, the setpoint still acts from the stamp
        active = (p.BIT_D | p.BIT_H | p.BIT_M).to_bytes(2, "little")
        later = time.monotonic() - 3e-3
        node._write_all(
            [
                (p.CONTROL_WORD, 0, active),
                (p.SETPOINT, 1, (-8192).to_bytes(2, "little", signed=True)),
            ],
            later,
        )
        assert node.state is p.State.ACTIVE
        assert node._last_apply == pytest.approx(later)
        assert node.command_at(np.array([later]))[0] == pytest.approx(-0.5)
        assert node.late["count"] == 0
    finally:
        close()


def test_the_envelope_follows_a_drift_of_the_clocks():
    """The valve's clock 200 ppm fast over 60 s (12 ms): the trailing 2 s envelope lags
    the drift by at most 200 ppm × 2 s = 0.4 ms, the way's spread adds 0.3 ms."""
    rng = np.random.default_rng(2)
    clock = ValveClock()
    sync = np.arange(6000) * PERIOD
    taken = sync + rng.uniform(0.3e-3, 0.6e-3, sync.size)
    valve = taken * (1 + 200e-6) + 7.0
    got = np.array([clock.add(_stamp(v), s) for v, s in zip(valve, sync, strict=True)])
    assert np.abs(got - taken).max() < 0.4e-3 + 0.3e-3 + 2e-6  # + the stamp's 1 µs
    assert np.all(np.diff(got) >= 0)


def test_the_stamp_unwraps_past_its_32_bits():
    """2³² µs is 71.6 min: a valve whose clock wraps during a run keeps a continuous time."""
    clock = ValveClock()
    start = WRAP / 1e6 - 0.05  # 50 ms before the wrap
    got = [clock.add(_stamp(start + k * PERIOD), k * PERIOD) for k in range(20)]
    assert np.diff(got) == pytest.approx(PERIOD, abs=2e-6)
    assert clock.unwrap(_stamp(start + 0.19)) == pytest.approx(start + 0.19, abs=2e-6)


def test_a_lost_answer_is_told_from_a_late_one_by_the_setpoint_held():
    """SYNCs 0–9 sent with setpoints 100·k on a ramp. The answer to SYNC 3 is lost: the
    next TPDO holds 400, so SYNC 3 is dropped and it pairs with SYNC 4 — by count alone
    it would pair with 3 and every later answer would be a period off. Answers that
    come late but in order pair by count; a hold (equal setpoints) pairs by count too."""
    from collections import deque

    from devices.canopen.timebase import answered_sync

    pending = deque((k * PERIOD, 100 * k, k * PERIOD - 1e-4) for k in range(10))
    got = [answered_sync(pending, h) for h in (0, 100, 200, 400, 500)]
    assert [round(g[0][0] / PERIOD) for g in got if g] == [0, 1, 2, 4, 5]
    assert [g[1] for g in got if g] == [0, 0, 0, 1, 0]
    # a valve that does not map its setpoint (None) and one holding a value never sent
    assert answered_sync(pending, None) == ((6 * PERIOD, 600, 6 * PERIOD - 1e-4), 0)
    assert answered_sync(pending, 12345) == ((7 * PERIOD, 700, 7 * PERIOD - 1e-4), 0)
    held = deque([(0.0, 7, 0.0), (PERIOD, 7, 0.0), (2 * PERIOD, 7, 0.0)])
    assert [answered_sync(held, 7)[0][0] for _ in range(3)] == [0.0, PERIOD, 2 * PERIOD]
    assert answered_sync(held, 7) is None


def test_a_setpoint_the_twin_has_computed_past_is_dated_where_it_acted():
    """The served node applies each setpoint from the master's send (its time stamp),
    into the history the twin's loop reads the command from. One the node's thread gets
    to after the loop has read past that instant (a stall of the node's thread longer
    than the loop's holdback) cannot act there any more: it acts from where the loop
    has read to, and the SYNC answer that reports it held is dated there too — a late
    setpoint is never dated where the spool did not follow it."""
    node, close = _node()
    try:

        def setpoint(counts: int) -> None:  # into the object dictionary, not applied yet
            node.node.data_store.setdefault(p.SETPOINT, {})[1] = counts.to_bytes(
                2, "little", signed=True
            )

        setpoint(8192)
        t0 = time.monotonic() - 1.0  # a second ago: the node never dates into its future
        node._apply(at=t0)  # on time: the history's first entry, from its send
        assert node.command_at(np.array([t0 - 1e-3, t0]))[1] == pytest.approx(0.5)
        # the loop reads 1 ms fine steps from t0 to t0 + 10 ms: it has computed to t0 + 11 ms
        read = node._setpoint_at(t0 + np.arange(11) * 1e-3)
        assert read[-1] == pytest.approx(0.5)
        setpoint(-8192)
        node._apply(at=t0 + 4e-3)  # sent at t0 + 4 ms, got to after the loop read on
        assert node._last_apply == pytest.approx(t0 + 11e-3)  # its SYNC's instant
        assert node.late == {"count": 1, "max_s": pytest.approx(7e-3)}
        # what the loop read stays true: the new setpoint from where the loop had read to
        at = node._last_apply
        assert node.command_at(np.array([t0 + 5e-3, at - 1e-6]))[1] == pytest.approx(0.5)
        assert node.command_at(np.array([at]))[0] == pytest.approx(-0.5)
        assert node.stats()["late_setpoints"] == 1
    finally:
        close()


def test_the_twins_fine_steps_take_a_setpoint_from_its_instant():
    """The twin's loop reads the command over its fine steps (0.1 ms at 10 kHz): a
    setpoint applied 30 µs into a step acts over the rest of it (the step's mean), not
    from the next step on — held from a step's start, each setpoint would act half a
    step late on average, a lag of 0.05 ms the served valve would have and the
    embedded twin not (1° of phase at 58 Hz)."""
    node, close = _node()
    try:

        def setpoint(counts: int, at: float) -> None:
            node.node.data_store.setdefault(p.SETPOINT, {})[1] = counts.to_bytes(
                2, "little", signed=True
            )
            node._apply(at=at)

        t0 = time.monotonic() - 1.0
        setpoint(0, t0 - 1e-3)
        setpoint(8192, t0 + 0.13e-3)
        steps = node._setpoint_at(t0 + np.arange(4) * 1e-4)
        assert steps == pytest.approx([0.0, 0.5 * 0.7, 0.5, 0.5])
        assert node.command_at(np.array([t0 + 0.12e-3, t0 + 0.14e-3])) == pytest.approx([0.0, 0.5])
    finally:
        close()
