"""Node guarding and life guarding (CiA 301) on the CiA 408 node (docs/canopen.md,
"Node guarding"): the served twin's node driven by the real ``canopen`` master over
python-can's socketcand interface — a guarded run of the bench's valve, a node that goes
silent, the node's life guarding when its master stops guarding, a guard answer with the
wrong toggle bit; the rig file's ``guard_ms`` and ``life_time_factor``."""

from __future__ import annotations

import threading
import time

import pytest
from conftest import ROOT
from servers import canopen_master, spawn, stop

VALVE = "example-servo-40"
#: guard time and life time factor of these tests: a life time of 300 ms, as the
#: heartbeat tests' three periods of 100 ms (on this shared machine either process may
#: stall for 100–200 ms: a run with 50 ms × 3 faulted on such a stall, docs/canopen.md)
GUARD_MS, FACTOR = 100, 3
LIFE_S = GUARD_MS * FACTOR / 1e3


def _serve(*extra: str):
    return spawn("twin", "serve", VALVE, "--protocol", "canopen", "--seconds", "30", *extra)


def _guarded(doc, guard_ms: int = GUARD_MS, factor: int = FACTOR):
    from devices.canopen.valve import Cia408Valve
    from twin.valvefile import load_valve

    return Cia408Valve(
        {"interface": "socketcand", "channel": "can0",
         "options": {"host": doc["host"], "port": doc["port"]}},
        doc["node_id"], doc["eds"], load_valve(VALVE),
        heartbeat_ms=100, guard_ms=guard_ms, life_time_factor=factor,
    )  # fmt: skip


def _wait(predicate, timeout: float, step: float = 0.005) -> bool:
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if predicate():
            return True
        time.sleep(step)
    return bool(predicate())


@pytest.mark.realtime
def test_a_guarded_valve_runs_and_closes_clean():
    """``guard_ms``: the bench writes 0x100C, 0x100D and 0x1017 = 0, guards the node, and
    the valve runs on it (the setpoint stream's TPDOs follow); every guard answer has the
    right toggle bit; a clean close turns the node's life guarding off, so the node is
    DISABLED (not FAULT) well past its life time, and its heartbeat is back."""
    from devices.canopen.profile import State

    server, doc = _serve()
    try:
        v = _guarded(doc)
        v.open()
        try:
            assert v.read_state() is State.ACTIVE
            assert int(v.node.sdo[0x100C].raw) == GUARD_MS
            assert int(v.node.sdo[0x100D].raw) == FACTOR
            assert int(v.node.sdo[0x1017].raw) == 0  # no heartbeat: guarding watches it
            n0 = v.guard_counts["answers"]
            streams = v.new_stream()
            v.start_stream(lambda t: 0.0 * t + 0.25)
            time.sleep(0.6)
            v.stop_stream()
            assert abs(streams.actual[-1] - 4096) <= 164  # 1 % of stroke (test_canopen.py)
            # one request per 100 ms: 6 in 0.6 s; at least 3 answered leaves room for a
            # loaded machine's late periodic sender without hiding a guarding that stopped
            assert v.guard_counts["answers"] - n0 >= 3
            assert v.guard_counts["toggle_errors"] == 0
            assert v.problem() is None
            assert v.describe()["guard_ms"] == GUARD_MS
        finally:
            v.close()
        time.sleep(2 * LIFE_S)  # life guarding, were it on, would have faulted it
        net, node = canopen_master(doc)  # a heartbeat again (wait_for_heartbeat)
        try:
            assert int(node.sdo[0x6041].raw) & 0xF == 0x1  # DISABLED, no fault bit
            assert int(node.sdo[0x100C].raw) == 0
            assert int(node.sdo[0x1017].raw) == 100
            assert not [e for e in node.emcy.log if e.code == 0x8130]
        finally:
            net.disconnect()
    finally:
        stop(server)


@pytest.mark.realtime
def test_a_silent_node_is_detected_by_guarding():
    """The twin stops answering (``--fault no_answer@S``, as the heartbeat's silent-node
    test): no guard answers, and the valve's ``problem()`` is ``no_answer`` once the last
    good answer is older than the node's life time (100 ms × 3)."""
    from devices.base import FaultCode

    server, doc = _serve("--fault", "no_answer@4")
    try:
        v = _guarded(doc)
        v.open()
        try:
            assert v.problem() is None
            assert _wait(lambda: v.problem() is not None, 15, 0.01)
            age = v.heartbeat_age_s()
            fault = v.problem()
            assert fault is not None and fault.code is FaultCode.NO_ANSWER, fault
            assert "node-guarding" in fault.reason and "life time factor 3" in fault.reason
            # found within its life time and the poll's 10 ms, plus 100 ms for a loaded
            # machine's late wake of this loop
            assert LIFE_S < age < LIFE_S + 0.01 + 0.1, age
        finally:
            v.close()
    finally:
        stop(server)


