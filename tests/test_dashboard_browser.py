"""The dashboard in a real browser: Debian's headless Chromium, driven by Selenium, during a real mission.

``rover drive`` and ``rover sim --realtime`` (the Unity world) run as processes on 127.0.0.1;
the page must show a live mission: numbers and map change, the rover marker moves, the console
stays clean and the screenshot is not blank. Outside CI the test skips, naming what is missing;
under CI=true or ROVER_REQUIRE_DATA=1 (.ci/run) a missing browser fails it. Set
ROVER_DASHBOARD_SCREENSHOT=PATH to keep the screenshot.
"""

from __future__ import annotations

import math
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from test_server import DriveProcess

CHROMIUM = Path("/usr/bin/chromium")
CHROMEDRIVER = Path("/usr/bin/chromedriver")
# Root in a container needs --no-sandbox; the rest keep an offline Chromium from dialling Google's services.
CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--disable-dev-shm-usage", "--window-size=1360,800")


def _browser_or_reason() -> str | None:
    missing = [str(p) for p in (CHROMIUM, CHROMEDRIVER) if not p.exists()]
    try:
        import selenium  # noqa: F401
    except ImportError:
        missing.append("the selenium package (pip install -e '.[test]')")
    if not missing:
        return None
    return ("browser test needs " + ", ".join(missing) +
            " (apt-get install chromium chromium-driver; .ci/run installs them)")


@pytest.fixture(scope="module")
def browser():
    reason = _browser_or_reason()
    if reason is not None:
        if os.environ.get("CI") == "true" or os.environ.get("ROVER_REQUIRE_DATA") == "1":
            pytest.fail(reason)
        pytest.skip(reason)
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = str(CHROMIUM)
    profile = tempfile.mkdtemp(prefix="rover-chromium-")
    for flag in (*CHROMIUM_FLAGS, f"--user-data-dir={profile}"):
        options.add_argument(flag)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(service=Service(str(CHROMEDRIVER)), options=options)
    yield driver
    driver.quit()
    shutil.rmtree(profile, ignore_errors=True)


@pytest.fixture(scope="module")
def mission(ground_truth_path, unity_dir):
    """``rover drive`` and the headless simulator against it on the Unity world, paced to the wall clock."""
    drive = DriveProcess("--ground-truth", str(ground_truth_path))
    port = drive.wait_listening()
    world = ["--map", str(ground_truth_path), "--heights", str(unity_dir / "terrain_height_zx_513.npy"),
             "--spawns", str(unity_dir / "sample_spawn_points_xz.csv")]
    sim = subprocess.Popen([sys.executable, "-m", "rover.cli", "sim", "--port", str(port), "--realtime", *world,
                            "--seed", "1", "--max-time", "120"],
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    yield drive
    sim.terminate()
    sim.wait(10)
    assert drive.stop() == 0, "\n".join(drive.lines)


def read_page(driver) -> dict:
    """What a person reads off the page: the numbers, the map image and the marker's place."""
    def text(element_id: str) -> str:
        return driver.find_element("id", element_id).text

    transform = driver.find_element("id", "rover").get_attribute("transform")
    match = re.match(r"translate\(([-\d.]+),([-\d.]+)\)", transform or "")
    return {"time": text("mission_time"), "frames": text("fps"), "speed": text("speed"),
            "mapped": text("mapped"), "map": driver.find_element("id", "map").get_attribute("src"),
            "marker": (float(match.group(1)), float(match.group(2))) if match else None,
            "updates": int(driver.execute_script("return document.body.dataset.updates || '0'"))}


def wait_for(condition, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(0.2)
    raise AssertionError(f"{what} within {timeout} s")


def test_dashboard_shows_the_live_mission_in_chromium(browser, mission):
    browser.get(f"http://127.0.0.1:{mission.port}/")
    first = wait_for(lambda: (page := read_page(browser))["updates"] >= 3 and page["marker"] and page,
                     30, "three updates with a rover marker")
    assert first["time"].endswith(" s") and first["mapped"].endswith(" %")
    second = wait_for(lambda: (page := read_page(browser))["marker"] and
                      math.dist(page["marker"], first["marker"]) > 0.3 and page["map"] != first["map"] and page,
                      30, "the rover marker moving and the map changing")
    assert second["time"] != first["time"] and second["frames"] != first["frames"]
    assert second["updates"] > first["updates"]
    errors = [entry for entry in browser.get_log("browser") if entry["level"] in ("SEVERE", "ERROR")]
    assert not errors, errors
    png = browser.get_screenshot_as_png()
    screenshot = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    assert screenshot is not None and screenshot.shape[0] > 500 and screenshot.shape[1] > 1000
    colours = np.unique(screenshot.reshape(-1, 3) // 16, axis=0)
    assert screenshot.std() > 20 and len(colours) > 50, "the screenshot is (nearly) blank"
    map_shot = cv2.imdecode(np.frombuffer(browser.find_element("id", "map").screenshot_as_png, np.uint8),
                            cv2.IMREAD_COLOR)
    blue, green, red = (map_shot[..., i].astype(int) for i in range(3))
    navigable = (blue > 50) & (blue > red + 20) & (blue > green)  # the map's navigable blue, dim while few votes
    assert navigable.any(), "no navigable ground drawn on the map"
    # The ground truth alone covers 1993 cells of 9 px.
    assert (map_shot.max(axis=2) > 40).sum() > 10000, "the map is (nearly) black"
    keep = os.environ.get("ROVER_DASHBOARD_SCREENSHOT")
    if keep:
        Path(keep).write_bytes(png)
