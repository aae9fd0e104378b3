"""The operator UI, headless (Textual's run_test and Pilot)."""

from __future__ import annotations

import asyncio
import json
import time
from pathlib import Path

import pytest

from bench.recipe import load_recipe
from bench.runner import starter
from bench.ui.app import Confirm, RunApp, StartDialog

DATA = Path(__file__).resolve().parents[1] / "data"


def make_app(tmp_path, **kw):
    recipe = load_recipe(DATA / "slow_steps.yaml")  # 10 s in real time

    return RunApp(
        starter(recipe, "twin", realtime=True, out=tmp_path),
        title=recipe.name,
        valve="example valve",
        serial="SN-7",
        operator="ada",
        **kw,
    )


async def until(pred, timeout=10.0):
    t0 = time.monotonic()
    while not pred():
        assert time.monotonic() - t0 < timeout, "condition not reached"
        await asyncio.sleep(0.02)


async def start_running(app, pilot):
    """Accept the start dialog as pre-filled and wait until the run is acquiring."""
    await until(lambda: isinstance(app.screen, StartDialog))
    await pilot.press("enter")
    await until(lambda: app.model.state == "running")


def run(coro):
    asyncio.run(coro)


@pytest.mark.realtime
def test_start_prompt_pause_resume_abort_with_confirmation(tmp_path):
    async def go():
        app = make_app(tmp_path)
        async with app.run_test(size=(140, 45)) as pilot:
            await until(lambda: isinstance(app.screen, StartDialog))
            assert app.screen.query_one("#serial").value == "SN-7"  # pre-filled
            await pilot.press("enter")
            await until(lambda: app.model.state == "running")
            await pilot.press("p")
            await until(lambda: app.model.state == "paused")
            await pilot.press("p")
            await until(lambda: app.model.state == "running")
            await pilot.press("a")
            await until(lambda: isinstance(app.screen, Confirm))
            await pilot.press("n")  # not confirmed: the run goes on
            await pilot.pause(0.2)
            assert app.model.state == "running"
            await pilot.press("a")
            await until(lambda: isinstance(app.screen, Confirm))
            await pilot.press("y")
            await until(lambda: app.result is not None)
            await pilot.press("q")
        assert app.result.status == "aborted"
        states = [
            x["state"]
            for x in map(
                json.loads, (Path(app.result.record_dir) / "events.jsonl").read_text().splitlines()
            )
            if x["kind"] == "state"
        ]
        assert "paused" in states and states[-3:] == ["aborting", "safe", "aborted"]
        meta = json.loads((Path(app.result.record_dir) / "run.json").read_text())
        assert meta["serial"] == "SN-7" and meta["operator"] == "ada"

    run(go())


@pytest.mark.realtime
def test_emergency_stop_works_whatever_has_focus(tmp_path):
    async def go():
        app = make_app(tmp_path)
        async with app.run_test(size=(140, 45)) as pilot:
            await start_running(app, pilot)
            await pilot.press("a")  # a modal dialog has the focus now
            await until(lambda: isinstance(app.screen, Confirm))
            await pilot.press("e")
            await until(lambda: app.result is not None)
            assert app.sequencer.device.health().state == "safe"
        assert app.result.status == "aborted" and "emergency" in app.result.reason

    run(go())


@pytest.mark.realtime
def test_quit_is_refused_while_running_and_works_when_done(tmp_path):
    async def go():
        app = make_app(tmp_path)
        async with app.run_test(size=(140, 45)) as pilot:
            await start_running(app, pilot)
            await pilot.press("q")
            await pilot.pause(0.2)
            assert app.is_running and app.running  # still there, run goes on
            app.sequencer.request_abort("test")
            await until(lambda: app.result is not None)
            await pilot.press("q")
        assert app.return_value is app.result

    run(go())


@pytest.mark.realtime
def test_the_run_aborts_to_safe_when_the_ui_dies(tmp_path):
    async def go():
        app = make_app(tmp_path)
        async with app.run_test(size=(140, 45)) as pilot:
            await start_running(app, pilot)
            app.exit()  # the terminal closed
        return app

    app = asyncio.run(go())
    assert app.result is not None and app.result.status == "aborted"
    assert "operator UI closed" in app.result.reason
    assert app.sequencer.device.health().state == "safe"


def test_cancel_and_declined_pressure_start_nothing(tmp_path):
    async def go(confirm):
        app = make_app(tmp_path, confirm_pressure=confirm)
        async with app.run_test(size=(140, 45)) as pilot:
            await until(lambda: isinstance(app.screen, StartDialog))
            if confirm:
                await pilot.press("enter")
                await until(lambda: isinstance(app.screen, Confirm))
                await pilot.press("n")
            else:
                await pilot.click("#cancel")
            await pilot.pause(0.1)
        return app

    for confirm in (False, True):
        app = asyncio.run(go(confirm))
        assert app.sequencer is None and app.result is None
    assert not list(tmp_path.glob("*/run.json"))


@pytest.mark.realtime
def test_a_whole_run_in_the_ui_fills_the_checks(tmp_path):
    recipe = load_recipe(DATA / "can_flow.yaml")

    async def go():
        app = RunApp(
            starter(recipe, "twin", out=tmp_path), title=recipe.name, valve="v", ask_start=False
        )
        async with app.run_test(size=(140, 45)) as pilot:
            await until(lambda: app.result is not None, timeout=30)
            await pilot.pause(0.2)
            table = app.query_one("#checks")
            assert table.row_count == 3
            await pilot.press("q")
        return app

    app = asyncio.run(go())
    assert app.result.status == "passed"


