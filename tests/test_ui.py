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

DATA = Path(__file__).parent / "data"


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


@pytest.mark.slow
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


def test_twin_console_changes_parameters_and_injects_faults_live(realtime_process):
    import can

    from bench.ui.twin_console import TwinConsole
    from devices.twin import TwinDevice
    from devices.twin_daq import TwinDaq, serve_on_bus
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
    assert {"spool_stuck", "sensor_dropout"} <= kinds
    assert len(app.changes) == 5
    assert "set hysteresis_pct = 2.5" in app.changes[0]
    assert "rejected 'nonsense'" in app.changes[3] and "damping" in app.changes[4]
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
