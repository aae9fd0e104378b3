"""CiA 408 over CANopen (docs/canopen.md): ``bench twin serve --protocol canopen`` in its
own process, driven by the real ``canopen`` client over python-can's socketcand
interface — the listening line, the objects, the abort of a missing object, the device
state machine, setpoint to actual value, the customer's offset, an RPDO deadline's
fault and its reset, a silent node, a wrong identity; the EDS reader's errors."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT
from servers import canopen_master, spawn, stop

VALVE = "example-servo-40"


def _serve(*extra: str, seconds: float = 60):
    server, doc = spawn(
        "twin", "serve", VALVE, "--protocol", "canopen", "--seconds", str(seconds), *extra
    )
    return server, doc


def _wait_emcy(node, code: int, timeout: float):
    """The first emergency ``code`` the node sent (polled: it may come before a wait)."""
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        hits = [e for e in node.emcy.log if e.code == code]
        if hits:
            return hits[0]
        time.sleep(0.02)
    return None


def _status(node) -> int:
    return int(node.sdo[0x6041].raw)


@pytest.mark.realtime
def test_listening_line_objects_and_abort():
    """The contract's line, 0x1000 (profile 408 in its low 16 bits), the identity derived
    from the valve file, and 0x06020000 for an object the node does not have."""
    import canopen

    from devices.canopen.profile import Identity
    from twin.valvefile import load_valve

    server, doc = _serve("--node-id", "5", "--serial-number", "4711")
    try:
        assert set(doc) >= {"listening", "protocol", "host", "port", "node_id", "eds"}
        assert doc["protocol"] == "canopen" and doc["host"] == "127.0.0.1"
        assert doc["node_id"] == 5 and Path(doc["eds"]).is_file()
        net, node = canopen_master(doc)
        try:
            assert int(node.sdo[0x1000].raw) & 0xFFFF == 408
            want = Identity.of(load_valve(VALVE), serial=4711)
            ident = node.sdo[0x1018]
            assert int(ident[1].raw) == want.vendor_id
            assert int(ident[2].raw) == want.product_code
            assert int(ident[3].raw) == want.revision
            assert int(ident[4].raw) == 4711
            assert node.sdo[0x1008].raw == VALVE  # a segmented upload
            with pytest.raises(canopen.SdoAbortedError) as e:
                node.sdo.upload(0x5FFF, 0)
            assert e.value.code == 0x06020000
            with pytest.raises(canopen.SdoAbortedError) as e:  # an unsupported mode
                node.sdo[0x6043].raw = 4
            assert e.value.code == 0x06090030
        finally:
            net.disconnect()
    finally:
        stop(server)


def _up(node):
    """DISABLED, HOLD, ACTIVE: the status word mirrors D, H, M in bits 0–2."""
    for word, name in ((0x1, "disabled"), (0x3, "hold"), (0x7, "active")):
        node.sdo[0x6040].raw = word
        assert _status(node) & 0x7 == word, name
        assert not _status(node) & 0x8


def _follow(net, node, target: int, seconds: float = 1.0) -> list[int]:
    """SYNCs for ``seconds``; the actual values the TPDO reported."""
    seen = []
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        net.sync.transmit()
        if node.tpdo[1].wait_for_reception(0.2):
            seen.append(int(node.tpdo[1][0].raw))
        time.sleep(0.005)
    return seen


@pytest.mark.realtime
def test_state_machine_setpoint_follows_offset_and_fault_reset():
    """DISABLED → HOLD → ACTIVE by the control word; a setpoint RPDO of 50 % makes the
    TPDO's actual value 8192 counts (16384 = 100 %) within 1 % of stroke (164 counts:
    the twin's null bias and hysteresis play are within 0.5 %, its spool sensor's noise
    0.02 %); the customer's zero offset (0x6324:01) of 10 % adds 10 %; in HOLD the
    spool goes to null. An RPDO deadline (0x1400:05) that passes is a FAULT with EMCY
    0x8250; R resets it to DISABLED and the device steps up to ACTIVE again."""
    server, doc = _serve()
    try:
        net, node = canopen_master(doc)
        try:
            assert _status(node) == 0  # not ready until D is written
            node.nmt.state = "PRE-OPERATIONAL"
            node.tpdo.read()
            node.rpdo.read()
            node.nmt.state = "OPERATIONAL"
            _up(node)
            node.rpdo[1][0].raw = 8192
            node.rpdo[1].transmit()
            seen = _follow(net, node, 8192)
            assert len(seen) > 20
            assert abs(seen[-1] - 8192) <= 164, seen[-10:]
            node.sdo[0x6324][1].raw = 1638  # +10 % zero offset
            seen = _follow(net, node, 8192 + 1638, 0.5)
            assert abs(seen[-1] - (8192 + 1638)) <= 164, seen[-10:]
            node.sdo[0x6324][1].raw = 0
            node.sdo[0x6040].raw = 0x3  # HOLD: the hold setpoint, null
            seen = _follow(net, node, 0, 0.5)
            assert abs(seen[-1]) <= 164, seen[-10:]
            assert int(node.tpdo[1][1].raw) & 0x7 == 0x3  # the status word in the TPDO

            # the RPDO deadline: armed by the first RPDO in ACTIVE, 50 ms
            node.nmt.state = "PRE-OPERATIONAL"
            node.sdo[0x1400][5].raw = 50
            node.rpdo.read()
            node.nmt.state = "OPERATIONAL"
            node.sdo[0x6040].raw = 0x7
            node.emcy.reset()
            node.rpdo[1][0].raw = 4096
            node.rpdo[1].transmit()
            emcy = _wait_emcy(node, 0x8250, timeout=3)
            assert emcy is not None and emcy.code == 0x8250
            assert _status(node) & 0x8  # FAULT
            assert int(node.sdo[0x1003][0].raw) >= 1
            assert int(node.sdo[0x1003][1].raw) == 0x8250
            node.sdo[0x1400][5].raw = 0
            node.sdo[0x6040].raw = 0x7  # enabling without R does not leave FAULT
            assert _status(node) & 0x8
            node.sdo[0x6040].raw = 0x8 | 0x1  # R with D: reset to DISABLED
            assert _status(node) & 0xF == 0x1
            _up(node)
        finally:
            net.disconnect()
    finally:
        stop(server)


@pytest.mark.realtime
def test_save_keeps_the_customer_parameters_over_a_reset():
    """ "save" on 0x1010:01 stores gain and offset; an NMT reset brings them back; "load"
    on 0x1011:01 restores the defaults; another signature is refused."""
    import canopen

    server, doc = _serve()
    try:
        net, node = canopen_master(doc)
        try:
            node.sdo[0x6324][1].raw = -200
            node.sdo[0x6322][1].raw = 3
            node.sdo[0x6322][2].raw = 2
            node.sdo[0x1010][1].raw = int.from_bytes(b"save", "little")
            node.sdo[0x6324][1].raw = 55  # not saved: gone after the reset
            node.nmt.send_command(0x81)  # reset node: boot-up, then pre-operational
            t_end = time.monotonic() + 5
            while node.nmt.state != "PRE-OPERATIONAL" and time.monotonic() < t_end:
                time.sleep(0.02)
            assert node.nmt.state == "PRE-OPERATIONAL"
            assert int(node.sdo[0x6324][1].raw) == -200
            assert int(node.sdo[0x6322][1].raw) == 3
            with pytest.raises(canopen.SdoAbortedError):
                node.sdo[0x1010][1].raw = 1234
            with pytest.raises(canopen.SdoAbortedError):  # a zero denominator
                node.sdo[0x6322][2].raw = 0
            node.sdo[0x1011][1].raw = int.from_bytes(b"load", "little")
            assert int(node.sdo[0x6324][1].raw) == 0
            assert int(node.sdo[0x6322][1].raw) == 1
        finally:
            net.disconnect()
    finally:
        stop(server)


def _valve(doc, expect: str, heartbeat_ms: int = 100):
    from devices.canopen.valve import Cia408Valve
    from twin.valvefile import load_valve

    return Cia408Valve(
        {"interface": "socketcand", "channel": "can0",
         "options": {"host": doc["host"], "port": doc["port"]}},
        doc["node_id"],
        doc["eds"],
        load_valve(expect),
        heartbeat_ms=heartbeat_ms,
    )  # fmt: skip


@pytest.mark.realtime
def test_the_bench_driver_opens_checks_and_snapshots():
    """The bench's own driver: the identity read, the PDOs mapped, the device ACTIVE; the
    setpoint stream's TPDOs follow; a parameter changed during the run shows in the
    snapshots' diff; closing disables the device (status word D only)."""
    from devices.canopen.profile import State

    server, doc = _serve()
    try:
        v = _valve(doc, VALVE)
        v.open()
        try:
            assert v.identity is not None and v.identity.name == VALVE
            assert v.read_state() is State.ACTIVE
            streams = v.new_stream()
            v.start_stream(lambda t: 0.0 * t + 0.25)
            time.sleep(0.5)
            v.stop_stream()
            assert len(streams.actual) > 20
            assert abs(streams.actual[-1] - 4096) <= 164  # 1 % of stroke, as above
            # TPDO1 carries the setpoint the node held at each SYNC (6 bytes): the
            # record's command; each TPDO's is the one sent with its SYNC (the RPDO
            # precedes the SYNC on the bus), exactly
            assert len(v.node.tpdo[1].map) == 3 and not v.held_note
            assert len(streams.held) == len(streams.actual)
            assert streams.held[-1] == 4096
            summary = streams.summary()
            assert summary["command_source"] == "the valve's setpoint 0x6300:01 per SYNC"
            assert summary["held_vs_sent"]["max_diff_pct"] == 0.0
            assert v.problem() is None
            v.node.sdo[0x6324][1].raw = 10
        finally:
            v.close()
        d = v.describe()
        assert d["parameters_before"]["0x1000:00"] & 0xFFFF == 408
        changes = {c["object"]: c for c in d["parameter_changes"]}
        assert changes["0x6324:01"]["before"] == 0 and changes["0x6324:01"]["after"] == 10
        net, node = canopen_master(doc)
        try:
            assert _status(node) & 0x7 == 0x1  # DISABLED
        finally:
            net.disconnect()
    finally:
        stop(server)


