"""The operator's map in a real browser (issue 19): headless Debian Chromium, driven by
selenium, opens the page of a running ``sim --ui``, sees the 5 drones, an estimate that
moves with the ticks and the emitter's dashed predicted path over the horizon; presses Hold
(the predicted path leaves the map with the first held tick), then Abort and confirms; the
SITL's own truth, taken when the service lets go of the swarm, shows every drone back at its
launch point, landed and disarmed.

The flight is ``cmd_sim``'s wiring (:class:`gcs_loc.cli.run.LiveMap` around
:func:`sim_mission`) with the swarm in this process, so that its truth can be read.
``GCS_LOC_UI_SCREENSHOT=docs/img/ui.png`` also saves the screenshot there.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
from pathlib import Path
from typing import Any

import pytest
from reliability.flights import FlightThread, SwarmTruth, small_mission

from gcs_loc.cli.run import LiveMap
from gcs_loc.mission import load_mission
from gcs_loc.service.live import NullView
from gcs_loc.service.runner import RunnerSettings
from gcs_loc.service.session import sim_mission

pytestmark = pytest.mark.integration

CHROMIUM = "/usr/bin/chromium"
CHROMEDRIVER = "/usr/bin/chromedriver"
CHROME_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                "--no-first-run", "--disable-background-networking",
                "--disable-component-update", "--disable-sync", "--window-size=1400,900")


# the page's predicted-path layer and the tick it last drew, in one script (no tick between)
_PREDICTED_JS = """
const ll = layers.predicted.getLatLngs().map((p) => [p.lat, p.lng]);
const s = lastSnap || {};
return {layer: ll, tick: s.tick ?? null, est: s.est ?? null, held: !!s.held,
        predicted: s.predicted ?? null};
