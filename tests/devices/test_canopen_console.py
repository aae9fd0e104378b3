"""``bench twin serve VALVE --protocol canopen --ui``: the twin console on the CiA 408
node, on a pseudo-terminal as an operator runs it — a command typed into it reaches a
real ``canopen`` master on the bus (an emergency, a twin fault's emergency, a parameter
the actual value shows), and SIGTERM or SIGINT ends it cleanly with its ``--stats``."""

from __future__ import annotations

import json
import os
import signal
import time

import pytest
from test_nidaq_pace import _end, _serve_ui


def _client(port: int):
    import canopen

    net = canopen.Network()
    net.connect(interface="socketcand", host="127.0.0.1", port=port, channel="can0")
    return net


def _type(master: int, text: str) -> None:
    """Typed into the console's command line, then Enter."""
    os.write(master, text.encode() + b"\r")


def _drain(master: int, seconds: float) -> None:
    import select

    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        if select.select([master], [], [], 0.05)[0]:
            try:
                os.read(master, 65536)
            except OSError:
                return


@pytest.mark.realtime
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=lambda s: s.name)
def test_the_canopen_console_sends_emergencies_and_ends_on_a_stop_signal(sig, tmp_path):
    """``emcy 0x5000`` typed into the console: the master receives EMCY 0x5000 and the
    status word shows FAULT; after a reset, ``null_bias_pct=5`` moves the actual value
    the master reads to −5 % of stroke, and ``fault spool_stuck`` sends the twin fault's
    EMCY 0x8611; the stop signal ends the server (exit 0) with its stats."""
    import canopen

    stats = tmp_path / "stats.json"
    eds = str(tmp_path / "n.eds")
    proc, master, port = _serve_ui(stats, "--protocol", "canopen", "--eds", eds)
    net = None
    try:
        net = _client(port)
        node = canopen.RemoteNode(1, eds)
        net.add_node(node)
        node.nmt.wait_for_heartbeat(10)
        _drain(master, 1.0)  # the console drawn and its command line focused
        _type(master, "emcy 0x5000")
        t_end = time.monotonic() + 10
        while not any(e.code == 0x5000 for e in node.emcy.log) and time.monotonic() < t_end:
            _drain(master, 0.05)
        assert any(e.code == 0x5000 for e in node.emcy.log), node.emcy.log
        assert int(node.sdo[0x6041].raw) & 0x8  # FAULT
        node.sdo[0x6040].raw = 0x9  # R | D: reset (no twin fault behind it)
        assert int(node.sdo[0x6041].raw) & 0xF == 0x1
        before = int(node.sdo[0x6301][1].raw)
        _type(master, "null_bias_pct=5")  # the null at 5 % of command: spool at -5 %
        t_end = time.monotonic() + 10
        while abs(int(node.sdo[0x6301][1].raw) + 819) > 164 and time.monotonic() < t_end:
            _drain(master, 0.05)
        # 819 counts = 5 % of 16384, within 1 % of stroke (as test_canopen.py's)
        after = int(node.sdo[0x6301][1].raw)
        assert abs(before) <= 164 and abs(after + 819) <= 164, (before, after)
        _type(master, "fault spool_stuck")
        t_end = time.monotonic() + 10
        while not any(e.code == 0x8611 for e in node.emcy.log) and time.monotonic() < t_end:
            _drain(master, 0.05)
        assert any(e.code == 0x8611 for e in node.emcy.log), node.emcy.log
        net.disconnect()
        net = None
        proc.send_signal(sig)
        code = _end(proc, master)
    finally:
        if net is not None:
            net.disconnect()
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
        os.close(master)
    assert code == 0
    s = json.loads(stats.read_text())
    assert s["ended_by"] == sig.name and s["protocol"] == "canopen"
    assert s["node"]["emcy"] >= 2 and s["clients_accepted"] >= 1
