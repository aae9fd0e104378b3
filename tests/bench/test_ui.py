"""The operator UI, headless (Textual's run_test and Pilot)."""

from __future__ import annotations

import asyncio
import json
import time
from pathlib import Path

import pytest
from conftest import ROOT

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


# ---- the start dialog: part number, repair order and stage, as a scanner enters them ---
def cli_args(*words):
    """The namespace ``bench run …`` parses (what the CLI hands the operator UI)."""
    from bench.cli import build_parser

    return build_parser().parse_args(["run", *words])


class DialogApp:
    """A bare app showing only the start dialog; ``answer`` what it was dismissed with."""

    def __new__(cls, dialog):
        from textual.app import App

        class _App(App):
            answer = "pending"

            def on_mount(self):
                self.push_screen(dialog, self._done)

            def _done(self, a):
                self.answer = a

        return _App()


async def scan(pilot, text):
    """A barcode scanner: the code's characters, then Enter."""
    for ch in text:
        await pilot.press("space" if ch == " " else ch)
    await pilot.press("enter")
    await pilot.pause(0.05)


def test_the_start_dialog_takes_a_scanned_part_order_and_stage():
    """Scanned one after another (each code and Enter), the fields fill in order: the
    part resolves through the parts table (its valve and recipe shown), an unknown code
    stays refused with the close matches, a stage that is none is refused, and an empty
    Enter starts with every answer."""
    from bench.cli.runs import part_resolver

    resolve, _ = part_resolver(cli_args("--no-ui"))
    dialog = StartDialog("", "ada", resolve_part=resolve)

    async def go():
        app = DialogApp(dialog)
        async with app.run_test(size=(120, 40)) as pilot:
            await until(lambda: app.screen is dialog)
            assert app.focused.id == "part"
            await scan(pilot, "G772K200A")  # no such part: refused, close matches shown
            problem = str(dialog.query_one("#problem").render())
            assert "G771K200A" in problem and "G773K200A" in problem
            assert app.focused.id == "part" and app.answer == "pending"
            app.focused.value = ""
            await scan(pilot, "EX-SERVO-40-T")
            assert "valve example-servo-40" in str(dialog.query_one("#part-info").render())
            assert app.focused.id == "serial"  # the next empty field
            await scan(pilot, "SN-4711")
            assert app.focused.id == "order"
            await scan(pilot, "RO-2026-88")
            assert app.focused.id == "stage"
            await scan(pilot, "as-foud")  # mistyped: refused, the focus stays
            assert "as-found or as-left" in str(dialog.query_one("#problem").render())
            app.focused.value = ""
            await scan(pilot, "as-found")  # the operator is filled: nothing empty after it
            await until(lambda: app.answer != "pending")
        return app.answer

    a = run_async(go())
    assert (a.part, a.serial, a.order, a.stage, a.operator) == (
        "EX-SERVO-40-T", "SN-4711", "RO-2026-88", "as-found", "ada",
    )  # fmt: skip
    assert "valve example-servo-40, recipe" in a.part_label


def test_the_start_dialog_refuses_an_order_without_stage_and_an_ambiguous_part(tmp_path):
    from bench.cli.runs import part_resolver

    table = tmp_path / "parts.yaml"
    table.write_text(
        "parts: 1\nentries:\n"
        "  - {name: any D661, regex: 'D661-.*', valve: moog-d661-20, recipe: "
        f"{ROOT / 'recipes/flow.yaml'}}}\n"
        "  - {name: the 5628, glob: 'D661-5628*', valve: moog-d661-20, recipe: "
        f"{ROOT / 'recipes/flow.yaml'}}}\n"
    )
    resolve, _ = part_resolver(cli_args("--no-ui", "--parts", str(table)))
    dialog = StartDialog("SN-1", "ada", order="RO-1", resolve_part=resolve)

    async def go():
        app = DialogApp(dialog)
        async with app.run_test(size=(120, 40)) as pilot:
            await until(lambda: app.screen is dialog)
            await scan(pilot, "D661-5628C")
            problem = str(dialog.query_one("#problem").render())
            assert "ambiguous" in problem and "any D661" in problem and "the 5628" in problem
            app.focused.value = ""
            await pilot.press("enter")  # an empty Enter: start — but the order lacks its stage
            await pilot.pause(0.05)
            assert "go together" in str(dialog.query_one("#problem").render())
            assert app.focused.id == "stage" and app.answer == "pending"
            await pilot.click("#cancel")
            await until(lambda: app.answer != "pending")
        return app.answer

    assert run_async(go()) is None


def run_async(coro):
    return asyncio.run(coro)


@pytest.mark.realtime
def test_a_run_started_from_the_dialog_records_its_part_order_and_stage(tmp_path):
    """The part entered in the dialog chooses the valve (and its limits): the run is of
    the part's valve, and run.json holds the part, the order and the stage."""
    from bench.cli.runs import part_resolver

    recipe = load_recipe(DATA / "slow_steps.yaml")
    args = cli_args(str(DATA / "slow_steps.yaml"), "--no-ui")
    resolve, for_part = part_resolver(args)
    app = RunApp(
        starter(recipe, "twin", for_part=for_part, out=tmp_path),
        title=recipe.name,
        valve="example valve",
        serial="",
        operator="ada",
        resolve_part=resolve,
    )

    async def go():
        async with app.run_test(size=(140, 45)) as pilot:
            await until(lambda: isinstance(app.screen, StartDialog))
            for code in ("EX-PROP-24", "SN-99", "RO-UI-1", "as-left"):
                await scan(pilot, code)
            await until(lambda: app.model.state == "running")
            app.sequencer.request_abort("enough: the test reads the record")
            await until(lambda: app.result is not None, timeout=30)
            await pilot.press("q")

    run_async(go())
    meta = json.loads((Path(app.result.record_dir) / "run.json").read_text())
    assert (meta["part"], meta["order"], meta["stage"]) == ("EX-PROP-24", "RO-UI-1", "as-left")
    assert meta["valve"] == "example-prop-24" and meta["serial"] == "SN-99"