@pytest.mark.realtime
def test_a_valve_that_cannot_map_its_setpoint_records_the_one_sent(tmp_path):
    """An EDS whose 0x6300:01 is not PDO-mappable (PDOMapping=0): the bench maps only the
    actual value and status word into TPDO1, says so (``held_note``, the streams'
    ``command_source``), and the record's command is the setpoint sent."""
    from devices.canopen.driver import CanopenRig
    from devices.canopen.valve import Cia408Valve

    def no_map(text: str) -> str:
        head, _, tail = text.partition("[6300sub1]")
        body, sep, rest = tail.partition("\n\n")
        return head + "[6300sub1]" + body.replace("PDOMapping=1", "PDOMapping=0") + sep + rest

    eds = _eds(tmp_path, no_map)
    server, doc = _serve()
    try:
        v = _valve(doc, VALVE)
        v = Cia408Valve(v.bus_config, v.node_id, eds, v.expect, heartbeat_ms=100)
        v.open()
        try:
            assert len(v.node.tpdo[1].map) == 2
            assert "0x6300:01" in v.held_note and str(eds) in v.held_note
            streams = v.new_stream()
            v.start_stream(lambda t: 0.0 * t + 0.25)
            time.sleep(0.3)
            v.stop_stream()
            assert streams.held == [] and len(streams.actual) > 10
            assert "setpoint sent" in streams.summary()["command_source"]
        finally:
            v.close()
        # the merge takes the sent setpoints for the chunk's command
        from core.signals import SignalRange
        from devices.base import Chunk

        signal = SignalRange.from_dict({"kind": "voltage", "min": -10, "max": 10})
        rig = CanopenRig(v, None, None, signal)  # type: ignore[arg-type]  # only merging
        t = np.linspace(0.05, streams.tpdo_sync_s[-1], 20)
        merged = rig._merge(Chunk(0, t, {}), streams, wait=False)
        assert np.all(merged.data["command"] == 0.25)
        assert np.allclose(merged.data["command_signal"], 2.5)
    finally:
        stop(server)


