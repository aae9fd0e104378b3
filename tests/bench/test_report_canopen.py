"""The certificate of a run on a digital valve: its "Digital valve" section states the
identity the valve reported and every parameter that changed between the snapshots read
before and after the run. The record is the one the CANopen driver writes (its
description built by ``Cia408Valve.describe`` on the object dictionary of the valve's
generated EDS); no bus is needed to render it."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import pytest

VALVE = "example-servo-40"


def _described(tmp_path: Path, edit_after: dict[str, Any] | None) -> dict[str, Any]:
    """The valve's closing description as the driver records it: identity, a "before"
    snapshot (the EDS's defaults) and an "after" one with ``edit_after`` applied."""
    import canopen

    from devices.canopen.eds import load_eds
    from devices.canopen.profile import Identity, eds_text
    from devices.canopen.valve import Cia408Valve
    from twin.valvefile import load_valve

    vf = load_valve(VALVE)
    ident = Identity.of(vf, serial=4711)
    eds = tmp_path / "valve.eds"
    eds.write_text(eds_text(ident, vf.manufacturer, vf.model))
    od = load_eds(eds, 1)
    valve = Cia408Valve({"interface": "virtual"}, 1, eds, vf)
    valve.node = canopen.RemoteNode(1, od)
    valve.identity = ident
    before: dict[str, Any] = {}
    for obj in od.values():
        for var in list(obj.values()) if hasattr(obj, "values") else [obj]:
            before[f"0x{var.index:04X}:{var.subindex:02X}"] = var.default
    valve.snapshots = {"before": before}
    if edit_after is not None:
        valve.snapshots["after"] = {**before, **edit_after}
    return {"kind": "canopen", "daq": {"kind": "nidaq"}, "canopen": valve.describe()}


def _render(tmp_path: Path, device: dict[str, Any], printed: bool = False) -> str:
    from bench.record.reader import RunRecord
    from bench.report import render

    run = tmp_path / "run"
    run.mkdir()
    meta = {"run_id": "r-co", "valve": VALVE, "started": 1.7e9, "device": device}
    (run / "run.json").write_text(json.dumps(meta))
    return render(RunRecord.open(run), printed=printed)


def _section(page: str) -> str:
    m = re.search(r"<section id='digital-valve'>.*?</section>", page, re.S)
    assert m, "no Digital valve section"
    return m.group(0)


@pytest.mark.parametrize("printed", [False, True])  # the HTML and what the PDF prints
def test_the_certificate_lists_the_identity_and_every_changed_parameter(tmp_path, printed):
    from devices.canopen.profile import Identity
    from twin.valvefile import load_valve

    # the customer's offset and gain changed; the status word (process data) and the
    # heartbeat (the bench sets it) also differ, and are not parameters of the valve
    device = _described(
        tmp_path,
        {"0x6324:01": 120, "0x6322:01": 17000, "0x6041:00": 7, "0x1017:00": 50},
    )
    sec = _section(_render(tmp_path, device, printed))
    assert "<h2>Digital valve</h2>" in sec
    want = Identity.of(load_valve(VALVE), serial=4711)
    for text in (VALVE, f"0x{want.vendor_id:08X}", f"0x{want.product_code:08X}", "4711"):
        assert text in sec, text
    rows = re.findall(
        r"<tr><td>(0x[0-9A-F]{4}:[0-9A-F]{2})</td><td>([^<]*)</td>"
        r"<td>([^<]*)</td><td>([^<]*)</td></tr>",
        sec,
    )
    by = {r[0]: r[1:] for r in rows}
    assert set(by) == {"0x6322:01", "0x6324:01"}, rows
    name, before, after = by["0x6324:01"]
    assert name and before == "0" and after == "120", by
    assert by["0x6322:01"][2] == "17000"
    assert "No parameter changed" not in sec


def test_no_change_and_an_unread_after_snapshot_are_said_so(tmp_path):
    sec = _section(_render(tmp_path, _described(tmp_path, {})))
    assert "No parameter changed" in sec
    (tmp_path / "run").rename(tmp_path / "run0")
    sec = _section(_render(tmp_path, _described(tmp_path, None)))
    assert "could not be read after the run" in sec


def test_a_run_without_a_digital_valve_has_no_such_section(tmp_path):
    page = _render(tmp_path, {"kind": "twin"})
    assert "digital-valve" not in page


def test_the_valves_pressure_transducer_and_timing_are_stated(tmp_path):
    """Two acquisitions' differences between the valve's load pressure and the rig's
    p_A − p_B, pooled as the driver pools them (PressureCheck.merge): the certificate
    states the pooled mean ± standard deviation, the largest magnitude, the count, and
    the valve's worst lateness behind its SYNC."""
    import numpy as np

    from devices.canopen.valve import PressureCheck

    rng = np.random.default_rng(3)
    a, b = rng.normal(0.3, 0.1, 400), rng.normal(0.1, 0.1, 600)
    pooled, first, second = PressureCheck(), PressureCheck(), PressureCheck()
    first.add(np.append(a, np.nan))  # a NaN (a sample the rig did not take) is left out
    second.add(b)
    pooled.merge(first)
    pooled.merge(second)
    both = np.concatenate([a, b])
    s = pooled.summary()
    assert s["n"] == 1000
    assert s["mean_bar"] == pytest.approx(both.mean(), abs=1e-12)
    assert s["sd_bar"] == pytest.approx(both.std(ddof=1), rel=1e-9)
    assert s["max_abs_bar"] == pytest.approx(np.abs(both).max())
    device = _described(tmp_path, {})
    device["canopen"]["streams"] = {
        "acquisitions": 2,
        "time_base": "the valve's time stamp 0x1013",
        "valve_late_p99_ms": 4.46,
        "valve_late_max_ms": 12.71,
        "unanswered": 3,
        "valve_pressure_vs_rig": s,
    }
    sec = _section(_render(tmp_path, device))
    assert "the valve&#x27;s time stamp 0x1013" in sec
    assert "4.5 / 12.7 ms" in sec
    assert "<td>SYNCs the valve left unanswered</td><td>3</td>" in sec
    assert f"{s['mean_bar']:+.2f} ± {s['sd_bar']:.2f} bar" in sec and "1000 samples" in sec