@pytest.mark.realtime
def test_twin_console_changes_parameters_and_injects_faults_live(realtime_process):
    import can

    from bench.ui.twin_console import TwinConsole
    from devices.hil.twin_daq import TwinDaq, serve_on_bus
    from devices.twin import TwinDevice
    from twin.catalogue import from_catalogue

    bus = can.Bus(interface="virtual", channel="vt-console")
    daq, stop = serve_on_bus(
        lambda send: TwinDaq(
            TwinDevice(from_catalogue("example-servo-40"), pacing="realtime", chunk_s=0.002), send
        ),
        bus,
    )

    async def go():
        app = TwinConsole(daq, None, "test")
        async with app.run_test(size=(140, 40)) as pilot:
            await pilot.pause(0.3)
            for text in (
                "hysteresis_pct=2.5",
                "fault spool_stuck",
                "fault sensor_dropout p_a",
                "nonsense",
                "damping=0",
                "fault sensor_stuck flow",
                "clear sensor_stuck",
            ):
                app.query_one("#command").value = text  # typed by the engineer
                await pilot.press("enter")
                await pilot.pause(0.05)
            await pilot.pause(0.3)
        return app

    try:
        app = asyncio.run(go())
    finally:
        stop.set()
        daq.close()
        bus.shutdown()
    assert daq.device.valve.hysteresis_pct == 2.5
    kinds = {f.kind for f in daq.device.faults.active}
    assert {"spool_stuck", "sensor_dropout"} <= kinds and "sensor_stuck" not in kinds
    assert len(app.changes) == 7 and "cleared sensor_stuck flow" in app.changes[6]
    assert "set hysteresis_pct = 2.5" in app.changes[0]
    assert "rejected 'nonsense'" in app.changes[3] and "damping" in app.changes[4]
    assert all(line[:2].isdigit() and line[2] == ":" for line in app.changes)  # timed


@pytest.mark.realtime
def test_the_twin_console_during_a_hil_run_changes_what_the_bench_measures(
    tmp_path, realtime_process
):
    """`bench twin serve --ui`: the console (driven by Textual's Pilot) on a HiL server
    while the bench's CAN driver runs a flow recipe over socketcand. A null bias typed
    into the console is what the next flow measurement reads (the catalogue valve has
    none); a sensor wire break injected during a run faults it to safe; the console shows
    the loop's health and the connected client, and logs both changes with their time."""
    from bench.runner import execute
    from bench.ui.twin_console import TwinConsole
    from core.signals import SignalRange
    from devices.hil.can_server import HilServer
    from twin.catalogue import from_catalogue
    from twin.valvefile import load_valve

    recipe = load_recipe(DATA / "hil_flow.yaml")
    valve = load_valve("example-servo-40")
    server = HilServer(
        from_catalogue("example-servo-40"), SignalRange.from_dict(valve.signal), port=0
    )
    port = server.start()
    options = {
        "interface": "socketcand",
        "channel": "can0",
        "options": {"host": "127.0.0.1", "port": port},
    }
    seen: dict[str, str] = {}

    async def go():
        app = TwinConsole(server.daq, server.server, "HiL test")
        async with app.run_test(size=(140, 40)) as pilot:

            async def type_(text):
                app.query_one("#command").value = text  # typed by the engineer
                await pilot.press("enter")
                await pilot.pause(0.05)

            await type_("null_bias_pct=1.5")
            biased = await asyncio.to_thread(
                execute, recipe, "can", out=tmp_path / "a", device_options=options
            )
            run = asyncio.ensure_future(
                asyncio.to_thread(
                    execute, recipe, "can", out=tmp_path / "b", device_options=options
                )
            )
            await until(lambda: server.daq.state == "running", timeout=20)
            await pilot.pause(0.3)
            health = app.query_one("#health")
            seen["clients"] = str(health.get_cell("clients", "value"))
            seen["lateness"] = str(health.get_cell("lateness p50 / p99 / max", "value"))
            await type_("fault sensor_dropout p_a")
            faulted = await run
        return app, biased, faulted

    try:
        app, biased, faulted = asyncio.run(go())
    finally:
        server.close()
    # fails its ±1 % limit: the bench measured the twin the console changed
    assert biased.status == "failed"
    flow = biased.steps[0].characteristics
    assert flow["null_bias_pct"] == pytest.approx(1.5, abs=0.05)
    assert faulted.status == "error" and "p_a" in faulted.reason
    # the bench drove the rig safe: its e-stop frame reached the DAQ, which holds it
    assert server.daq.state == "safe" and "estop" in server.daq.faults
    assert seen["clients"] == "1" and "ms" in seen["lateness"]
    assert "set null_bias_pct = 1.5" in app.changes[0]
    assert "fault sensor_dropout p_a injected" in app.changes[1]
    assert all(line[:2].isdigit() and line[2] == ":" for line in app.changes)  # timed


def test_picker_returns_the_chosen_recipe_or_run(tmp_path):
    from bench.ui.picker import Picker

    recipes = [(Path("recipes/flow.yaml"), "Flow"), (Path("recipes/step.yaml"), "Step")]
    runs = [{"id": "20261214-x", "status": "passed", "dir": str(tmp_path)}]

    async def go(keys):
        app = Picker(recipes, runs)
        async with app.run_test() as pilot:
            await pilot.pause(0.1)
            for k in keys:
                await pilot.press(k)
            await pilot.pause(0.1)
        return app.return_value

    assert asyncio.run(go(["down", "enter"])) == ("recipe", Path("recipes/step.yaml"))
    assert asyncio.run(go(["tab", "enter"]))[0] == "run"