@pytest.mark.realtime
def test_the_nodes_life_guarding_faults_it_when_the_master_stops():
    """A plain ``canopen`` master guards the node (0x100C = 100 ms, 0x100D = 3): each
    answer is one byte, the NMT state with a toggle bit alternating from 0. While guarded
    the node stays ACTIVE; when the master stops guarding, the node sends EMCY 0x8130
    (life guarding) after its life time of 300 ms and goes FAULT, its spool to null."""
    server, doc = _serve()
    try:
        net, node = canopen_master(doc)
        answers: list[tuple[float, bytes]] = []
        net.subscribe(0x700 + doc["node_id"], lambda i, d, t: answers.append((t, bytes(d))))
        try:
            node.sdo[0x1017].raw = 0  # no heartbeat: every frame on 0x701 is an answer
            node.sdo[0x100C].raw = GUARD_MS
            node.sdo[0x100D].raw = FACTOR
            time.sleep(0.1)
            answers.clear()
            node.nmt.start_node_guarding(GUARD_MS / 1e3)
            node.nmt.state = "OPERATIONAL"
            for word in (0x1, 0x3, 0x7):
                node.sdo[0x6040].raw = word
            node.sdo[0x6300][1].raw = 8192  # 50 % of stroke
            time.sleep(0.6)
            got = [d for _, d in answers]
            assert len(got) >= 4 and all(len(d) == 1 for d in got), got
            assert [d[0] & 0x80 for d in got[:4]] == [0, 0x80, 0, 0x80], got
            assert got[-1][0] & 0x7F == 5  # operational
            assert int(node.sdo[0x6041].raw) & 0xF == 0x7  # still ACTIVE
            assert abs(int(node.sdo[0x6301][1].raw) - 8192) <= 164  # following it
            assert not [e for e in node.emcy.log if e.code == 0x8130]

            node.nmt.stop_node_guarding()
            t_stop = time.monotonic()
            assert _wait(lambda: any(e.code == 0x8130 for e in node.emcy.log), 3)
            took = time.monotonic() - t_stop
            # the life time, less the time since the last request, plus 100 ms of slack
            # for the node's loop on a loaded machine
            assert LIFE_S - GUARD_MS / 1e3 < took < LIFE_S + 0.1, took
            status = int(node.sdo[0x6041].raw)
            assert status & 0x8, hex(status)  # FAULT
            assert int(node.sdo[0x1003][1].raw) == 0x8130  # the newest error first
            # the spool to null: within 1 % of stroke (as in test_canopen.py)
            assert _wait(lambda: abs(int(node.sdo[0x6301][1].raw)) <= 164, 1, 0.02)
        finally:
            net.disconnect()
    finally:
        stop(server)


@pytest.mark.realtime
def test_a_guard_answer_with_the_wrong_toggle_counts_as_missed():
    """The node goes silent and another station on the bus answers the bench's guard
    requests for it, always with the toggle bit 0 (a node whose toggle is stuck): the
    answers do not keep the valve alive — each is counted as one with the wrong toggle
    and the valve is ``no_answer`` after its life time, as with no answer at all."""
    import can

    from devices.base import FaultCode

    server, doc = _serve("--fault", "no_answer@4")
    try:
        v = _guarded(doc)
        v.open()
        cob = 0x700 + doc["node_id"]
        impostor = can.Bus(
            interface="socketcand", host=doc["host"], port=doc["port"], channel="can0"
        )
        halt = threading.Event()
        sent = [0]

        def answer_for_the_node() -> None:
            last_real = time.monotonic()
            while not halt.is_set():
                msg = impostor.recv(0.01)
                if msg is not None and msg.arbitration_id == cob and len(msg.data) == 1:
                    last_real = time.monotonic()  # the node's own answer
                # the node quiet for over a guard period: answer each 10 ms for it
                if time.monotonic() - last_real > 1.2 * GUARD_MS / 1e3:
                    impostor.send(can.Message(arbitration_id=cob, data=[0x05],
                                              is_extended_id=False))  # fmt: skip
                    sent[0] += 1

        t = threading.Thread(target=answer_for_the_node, daemon=True)
        t.start()
        try:
            assert _wait(lambda: v.problem() is not None, 15, 0.01)
            fault = v.problem()
            assert fault is not None and fault.code is FaultCode.NO_ANSWER, fault
            assert sent[0] >= 5, sent  # the impostor was answering when the fault came
            # all but at most one of its answers (the one whose toggle was due) wrong
            assert v.guard_counts["toggle_errors"] >= sent[0] - 2, (v.guard_counts, sent)
            assert "wrong toggle bit" in fault.reason
        finally:
            halt.set()
            t.join(2)
            impostor.shutdown()
            v.close()
    finally:
        stop(server)