@pytest.mark.realtime
def test_a_wrong_identity_is_refused_before_anything_moves():
    """The node serves one valve, the recipe names another: SpecError naming the recipe's
    valve file, and the node was never enabled (status word 0: not ready)."""
    from core.yamlspec import SpecError

    server, doc = _serve()
    try:
        v = _valve(doc, "moog-d661-20")
        with pytest.raises(SpecError) as e:
            v.open()
        p = e.value.problems[0]
        assert p.file.endswith("moog-d661-20.yaml") and p.key == "valve"
        assert "product code" in p.message and VALVE in p.message
        net, node = canopen_master(doc)
        try:
            assert _status(node) == 0
        finally:
            net.disconnect()
    finally:
        stop(server)


@pytest.mark.realtime
def test_a_silent_node_is_a_fault():
    """The twin stops answering (``--fault no_answer@S``): no heartbeat, and the driver
    reports ``no_answer`` within three producer periods (and the load's slack)."""
    from devices.base import FaultCode

    server, doc = _serve("--fault", "no_answer@4")
    try:
        v = _valve(doc, VALVE, heartbeat_ms=100)
        v.open()
        try:
            assert v.problem() is None
            t_end = time.monotonic() + 15
            while v.problem() is None and time.monotonic() < t_end:
                time.sleep(0.05)
            fault = v.problem()
            assert fault is not None and fault.code is FaultCode.NO_ANSWER, fault
            assert "heartbeat" in fault.reason
        finally:
            v.close()
    finally:
        stop(server)


