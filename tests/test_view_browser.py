"""The season viewer in a real browser: headless Chromium (Debian's chromium and
chromium-driver) driven by Selenium.  Skipped where either is missing, unless
BEEFILTER_REQUIRE_BROWSER=1 (as .ci/run sets, after installing them), when that fails."""
from __future__ import annotations

import os
import shutil
import time

import numpy as np
import pytest
from view_pages import make_view_files

from beefilter.view import headless_chromium, write_view

CHROMIUM, DRIVER = shutil.which("chromium"), shutil.which("chromedriver")
try:
    import selenium
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys
except ImportError:  # pragma: no cover - the test extra installs it
    selenium = None

MISSING = ", ".join(n for n, ok in (("chromium", CHROMIUM), ("chromedriver", DRIVER), ("selenium", selenium)) if not ok)
if MISSING:
    if os.environ.get("BEEFILTER_REQUIRE_BROWSER") == "1":
        raise RuntimeError(f"BEEFILTER_REQUIRE_BROWSER=1 but {MISSING} is missing")
    pytest.skip(f"{MISSING} not installed (apt-get install chromium chromium-driver)", allow_module_level=True)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("view-browser")
    f = make_view_files(folder)
    write_view(folder / "view.html", f.beliefs_path, f.season_path, f.truth_path)
    write_view(folder / "plain.html", f.beliefs_path, f.season_path)
    return f, folder


@pytest.fixture(scope="module")
def browser():
    driver = headless_chromium("1300,1400", CHROMIUM, DRIVER, browser_log=True)
    yield driver
    driver.quit()


def open_page(driver, path):
    driver.get(path.as_uri())
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        state = driver.execute_script("return window.beefilterView ? [window.beefilterView.ready, "
                                      "window.beefilterView.errors] : [false, []]")
        assert not state[1], state[1]
        if state[0]:
            return
        time.sleep(0.05)
    raise AssertionError(f"{path}: the page did not become ready")


def map_pixels(driver) -> str:
    return driver.execute_script("return document.getElementById('map').toDataURL()")


def test_the_page_loads_with_no_console_errors(browser, files):
    open_page(browser, files[1] / "view.html")
    severe = [e for e in browser.get_log("browser") if e["level"] == "SEVERE"]
    assert severe == []
    assert browser.find_element(By.ID, "status").text == ""
    n = browser.execute_script("return window.beefilterView.N")
    assert n == files[0].season.num_cells


def test_moving_the_day_slider_changes_the_drawn_map(browser, files):
    open_page(browser, files[1] / "view.html")
    slider = browser.find_element(By.ID, "day")
    last = int(slider.get_attribute("max"))
    before, label = map_pixels(browser), browser.find_element(By.ID, "day-label").text
    slider.send_keys(Keys.HOME)  # the range input's own keys: to the first day boundary
    assert int(slider.get_attribute("value")) == 0 and browser.execute_script("return window.beefilterView.state.day") == 0
    assert map_pixels(browser) != before
    assert browser.find_element(By.ID, "day-label").text != label
    slider.send_keys(Keys.ARROW_RIGHT)
    assert browser.execute_script("return window.beefilterView.state.day") == 1 <= last


def test_clicking_a_cell_shows_its_timeline_with_its_observations(browser, files):
    f, folder = files
    open_page(browser, folder / "view.html")
    counts = np.bincount(f.season.observations.cell, minlength=f.season.num_cells)
    cell = int(np.flatnonzero(f.season.side == 0)[np.argmax(counts[f.season.side == 0])])
    x, y = browser.execute_script(f"return window.beefilterView.centre({cell})")
    canvas = browser.find_element(By.ID, "map")
    w, h = browser.execute_script("const c = document.getElementById('map'); return [c.width, c.height]")
    ActionChains(browser).move_to_element_with_offset(canvas, int(x - w / 2), int(y - h / 2)).perform()
    tip = browser.find_element(By.ID, "tooltip")
    assert tip.is_displayed() and tip.text.startswith(f"cell {cell}\n") and "capped brood: " in tip.text
    ActionChains(browser).click().perform()
    panel = browser.find_element(By.ID, "cell-panel")
    assert panel.is_displayed()
    info = browser.find_element(By.ID, "cell-info").text
    assert info.startswith(f"cell {cell} ") and f"{counts[cell]} observations" in info
    assert "Viterbi" in info
    blank = browser.execute_script("const c = document.createElement('canvas'); c.width = 1000; c.height = 330; "
                                   "return c.toDataURL()")
    assert browser.execute_script("return document.getElementById('cell-timeline').toDataURL()") != blank


def test_a_cell_is_found_by_index_on_either_side(browser, files):
    f, folder = files
    open_page(browser, folder / "view.html")
    assert browser.find_element(By.ID, "side-box").is_displayed()
    cell = int(np.flatnonzero(f.season.side == 1)[0])
    box = browser.find_element(By.ID, "find")
    box.send_keys(str(cell), Keys.ENTER)
    assert browser.find_element(By.ID, "cell-info").text.startswith(f"cell {cell} (side 1")
    assert browser.execute_script("return window.beefilterView.state.side") == 1
    box.clear()
    box.send_keys(str(f.season.num_cells + 5), Keys.ENTER)
    assert "no cell" in browser.find_element(By.ID, "status").text


def test_a_season_with_truth_shows_it(browser, files):
    f, folder = files
    cell = int(np.bincount(f.truth.layings["cell"]).argmax())
    layings = int(np.sum(f.truth.layings["cell"] == cell))
    open_page(browser, folder / "view.html")
    assert "with truth" in browser.find_element(By.ID, "summary").text
    browser.execute_script(f"window.beefilterView.openCell({cell})")
    assert f"truth: {layings} layings" in browser.find_element(By.ID, "cell-info").text
    open_page(browser, folder / "plain.html")
    assert "truth" not in browser.find_element(By.ID, "summary").text
    browser.execute_script(f"window.beefilterView.openCell({cell})")
    assert "truth" not in browser.find_element(By.ID, "cell-info").text


def test_the_colour_and_the_pass_change_the_map(browser, files):
    open_page(browser, files[1] / "view.html")
    browser.execute_script("window.beefilterView.setDay(3)")  # at the last day smoothed = filtered
    before = map_pixels(browser)
    browser.execute_script("const s = document.getElementById('colour'); s.value = '3'; s.dispatchEvent(new Event('change'))")
    by_capped = map_pixels(browser)
    assert by_capped != before
    browser.execute_script("const s = document.getElementById('pass'); s.value = 'filtered'; s.dispatchEvent(new Event('change'))")
    assert browser.execute_script("return window.beefilterView.state.pass") == "filtered"
    assert map_pixels(browser) != by_capped