@pytest.mark.realtime
def test_the_node_answers_a_remote_frame_as_a_guard_request():
    """On an in-process bus a guard request is a real remote frame (socketcand turns it
    into a zero-length data frame, which the tests above send): the node answers each
    with one byte, its NMT state (0x7F pre-operational, 0x05 operational) with the toggle
    bit alternating from 0."""
    import can

    from core.signals import SignalRange
    from devices.canopen.profile import Identity
    from devices.hil.canopen_server import CanopenHilServer
    from twin.catalogue import from_catalogue
    from twin.valvefile import load_valve

    vf = load_valve(VALVE)
    hil = CanopenHilServer(
        from_catalogue(VALVE), SignalRange.from_dict(vf.signal), Identity.of(vf),
        manufacturer=vf.manufacturer, model=vf.model, port=0,
    )  # fmt: skip
    sent: list[can.Message] = []
    out = hil.bus.out
    hil.bus.out = lambda m: (sent.append(m), out(m))
    hil.start()
    try:
        hil.node.node.sdo[0x1017].raw = 0  # no heartbeat: every frame on 0x701 an answer
        time.sleep(0.1)
        sent.clear()
        rtr = can.Message(arbitration_id=0x701, is_remote_frame=True, is_extended_id=False)
        for _ in range(3):
            hil.node.deliver(rtr)
        hil.node.deliver(can.Message(arbitration_id=0, data=[0x01, 1], is_extended_id=False))
        hil.node.deliver(rtr)
        answers = [bytes(m.data) for m in sent if m.arbitration_id == 0x701]
        assert answers == [b"\x7f", b"\xff", b"\x7f", b"\x85"], answers
        assert hil.node.stats()["guard"] == 4
    finally:
        hil.close()


def test_guarding_a_valve_whose_eds_lacks_it_is_refused_before_the_bus(tmp_path):
    """``guard_ms`` with an EDS without 0x100C: SpecError at the EDS and the missing
    object, before any bus is opened (the bus here leads nowhere)."""
    from core.yamlspec import SpecError
    from devices.canopen.profile import Identity, eds_text
    from devices.canopen.valve import Cia408Valve
    from twin.valvefile import load_valve

    vf = load_valve(VALVE)
    text = eds_text(Identity.of(vf), vf.manufacturer, vf.model)
    head, _, tail = text.partition("[100C]\n")
    text = head + tail.partition("\n\n")[2]
    text = text.replace("=0x100C\n", "=0x2FFF\n")  # the list of optional objects
    eds = tmp_path / "unguarded.eds"
    eds.write_text(text)
    v = Cia408Valve(
        {"interface": "socketcand", "channel": "can0", "options": {"host": "127.0.0.1", "port": 1}},
        1, eds, vf, guard_ms=GUARD_MS,
    )  # fmt: skip
    with pytest.raises(SpecError) as e:
        v.open()
    (p,) = e.value.problems
    assert p.file == str(eds) and p.key == "[100C]" and "0x100C" in p.message
    assert v.network is None  # no bus was opened


@pytest.mark.parametrize(
    ("line", "message"),
    [
        ("  guard_ms: -1\n", "guard_ms"),
        ("  guard_ms: .nan\n", "guard_ms"),
        ("  guard_ms: x\n", "guard_ms"),
        ("  guard_ms: 70000\n", "guard_ms"),
        ("  guard_ms: 50\n  life_time_factor: 0\n", "life_time_factor"),
        ("  guard_ms: 50\n  life_time_factor: 2.5\n", "life_time_factor"),
        ("  life_time_factor: 3\n", "life_time_factor"),
        ("  guard_ms: 50\n  heartbeat_ms: 100\n", "guard_ms"),
    ],
)
def test_bad_guarding_keys_name_file_line_and_key(tmp_path, line, message):
    from core.yamlspec import SpecError
    from devices.rigfile import load_rig

    rig = (ROOT / "rigs" / "canopen-example.yaml").read_text()
    rig = rig.replace("  heartbeat_ms: 100\n", line)
    path = tmp_path / "rig.yaml"
    path.write_text(rig)
    with pytest.raises(SpecError) as e:
        load_rig(path)
    p = e.value.problems[0]
    assert p.file == str(path) and p.key == f"valve_bus.{message}", p
    assert p.line is not None and message in path.read_text().splitlines()[p.line - 1], p


def test_good_guarding_keys_are_taken(tmp_path):
    """``guard_ms`` with ``life_time_factor`` (and without ``heartbeat_ms``) is taken."""
    from devices.rigfile import load_rig

    rig = (ROOT / "rigs" / "canopen-example.yaml").read_text()
    path = tmp_path / "rig.yaml"
    path.write_text(rig.replace("  heartbeat_ms: 100\n", "  guard_ms: 40\n  life_time_factor: 4\n"))
    bus = load_rig(path).valve_bus
    assert bus["guard_ms"] == 40 and bus["life_time_factor"] == 4