"""


def _browser(tmp_path: Path) -> Any:
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    if not (os.access(CHROMIUM, os.X_OK) and os.access(CHROMEDRIVER, os.X_OK)):
        pytest.fail(f"{CHROMIUM} and {CHROMEDRIVER} are needed (Debian packages chromium and "
                    "chromium-driver; .ci/run installs them)")
    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for flag in CHROME_FLAGS:
        opts.add_argument(flag)
    opts.add_argument(f"--user-data-dir={tmp_path / 'chromium-profile'}")
    return webdriver.Chrome(service=Service(executable_path=CHROMEDRIVER), options=opts)


def _wait(driver: Any, what: str, cond: Any, timeout_s: float = 60.0) -> Any:
    from selenium.webdriver.support.ui import WebDriverWait

    return WebDriverWait(driver, timeout_s, poll_frequency=0.2).until(
        lambda d: cond(d), message=what)


def test_browser_sees_the_swarm_and_abort_lands_every_drone(tmp_path: Path,
                                                            monkeypatch) -> None:
    from selenium.webdriver.common.by import By

    monkeypatch.setenv("SE_OFFLINE", "true")  # selenium never looks for drivers online
    path = small_mission(tmp_path, duration_s=600.0)
    mission = load_mission(path)
    truth = SwarmTruth()
    live = LiveMap(argparse.Namespace(ui=("127.0.0.1", 0), ui_tiles=None), mission, NullView())
    assert live.server is not None and live.commands is not None
    out = tmp_path / "out"

    def fly() -> Any:
        result = sim_mission(mission, out, 10.0, 3, live.view,
                             settings=RunnerSettings(solver_process=False),
                             start_swarm=truth, commands=live.commands)
        live.finish(result)
        return result

    flight = FlightThread(fly).start()
    driver = _browser(tmp_path)
    try:
        driver.get(f"{live.server.url}?token={live.server.token}")
        _wait(driver, "5 drones on the map",
              lambda d: len(d.find_elements(By.CSS_SELECTOR, "svg.drone-marker")) == 5)
        _wait(driver, "a first estimate",
              lambda d: d.find_element(By.ID, "est").text not in ("", "estimate —"))
        tick = int(driver.find_element(By.TAG_NAME, "body").get_attribute("data-tick"))
        first = driver.find_element(By.ID, "est").text
        _wait(driver, "two more ticks",
              lambda d: int(d.find_element(By.TAG_NAME, "body").get_attribute("data-tick"))
              >= tick + 2)
        assert driver.find_element(By.ID, "est").text != first, "the estimate never moved"
        rows = driver.find_elements(By.CSS_SELECTOR, "#drones tbody tr")
        assert [r.get_attribute("data-sysid") for r in rows] == ["1", "2", "3", "4", "5"]
        _wait(driver, "two more ticks",
              lambda d: int(d.find_element(By.TAG_NAME, "body").get_attribute("data-tick"))
              >= tick + 4)
        # the predicted path: a dashed polyline from the estimate through the H predicted
        # steps, the very points of the tick it drew (the page's layer and its last tick,
        # read in one script)
        h = mission.planner.horizon
        drawn = driver.execute_script(_PREDICTED_JS)
        assert drawn["tick"] is not None and drawn["predicted"] is not None, drawn
        assert len(drawn["predicted"]) == h and len(drawn["layer"]) == h + 1, drawn
        assert drawn["layer"] == [drawn["est"], *drawn["predicted"]], drawn
        path = driver.find_element(By.CSS_SELECTOR, "path.predicted")
        assert path.get_attribute("stroke-dasharray") == "8 6"
        assert path.get_attribute("d").count("L") >= 1, path.get_attribute("d")
        assert len(driver.find_elements(By.CSS_SELECTOR, "path.predicted-ring")) == 1
        assert "predicted path" in driver.find_element(By.ID, "legend").text
        shot = tmp_path / "ui.png"
        driver.save_screenshot(str(shot))
        if os.environ.get("GCS_LOC_UI_SCREENSHOT"):
            shutil.copyfile(shot, os.environ["GCS_LOC_UI_SCREENSHOT"])
        # Abort asks first: Cancel sends nothing
        driver.find_element(By.ID, "btn-abort").click()
        _wait(driver, "the confirmation", lambda d: d.find_element(By.ID, "confirm").is_displayed())
        driver.find_element(By.ID, "confirm-no").click()
        assert live.commands.log() == [] and flight.is_alive()
        # Hold: a held tick predicts nothing, and the page takes the predicted path away
        driver.find_element(By.ID, "btn-hold").click()
        _wait(driver, "the confirmation", lambda d: d.find_element(By.ID, "confirm").is_displayed())
        driver.find_element(By.ID, "confirm-yes").click()
        _wait(driver, "a held tick without a predicted path",
              lambda d: (lambda st: st["held"] and st["predicted"] is None
                         and st["layer"] == [])(d.execute_script(_PREDICTED_JS)))
        driver.find_element(By.ID, "btn-abort").click()
        _wait(driver, "the confirmation", lambda d: d.find_element(By.ID, "confirm").is_displayed())
        driver.find_element(By.ID, "confirm-yes").click()
        _wait(driver, "the abort said on screen",
              lambda d: "operator: abort" in d.find_element(By.ID, "events").text)
        _wait(driver, "the run's end on screen",
              lambda d: "run ended: aborted" in d.find_element(By.ID, "status").text,
              timeout_s=240.0)
    finally:
        driver.quit()
        flight.join()
        live.close()
    result = flight.outcome()
    assert result.status == "aborted", result.summary
    s = json.loads((out / "summary.json").read_text())
    assert [c["command"] for c in s["operator_commands"]] == ["hold", "abort"]
    assert s["operator_commands"][1]["result"] == "every drone returns to launch and lands"
    assert s["ticks"] < mission.ticks
    assert s["vehicles_landed"] == 5, s["vehicle_end_states"]
    # the SITL's truth: every drone on the ground, disarmed, where it took off
    assert [v.sysid for v in truth.at_exit] == [v.sysid for v in mission.vehicles]
    homes = {v.sysid: (v.start_x_m, v.start_y_m) for v in mission.vehicles}
    assert truth.not_down(homes, home_tol_m=15.0) == []