@pytest.mark.realtime
def test_a_twin_fault_sends_an_emergency():
    """``--fault spool_stuck@S``: the node goes FAULT and sends EMCY 0x8611; the driver
    turns it into a ``valve`` fault; a reset is refused while the twin's fault lasts."""
    from devices.base import FaultCode
    from devices.canopen import profile as p

    server, doc = _serve("--fault", "spool_stuck@6")
    try:
        v = _valve(doc, VALVE)
        v.open()
        try:
            e = _wait_emcy(v.node, 0x8611, timeout=15)
            assert e is not None
            fault = v.problem()
            assert fault is not None and fault.code is FaultCode.VALVE
            assert "0x8611" in fault.reason
            v.node.sdo[0x6040].raw = p.BIT_R | p.BIT_D
            assert v.read_state() is p.State.FAULT
        finally:
            v.close()
    finally:
        stop(server)


# ---- the EDS -----------------------------------------------------------------------------
def _eds(tmp_path, edit=None) -> Path:
    from devices.canopen.profile import Identity, eds_text
    from twin.valvefile import load_valve

    vf = load_valve(VALVE)
    text = eds_text(Identity.of(vf), vf.manufacturer, vf.model)
    if edit:
        text = edit(text)
    path = tmp_path / "valve.eds"
    path.write_text(text)
    return path


def test_the_generated_eds_reads_back(tmp_path):
    from devices.canopen.eds import check_eds, load_eds

    path = _eds(tmp_path)
    assert check_eds(path) == []
    od = load_eds(path, 3)
    assert od[0x1400][1].default == 0x203  # $NODEID+0x200
    assert od[0x6300][1].data_type == 0x3 and od[0x6300][1].pdo_mappable


def test_a_bad_eds_names_file_line_and_key(tmp_path):
    """A data type that is none, a value too large for its type, a missing object."""
    from core.yamlspec import SpecError
    from devices.canopen.eds import load_eds

    def edit(text):
        sec = text.index("[6300sub1]")
        dt = text.index("DataType=0x0003", sec)
        text = text[:dt] + "DataType=0x00ZZ" + text[dt + len("DataType=0x0003") :]
        text = text.replace("[6301sub1]", "[6301subX]")
        hb = text.index("[1017]")
        dv = text.index("DefaultValue=", hb)
        return text[:dv] + "DefaultValue=70000" + text[text.index("\n", dv) :]

    path = _eds(tmp_path, edit)
    with pytest.raises(SpecError) as e:
        load_eds(path, 1)
    by_key = {p.key: p for p in e.value.problems}
    lines = path.read_text().splitlines()
    bad = by_key["[6300sub1].DataType"]
    assert bad.file == str(path) and "0x00ZZ" in lines[bad.line - 1]
    big = by_key["[1017].DefaultValue"]
    assert "70000" in lines[big.line - 1] and "range" in big.message
    assert "[6301sub1]" in by_key  # the actual value is missing now


def test_a_bad_eds_in_the_rig_file_is_exit_2_before_anything_moves(tmp_path):
    """``bench run --device canopen`` with a rig file whose EDS is broken: exit 2, the
    EDS's file, line and key in the JSON, no run folder (nothing was opened)."""
    bad = _eds(tmp_path, lambda t: t.replace("AccessType=rw", "AccessType=rx", 1))
    rig = (ROOT / "rigs" / "canopen-example.yaml").read_text()
    rig = rig.replace("  node_id: 1\n", f"  node_id: 1\n  eds: {bad}\n")
    (tmp_path / "rig.yaml").write_text(rig)
    out = tmp_path / "runs"
    r = subprocess.run(
        [sys.executable, "-m", "bench.cli", "run", "recipes/flow.yaml", "--device", "canopen",
         "--rig", str(tmp_path / "rig.yaml"), "--no-ui", "--json", "--out", str(out)],
        cwd=ROOT, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert r.returncode == 2, r.stdout + r.stderr
    doc = json.loads(r.stdout)
    problem = doc["problems"][0]
    assert problem["file"] == str(bad) and problem["key"].endswith(".AccessType")
    assert "rx" in bad.read_text().splitlines()[problem["line"] - 1]
    assert not [p for p in out.glob("*") if p.is_dir()]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("--protocol", "canopen", "--node-id", "128"), "node id is 1"),
        (("--protocol", "canopen", "--serial-number", "-1"), "UNSIGNED32"),
        (("--protocol", "canopen", "--fault", "spool_stuck@nan"), "finite"),
        (("--protocol", "socketcand", "--node-id", "3"), "for --protocol canopen only"),
    ],
)
def test_bad_serve_options_are_refused_before_serving(args, message):
    r = subprocess.run(
        [sys.executable, "-m", "bench.cli", "twin", "serve", VALVE, *args, "--json"],
        cwd=ROOT, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert r.returncode == 2, r.stdout + r.stderr
    assert message in json.loads(r.stdout)["reason"]
