"""Rig files (devices/rigfile.py): the shipped examples load, bad input names file, line
and key, and the rig profile carries the wiring's sensors under a recipe's rig block."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest

from core.channels import Circuit
from core.yamlspec import SpecError
from devices.rig import default_sensors
from devices.rigfile import RIG_ENV, AnalogWiring, CounterWiring, load_rig, rig_path

ROOT = Path(__file__).resolve().parents[2]
NI = (ROOT / "rigs" / "ni-example.yaml").read_text()


@pytest.mark.parametrize("spelling", ["nidaq", "NIDAQmx"])
def test_a_rig_file_may_name_the_ni_kind_by_the_device_name(tmp_path, spelling):
    """``daq: {kind: nidaq}`` (the ``--device`` name) is the kind ``nidaqmx`` names."""
    path = tmp_path / "ni.yaml"
    path.write_text(NI.replace("kind: nidaqmx", f"kind: {spelling}"))
    assert load_rig(path).daq_kind == "nidaqmx"


def test_the_ni_example_wires_every_channel_and_circuit():
    rig = load_rig(ROOT / "rigs" / "ni-example.yaml")
    assert rig.daq_kind == "nidaqmx" and rig.device == "Dev1"
    assert set(rig.channels) == {
        "command",
        "spool",
        "flow",
        "p_a",
        "p_b",
        "p_p",
        "p_t",
        "tank_flow",
        "oil_temp",
    }
    assert set(rig.manifold) == set(Circuit)  # flow_load runs: a load circuit and valve
    assert rig.load_valve is not None and rig.supply_setpoint is not None
    p_a = rig.channels["p_a"]
    assert isinstance(p_a, AnalogWiring) and p_a.shunt_ohm == 249 and p_a.signal.unit == "mA"
    # 12 mA is mid-scale: 200 bar; DAQmx reports amperes (si_factor)
    assert p_a.to_value(12.0) == pytest.approx(200.0) and p_a.si_factor == 1e-3
    assert p_a.to_signal(p_a.to_value(7.3)) == pytest.approx(7.3)
    # the sensors are the bench's defaults, so the twin behind it measures as embedded
    # as the embedded twin's bench, a calibration certificate apart
    sensors = {k: replace(v, calibration=None) for k, v in rig.profile().sensors.items()}
    assert sensors == default_sensors()
    assert str(rig.profile().sensors["p_a"].calibration) == "PT-0412 (2026-09-14)"
    assert rig.lines[-1] == rig.supply_enable == "Dev1/port0/line4"


def test_the_can_example_is_a_rig_file_too():
    rig = load_rig(ROOT / "rigs" / "can-example.yaml")
    profile = rig.profile()
    assert rig.daq_kind == "can"
    assert profile.can["interface"] == "socketcand" and profile.can["options"]["port"] == 29536


def test_a_recipes_rig_block_keeps_the_test_conditions_and_may_override():
    rig = load_rig(ROOT / "rigs" / "ni-example.yaml")
    profile = rig.profile({"supply_pressure_bar": 140, "sensors": {"flow": {"noise_rms": 0.5}}})
    assert profile.supply_pressure_bar == 140
    assert profile.sensors["flow"].noise_rms == 0.5
    assert profile.sensors["flow"].high == 100  # the rest from the rig file
    assert profile.settle_timeout_s == 5


def _problems(tmp_path, text):
    path = tmp_path / "rig.yaml"
    path.write_text(text)
    with pytest.raises(SpecError) as e:
        load_rig(path)
    return [str(p) for p in e.value.problems], e.value.problems


@pytest.mark.parametrize(
    ("old", "new", "key", "message"),
    [
        (
            "scale: {low: 0, high: 400}",
            "scale: {low: 0, high: .nan}",
            "channels.p_a.scale.high",
            "finite",
        ),
        (
            "scale: {low: 0, high: 400}",
            "scale: {low: 0, high: .inf}",
            "channels.p_a.scale.high",
            "finite",
        ),
        (
            "scale: {low: 0, high: 400}",
            "scale: {low: 0, high: 1.0e+300}",
            "channels.p_a.scale.high",
            "outside",
        ),
        (
            "scale: {low: 0, high: 400}",
            "scale: {low: 0, high: '400'}",
            "channels.p_a.scale.high",
            "quoted",
        ),
        (
            "physical: Dev1/ai2",
            "physical: Dev1/ao2",
            "channels.p_a.physical",
            "not a physical ai channel",
        ),
        (
            "physical: Dev1/ai2",
            "physical: Dev1/ai1",
            "channels.p_a.physical",
            "wired to channels.flow",
        ),
        (
            "terminal: differential\n    signal: {kind: current",
            "terminal: diferential\n    signal: {kind: current",
            "channels.p_a.terminal",
            "did you mean 'differential'",
        ),
        (
            "signal: {kind: current, min: 4, max: 20}\n    range: [0, 20]\n    shunt_ohm: 249\n"
            "    scale: {low: 0, high: 400}\n    noise_rms: 0.05\n",
            "signal: {kind: current, min: 4, max: 200}\n    range: [0, 20]\n    shunt_ohm: 249\n"
            "    scale: {low: 0, high: 400}\n    noise_rms: 0.05\n",
            "channels.p_a.signal.max",
            "beyond ±60 mA",
        ),
        ("  p_t:", "  p_x:", "channels.p_x", "not a bench channel"),
        (
            "daq: {kind: nidaqmx, device: Dev1}",
            "daq: {kind: nidaqxm, device: Dev1}",
            "daq.kind",
            "did you mean 'nidaqmx'",
        ),
        (
            "blocked: [Dev1/port0/line1]",
            "blocked: [Dev1/port0/line0]",
            "manifold.blocked",
            "the same lines as flow",
        ),
        (
            "enable: Dev1/port0/line4",
            "enable: Dev1/port0/line0",
            "supply.enable",
            "a manifold line too",
        ),
        (
            "  scale: {low: 0, high: 1}\nsettle",
            "  scale: {low: 0, high: 2}\nsettle",
            "load_valve.scale",
            "opening",
        ),
        ("settle_timeout_s: 5", "settle_timeout_s: -1", "settle_timeout_s", "outside"),
        # hostile numbers out of all proportion, and an NI name in another case
        ("settle_timeout_s: 5", "settle_timeout_s: 1.0e-300", "settle_timeout_s", "0.001 ≤"),
        (
            "    accuracy: {pct_fs: 0.1}\n    calibration",
            "    accuracy: {offset: 1.0e+300}\n    calibration",
            "channels.p_a.accuracy.offset",
            "at most the sensor's span",
        ),
        (
            "noise_rms: 0.05\n    accuracy: {pct_fs: 0.1}\n    calibration",
            "noise_rms: 1.0e+300\n    accuracy: {pct_fs: 0.1}\n    calibration",
            "channels.p_a.noise_rms",
            "0 ≤ x ≤ 400",
        ),
        (
            "physical: Dev1/ai2",
            "physical: DEV1/ai1",
            "channels.p_a.physical",
            "wired to channels.flow",
        ),
        (
            "blocked: [Dev1/port0/line1]",
            "blocked: [DEV1/port0/line0]",
            "manifold.blocked",
            "the same lines as flow",
        ),
        (
            "    accuracy: {pct_fs: 0.1}\n    calibration",
            "    accuracy: {pct_fs: -0.1}\n    calibration",
            "channels.p_a.accuracy.pct_fs",
            "outside",
        ),
        (
            "    accuracy: {pct_fs: 0.1}\n    calibration",
            "    accuracy: {pct_fs: .nan}\n    calibration",
            "channels.p_a.accuracy.pct_fs",
            "finite",
        ),
        (
            "    accuracy: {pct_fs: 0.1}\n    calibration",
            "    accuracy: {pct_span: 0.1}\n    calibration",
            "channels.p_a.accuracy.pct_span",
            "unknown key",
        ),
        (
            "calibration: {id: PT-0412, date: 2026-09-14}",
            "calibration: {id: PT-0412, date: 2026-13-01}",
            "channels.p_a.calibration.date",
            "not a date",
        ),
    ],
)
def test_bad_rig_files_name_file_line_and_key(tmp_path, old, new, key, message):
    assert old in NI, old
    texts, problems = _problems(tmp_path, NI.replace(old, new, 1))
    hit = [p for p in problems if p.key == key]
    assert hit, texts
    assert message in hit[0].message, texts
    assert hit[0].line is not None and str(tmp_path / "rig.yaml") in str(hit[0])


def test_a_rig_file_without_command_or_with_a_wrong_type_is_refused(tmp_path):
    text = NI.replace(
        "  command:\n    physical: Dev1/ao0\n", "  commandx:\n    physical: Dev1/ao0\n"
    )
    texts, _ = _problems(tmp_path, text)
    assert any("missing channels.command" in t for t in texts), texts
    texts, _ = _problems(tmp_path, NI.replace("rig: 1", "rig: yes"))
    assert any("rig: must be a number" in t for t in texts), texts
    texts, _ = _problems(tmp_path, NI.replace("noise_rms: 0.02", "noise_rms: [0.02]"))
    assert any("channels.flow.noise_rms: must be a number" in t for t in texts), texts


def test_a_gear_meter_on_a_counter(tmp_path):
    text = NI.replace(
        "  flow:\n    physical: Dev1/ai1\n    terminal: differential\n"
        "    signal: {kind: voltage, min: -10, max: 10}\n    scale: {low: -100, high: 100}\n"
        "    noise_rms: 0.02\n",
        "  flow:\n    counter: Dev1/ctr0\n    pulses_per_litre: 600\n    max_lpm: 100\n",
    )
    path = tmp_path / "gear.yaml"
    path.write_text(text)
    rig = load_rig(path)
    flow = rig.channels["flow"]
    assert isinstance(flow, CounterWiring) and flow.pulses_per_litre == 600
    assert rig.profile().sensors["flow"].high == 100
    texts, _ = _problems(tmp_path, text.replace("pulses_per_litre: 600", "pulses_per_litre: 0"))
    assert any("channels.flow.pulses_per_litre" in t and "outside" in t for t in texts), texts


def test_the_rig_file_comes_from_the_option_or_the_environment(monkeypatch):
    monkeypatch.setenv(RIG_ENV, "rigs/ni-example.yaml")
    assert rig_path(None) == "rigs/ni-example.yaml"
    assert rig_path("other.yaml") == "other.yaml"
    monkeypatch.delenv(RIG_ENV)
    assert rig_path(None) is None


def test_accuracy_and_calibration_reach_the_sensors_and_the_command(tmp_path):
    """A channel's accuracy and calibration as the rig file states them are the
    sensor's (and the command output's) the uncertainties use."""
    text = NI.replace(
        "    accuracy: {pct_fs: 0.1}\n    calibration: {id: PT-0412, date: 2026-09-14}",
        "    accuracy: {pct_fs: 0.05, pct_reading: 0.1}\n"
        "    calibration: {id: K-17, date: 2026-03-01}",
        1,
    ).replace("accuracy: {pct_fs: 0.05}   # the AO", "accuracy: {pct_fs: 0.02}   # the AO", 1)
    text = text.replace("    accuracy: {pct_fs: 0.1}\n  p_p:", "  p_p:", 1)  # p_b: none stated
    path = tmp_path / "rig.yaml"
    path.write_text(text)
    profile = load_rig(path).profile()
    p_a = profile.sensors["p_a"]
    assert (p_a.accuracy.pct_fs, p_a.accuracy.pct_reading) == (0.05, 0.1)
    assert str(p_a.calibration) == "K-17 (2026-03-01)"
    assert profile.command.accuracy.pct_fs == 0.02
    assert profile.sensors["p_b"].accuracy is None  # not stated: not assumed


@pytest.mark.parametrize(
    ("sensor", "key", "words"),
    [
        ("flow: {accuracy: {offset: 1.0e+300}}", "rig.sensors.flow.accuracy.offset", "200 l/min"),
        ("p_a: {noise_rms: 1.0e+300}", "rig.sensors.p_a.noise_rms", "0 ≤ x ≤ 400 bar"),
        ("p_a: {high: 10, noise_rms: 20}", "rig.sensors.p_a.noise_rms", "0 ≤ x ≤ 10 bar"),
        ("command: {accuracy: {offset: 3}}", "rig.sensors.command.accuracy.offset", "x ≤ 2"),
    ],
)
def test_a_recipes_noise_or_offset_beyond_the_sensors_span_is_refused(tmp_path, sensor, key, words):
    """An offset of 1e300 made every uncertainty null and a noise of 1e300 every reading
    noise; both are bounded by the sensor's span, named at file, line and key."""
    from core.yamlspec import load
    from devices.rig import rig_problems

    path = tmp_path / "r.yaml"
    path.write_text(f"rig:\n  sensors:\n    {sensor}\n")
    doc = load(path)
    (problem,) = rig_problems(doc, ("rig",), doc.data["rig"])
    assert problem.key == key and problem.line == 3 and problem.file == str(path)
    assert words in problem.message and "at most the sensor's span" in problem.message
