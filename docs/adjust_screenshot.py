"""Remake the pictures of docs/adjust.md: ``bench adjust`` on the example servovalve's
twin at null bias 1.2 % — the terminal's live table (docs/adjust-terminal.svg) and, where
Chromium and its driver are installed, the live page of ``--web`` (docs/adjust-page.png).

    python docs/adjust_screenshot.py
"""

from __future__ import annotations

import io
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

VALVE = "example-servo-40"
SECONDS = 6.0


def main() -> None:
    from rich.console import Console

    from bench.adjust import AdjustSession, flow_step, windows_of
    from bench.adjust_view import LiveView
    from bench.device_setup import make_device
    from bench.recipe import load_recipe
    from bench.web.adjust import AdjustFeed, PageServer, create_adjust_app
    from procedures.null_adjust import Excitation

    recipe = load_recipe(ROOT / "recipes" / "flow.yaml", VALVE, {"null_bias_pct": 1.2})
    windows = windows_of(flow_step(recipe).limits)
    exc = Excitation()
    console = Console(record=True, width=84, force_terminal=True, file=io.StringIO())
    title = (
        f"adjust — {recipe.valve.manufacturer} {recipe.valve.model} on twin: "
        f"±{exc.amplitude_pct:g} % triangle, {exc.period_s:g} s a period, "
        f"{exc.supply_bar:g} bar"
    )
    view = LiveView(console, title, windows, live=False)
    view.nudge = True
    feed = AdjustFeed()
    app = create_adjust_app(feed, title, {k: str(v) for k, v in windows.items()})
    server = PageServer(app).start()
    dev = make_device(recipe, "twin", realtime=True)

    def show(reading: object) -> None:
        view.last = reading  # type: ignore[assignment]
        view._times = [*view._times[-19:], reading.t]  # type: ignore[attr-defined]
        feed.publish(reading.as_dict())  # type: ignore[attr-defined]

    session = AdjustSession(
        dev, recipe.info, exc, windows, sensors=recipe.rig.sensors,
        command=recipe.rig.command, on_reading=show,
    )  # fmt: skip
    browser, driver = shutil.which("chromium"), shutil.which("chromedriver")
    shot = None
    if browser and driver:
        import threading

        def snap() -> None:
            nonlocal shot
            from selenium import webdriver
            from selenium.webdriver.chrome.service import Service

            from bench.report import QUIET_BROWSER_FLAGS

            opts = webdriver.ChromeOptions()
            opts.binary_location = browser
            profile = f"--user-data-dir={tempfile.mkdtemp()}"
            for flag in ("--headless=new", *QUIET_BROWSER_FLAGS, profile):
                opts.add_argument(flag)
            from selenium.webdriver.common.by import By
            from selenium.webdriver.support.ui import WebDriverWait

            try:
                d = webdriver.Chrome(service=Service(driver), options=opts)
            except Exception:
                session.stop("no browser")
                raise
            try:
                d.set_window_size(900, 640)
                d.get(server.url)
                row = d.find_element(By.ID, "f-null_bias_pct")
                WebDriverWait(d, 60).until(lambda _: "±" in row.text)
                while not (view.last and view.last.u_type_b):  # type: ignore[attr-defined]
                    time.sleep(0.1)
                time.sleep(1.0)
                shot = d.get_screenshot_as_png()
            finally:
                d.quit()
                session.stop("picture taken")

        threading.Thread(target=snap, daemon=True).start()
    session.run(SECONDS if shot is None and not (browser and driver) else 60.0)
    console.print(view.render())
    console.save_svg(str(ROOT / "docs" / "adjust-terminal.svg"), title="bench adjust")
    time.sleep(0.5)
    if shot:
        (ROOT / "docs" / "adjust-page.png").write_bytes(shot)
    server.close()
    print("wrote docs/adjust-terminal.svg" + (" and docs/adjust-page.png" if shot else ""))


if __name__ == "__main__":
    main()
